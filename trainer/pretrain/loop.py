"""The reward-free skill pretraining loop shared by CIC and DADS (TD3 on an intrinsic reward).

CleanRL style: one readable loop. What differs between skill-discovery algorithms is the
*objective*: the discriminator it trains and the RL reward it gives (``SkillObjective``). The
loop owns the env, the replay buffer, the actor-critic and the seeding, so both algorithms are
trained, logged, checkpointed into artifacts and stopped the same way.

``pair_mode`` decides which pairs the discriminator is trained on:
- "step":  (s_t, s_{t+1}); match it on *local* EPIC pairs.
- "start": (state where the current skill started, s_{t+1}); meaningful on far
  pairs, so match it on *workspace* pairs. The critic then also sees the start
  state, since the reward depends on it.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Literal, Protocol

import torch
import torch.nn.functional as F
from torch import nn

from trainer.agents.actor_critic import PolicyShape, SkillActor, TwinCritic, soft_update
from trainer.common.config import (
    MAX_BATCH,
    MAX_BUFFER,
    MAX_DYNAMICS_STEPS,
    MAX_ENVS,
    MAX_HIDDEN,
    MAX_INT,
    MAX_PRETRAIN_STEPS,
    MAX_SKILL_DIM,
    knob,
)
from trainer.envs import DEFAULT_ENV, EnvSpec, get_env_spec, make_batched_env
from trainer.pretrain.replay import ReplayBuffer, Reservoir

log = logging.getLogger(__name__)

PairMode = Literal["step", "start"]
StartStates = Literal["fixed", "uniform"]
# Called every log interval with (env_steps_done, env_steps_total, metrics); return False to stop.
ProgressFn = Callable[[int, int, dict[str, float]], bool]


@dataclass
class PretrainConfig:
    """What every algorithm's config has: env, budget, seeding and the TD3 learner. Each field's
    bounds and help: ``trainer.common.config.knob`` (checked on overrides: ``make_config``)."""

    env: str = knob(DEFAULT_ENV, doc="an env id (trainer.envs)")
    skill_dim: int = knob(4, ge=1, le=MAX_SKILL_DIM, doc="dimensions of the skill z")
    steps: int = knob(
        1_000_000, ge=1, le=MAX_PRETRAIN_STEPS, doc="env steps, summed over the parallel envs"
    )
    seed: int = knob(0, doc="the run's seed")
    n_envs: int = knob(32, ge=1, le=MAX_ENVS, doc="parallel envs")
    batch_size: int = knob(512, ge=2, le=MAX_BATCH, doc="transitions per gradient update")
    buffer_size: int = knob(300_000, ge=64, le=MAX_BUFFER, doc="transitions the replay keeps")
    learning_starts: int = knob(
        8_192, ge=1, le=MAX_BUFFER, doc="env steps collected before the first update"
    )
    # 256 halves the updates per second on this CPU
    hidden: int = knob(128, ge=4, le=MAX_HIDDEN, doc="width of the actor and the critic")
    disc_hidden: int = knob(64, ge=4, le=MAX_HIDDEN, doc="width of the discriminator")
    lr: float = knob(3e-4, gt=0.0, le=1.0, doc="learning rate of the actor and the critic")
    disc_lr: float = knob(3e-4, gt=0.0, le=1.0, doc="learning rate of the discriminator")
    gamma: float = knob(0.99, ge=0.0, le=1.0, doc="discount")
    tau: float = knob(0.01, gt=0.0, le=1.0, doc="target networks' soft-update rate")
    expl_std_start: float = knob(1.0, ge=0.0, le=10.0, doc="exploration noise std at the start")
    expl_std_end: float = knob(0.1, ge=0.0, le=10.0, doc="exploration noise std after the decay")
    # skills separate only once the noise is low
    expl_decay_steps: int = knob(
        150_000, ge=1, le=MAX_INT, doc="env steps of the linear exploration-noise decay"
    )
    target_noise: float = knob(0.2, ge=0.0, le=10.0, doc="TD3 target-policy smoothing noise std")
    target_noise_clip: float = knob(0.5, ge=0.0, le=10.0, doc="clip of the target-policy noise")
    pair_mode: PairMode = knob(
        "step", doc="discriminator pairs: (s_t, s_t+1), or (the state the skill started in, s_t+1)"
    )
    # "fixed": every episode starts where the env's reset puts it (planar: the origin).
    # "uniform": episodes start uniformly over the workspace, so the discriminator is trained
    # on transitions from the whole state box -- the distribution EPIC's Pearson states come from.
    start_states: StartStates = knob(
        "fixed",
        doc="where pretraining episodes start: the env's reset, or "
        "uniformly over the workspace (planar only)",
    )
    # > 1 where env steps are dear (MuJoCo).
    updates_per_iter: float = knob(
        1.0, gt=0.0, le=64.0, doc="gradient updates per iteration of the envs"
    )
    threads: int = knob(1, doc="torch threads")
    # A job narrows the bound (service.jobs.pretrain_params): a cancel is seen at progress points.
    log_every: int = knob(
        500, ge=1, doc="updates between progress points; also bounds how long a cancel takes"
    )
    # Transitions kept for a dynamics model: a uniform sample of the whole run (full observation,
    # action, next observation, skill, episode-start flag), and gradient steps per member of the
    # model fitted on them at the end (0: no model).
    model_transitions: int = knob(
        16_384,
        ge=0,
        le=262_144,
        doc="transitions kept for a dynamics model (a uniform sample of the run)",
    )
    dynamics_steps: int = knob(
        2_000,
        ge=0,
        le=MAX_DYNAMICS_STEPS,
        doc="gradient steps per member of the dynamics ensemble fitted at the end (CIC; 0: none)",
    )

    algo = "base"

    def __post_init__(self) -> None:
        if self.model_transitions < 0 or self.dynamics_steps < 0:
            raise ValueError("model_transitions and dynamics_steps must be >= 0")
        if self.start_states not in ("fixed", "uniform"):
            raise ValueError(f"unknown start_states {self.start_states!r}; valid: fixed, uniform")
        if self.start_states == "uniform" and not get_env_spec(self.env).can_reset_to:
            raise ValueError(
                f"start_states 'uniform' needs an env that can be reset to a state; "
                f"{self.env!r} cannot"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class SkillObjective(Protocol):
    """The algorithm-specific part: a discriminator, its update, and the RL reward it gives."""

    @property
    def module(self) -> nn.Module:
        """The discriminator, stored in the library."""
        ...

    def update(self, s: torch.Tensor, s_next: torch.Tensor, z: torch.Tensor) -> dict[str, float]:
        """One gradient step of the discriminator on discriminator-space pairs."""
        ...

    def rl_reward(
        self, batch: RewardInputs, gen: torch.Generator
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Intrinsic RL reward per transition, and the reward terms to log."""
        ...


@dataclass(frozen=True)
class RewardInputs:
    """What an intrinsic reward is computed from: transitions in discriminator space, their
    skills, and the full next observations (for an exploration term over features the
    discriminator lacks; None where the caller has none)."""

    s: torch.Tensor
    s_next: torch.Tensor
    z: torch.Tensor
    obs_next: torch.Tensor | None = None


@dataclass
class PretrainResult:
    config: PretrainConfig
    actor: SkillActor
    discriminator: Any
    metrics: list[dict[str, float]] = field(default_factory=list)
    wall_s: float = 0.0
    env_steps: int = 0
    updates: int = 0
    completed: bool = True
    # A sample of the last pretraining transitions in discriminator space (for "Relabel").
    replay: dict[str, torch.Tensor] = field(default_factory=dict)
    # A uniform sample of the whole run's full transitions, and observations of the env's reset.
    transitions: dict[str, torch.Tensor] = field(default_factory=dict)


def skill_support(skill_dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.zeros(skill_dim), torch.ones(skill_dim)


REPLAY_KEEP = 4096


def run_pretraining(
    cfg: PretrainConfig,
    make_objective: Callable[[EnvSpec], SkillObjective],
    progress: ProgressFn | None = None,
) -> PretrainResult:
    """Train a skill library; deterministic for a given config (seeded, single thread)."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    spec = get_env_spec(cfg.env)
    env = make_batched_env(spec, cfg.n_envs)
    low, high = spec.obs_bounds()
    obs_dim, act_dim, d = spec.obs_dim, spec.action_dim, cfg.skill_dim
    disc_in = spec.disc_state

    actor = SkillActor(PolicyShape(obs_dim, d, act_dim, cfg.hidden), low, high)
    critic_in = obs_dim * (2 if cfg.pair_mode == "start" else 1)
    crit_low = torch.cat([low, low]) if cfg.pair_mode == "start" else low
    crit_high = torch.cat([high, high]) if cfg.pair_mode == "start" else high
    critic = TwinCritic(PolicyShape(critic_in, d, act_dim, cfg.hidden), crit_low, crit_high)
    actor_t, critic_t = copy.deepcopy(actor), copy.deepcopy(critic)
    objective = make_objective(spec)  # after the actor-critic: keeps the seeded init order
    opt_actor = torch.optim.Adam(actor.parameters(), lr=cfg.lr)
    opt_critic = torch.optim.Adam(critic.parameters(), lr=cfg.lr)
    buffer = ReplayBuffer(
        cfg.buffer_size,
        {"obs": obs_dim, "action": act_dim, "next_obs": obs_dim, "skill": d, "start": obs_dim},
    )

    kept = Reservoir(
        max(1, cfg.model_transitions),
        {"obs": obs_dim, "action": act_dim, "next_obs": obs_dim, "skill": d, "first": ()},
        seed=cfg.seed + 1,
    )

    def critic_obs(obs: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
        return torch.cat([obs, start], dim=-1) if cfg.pair_mode == "start" else obs

    def reset() -> torch.Tensor:
        if cfg.start_states == "uniform":
            starts = low + (high - low) * torch.rand(cfg.n_envs, obs_dim, generator=gen)
            return env.reset_to(starts)  # type: ignore[attr-defined]
        return env.reset()

    result = PretrainResult(cfg, actor, objective.module)
    iters = cfg.steps // cfg.n_envs
    obs = reset()
    t = 0
    z = torch.zeros(cfg.n_envs, d)
    start = obs.clone()
    window: dict[str, list[float]] = {}
    update_credit = 0.0
    t0 = time.perf_counter()
    it = -1
    try:
        for it in range(iters):
            if t % spec.skill_steps == 0:
                z = torch.rand(cfg.n_envs, d, generator=gen)
                start = obs.clone()
            env_steps = (it + 1) * cfg.n_envs
            with torch.no_grad():
                if buffer.size < cfg.learning_starts:
                    action = torch.rand(cfg.n_envs, act_dim, generator=gen) * 2 - 1
                else:
                    frac = min(1.0, env_steps / cfg.expl_decay_steps)
                    std = cfg.expl_std_start + frac * (cfg.expl_std_end - cfg.expl_std_start)
                    noise = torch.randn(cfg.n_envs, act_dim, generator=gen) * std
                    action = (actor(obs, z) + noise).clamp(-1, 1)
            next_obs = env.step(action)
            buffer.add(obs=obs, action=action, next_obs=next_obs, skill=z, start=start)
            if cfg.model_transitions:
                first = torch.full((cfg.n_envs,), float(t == 0))
                kept.add(obs=obs, action=action, next_obs=next_obs, skill=z, first=first)
            obs, t = next_obs, t + 1
            if t == spec.horizon:
                obs, t = reset(), 0

            if buffer.size < cfg.learning_starts:
                continue
            update_credit += cfg.updates_per_iter
            logged = False
            while update_credit >= 1.0:
                update_credit -= 1.0
                b_obs, b_act, b_next, b_z, b_start = buffer.sample(cfg.batch_size, gen)
                pair_s = disc_in(b_start if cfg.pair_mode == "start" else b_obs)
                pair_next = disc_in(b_next)
                terms = objective.update(pair_s, pair_next, b_z)

                with torch.no_grad():
                    reward, reward_terms = objective.rl_reward(
                        RewardInputs(pair_s, pair_next, b_z, obs_next=b_next), gen
                    )
                    noise = (torch.randn(b_act.shape, generator=gen) * cfg.target_noise).clamp(
                        -cfg.target_noise_clip, cfg.target_noise_clip
                    )
                    next_a = (actor_t(b_next, b_z) + noise).clamp(-1, 1)
                    tq1, tq2 = critic_t(critic_obs(b_next, b_start), b_z, next_a)
                    target = reward + cfg.gamma * torch.min(tq1, tq2)
                q1, q2 = critic(critic_obs(b_obs, b_start), b_z, b_act)
                critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
                opt_critic.zero_grad(set_to_none=True)
                critic_loss.backward()
                opt_critic.step()

                aq1, aq2 = critic(critic_obs(b_obs, b_start), b_z, actor(b_obs, b_z))
                actor_loss = -torch.min(aq1, aq2).mean()
                opt_actor.zero_grad(set_to_none=True)
                actor_loss.backward()
                opt_actor.step()
                soft_update(critic_t, critic, cfg.tau)
                soft_update(actor_t, actor, cfg.tau)
                result.updates += 1

                for k, v in (
                    *terms.items(),
                    *reward_terms.items(),
                    ("critic_loss", critic_loss.item()),
                    ("actor_loss", actor_loss.item()),
                ):
                    window.setdefault(k, []).append(v)
                logged = logged or result.updates % cfg.log_every == 0
            if logged or it == iters - 1:
                point = {k: sum(v) / len(v) for k, v in window.items()}
                point.update(
                    env_steps=float(env_steps),
                    updates=float(result.updates),
                    wall_s=time.perf_counter() - t0,
                    chance_acc=1.0 / cfg.batch_size,
                )
                window.clear()
                result.metrics.append(point)
                log.info(
                    "step %d/%d %s",
                    env_steps,
                    cfg.steps,
                    " ".join(f"{k} {v:.3f}" for k, v in terms.items()),
                )
                if progress is not None and progress(env_steps, cfg.steps, point) is False:
                    result.completed = False
                    break
    finally:
        env.close()
    result.wall_s = time.perf_counter() - t0
    result.env_steps = min(cfg.steps, (it + 1) * cfg.n_envs) if iters else 0
    idx = buffer.latest(REPLAY_KEEP)
    result.replay = {
        "s": disc_in(buffer["obs"][idx]),
        "s_next": disc_in(buffer["next_obs"][idx]),
        "z": buffer["skill"][idx],
    }
    result.transitions = kept.contents() if cfg.model_transitions > 0 else {}
    if result.transitions:
        result.transitions["reset_obs"] = reset_observations(spec)
    return result


def reset_observations(spec: EnvSpec, n: int = 16) -> torch.Tensor:
    """Where the env's own reset puts n episodes: the start states of a selection's rollouts."""
    env = make_batched_env(spec, n)
    try:
        return env.reset().clone()
    finally:
        env.close()
