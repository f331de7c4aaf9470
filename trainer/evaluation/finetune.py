"""Finetune one skill on a task reward (TD3, CleanRL style): the paper's "then finetune".

The actor starts as a copy of the library's skill policy pi(s, z) with z fixed to the selected
z* (z stays an input of the network, fed the same value every step); a fresh twin critic
learns Q(s, z*, a) on the compiled task reward r(s, s'). Episodes run from the env's start
state for its horizon on a batched env; hitting the horizon is a time limit, not a terminal
state, so targets always bootstrap.

The learning curve is the return of a deterministic rollout of the current actor (one episode
from the start state, ``episode_returns``) against env steps, starting with the zero-shot
return of the unchanged skill at step 0.

Rewards are divided by a fixed scale (the mean |r| of the first ``learning_starts`` steps,
unless ``reward_scale`` is given) before they reach the critic: a positive constant factor does
not change the optimal policy, and it keeps Q in a range Adam handles at the default lr.

The finetuned policy is written as an artifact directory (``write_finetuned``): manifest.json +
policy.safetensors with checksums, written to a temp dir and renamed (atomic), like a library.
Never imports ``service``.
"""

from __future__ import annotations

import copy
import logging
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from safetensors.torch import load_file

from trainer.agents.actor_critic import PolicyShape, SkillActor, TwinCritic, soft_update
from trainer.agents.rollout import TaskReward, episode_returns, make_batched_env, rollout_skills
from trainer.common.config import (
    MAX_BATCH,
    MAX_BUFFER,
    MAX_ENVS,
    MAX_FINETUNE_STEPS,
    MAX_HIDDEN,
    knob,
)
from trainer.envs import EnvSpec, get_env_spec
from trainer.library.format import (
    FORMAT_VERSION,
    POLICY,
    LibraryError,
    SkillLibrary,
    package_versions,
    verify_library,
    write_artifact,
)
from trainer.pretrain.replay import ReplayBuffer

log = logging.getLogger(__name__)

ARTIFACT_KIND = "finetuned_policy"
# Called at every evaluation with (env_steps_done, env_steps_total, point); return False to stop.
FinetuneProgressFn = Callable[[int, int, dict[str, float]], bool]


@dataclass
class FinetuneConfig:
    """Each field's bounds and help: ``trainer.common.config.knob`` (checked on a job's
    overrides, ``service.jobs.params``)."""

    steps: int = knob(
        100_000, ge=1, le=MAX_FINETUNE_STEPS, doc="env steps, summed over the parallel envs"
    )
    seed: int = knob(0, doc="the run's seed")
    n_envs: int = knob(16, ge=1, le=MAX_ENVS, doc="parallel envs")
    batch_size: int = knob(256, ge=2, le=MAX_BATCH, doc="transitions per gradient update")
    lr: float = knob(1e-4, gt=0.0, le=1.0, doc="learning rate of the actor (and of the critic)")
    critic_lr: float | None = knob(
        None, gt=0.0, le=1.0, doc="learning rate of the critic (default: lr)"
    )
    gamma: float = knob(0.99, ge=0.0, le=1.0, doc="discount")
    tau: float = knob(0.01, gt=0.0, le=1.0, doc="target networks' soft-update rate")
    expl_std: float = knob(0.1, ge=0.0, le=10.0, doc="exploration noise std")
    target_noise: float = knob(0.2, ge=0.0, le=10.0, doc="TD3 target-policy smoothing noise std")
    target_noise_clip: float = knob(0.5, ge=0.0, le=10.0, doc="clip of the target-policy noise")
    policy_delay: int = knob(
        1, ge=1, le=100, doc="actor (and target) update every k critic updates"
    )
    # An untrained critic's action gradient is noise, and following it first destroys a good
    # starting skill.
    critic_warmup: int = knob(
        500, ge=0, le=MAX_FINETUNE_STEPS, doc="critic-only updates before the actor moves"
    )
    # Keep the actor near the skill it started from (TD3+BC style): the actor loss is
    # -Q / mean|Q| + bc_weight * |pi(s) - pi_0(s)|^2 on the replayed states. 0: plain TD3.
    bc_weight: float = knob(0.0, ge=0.0, le=100.0, doc="pull toward the starting skill (TD3+BC)")
    eval_every: int = knob(
        10_000, ge=1, le=MAX_FINETUNE_STEPS, doc="env steps between learning-curve points"
    )
    # (the actor keeps the library's shape)
    hidden: int = knob(256, ge=4, le=MAX_HIDDEN, doc="critic width")
    learning_starts: int = knob(
        2_048, ge=1, le=MAX_FINETUNE_STEPS, doc="env steps collected before the first update"
    )
    buffer_size: int = knob(200_000, ge=64, le=MAX_BUFFER, doc="transitions the replay keeps")
    reward_scale: float | None = knob(
        None,
        gt=0.0,
        le=1e9,
        doc="rewards are divided by it (None: mean |r| of the first learning_starts steps)",
    )
    threads: int = knob(1, doc="torch threads")

    def __post_init__(self) -> None:
        if self.steps < 0 or self.n_envs < 1 or self.batch_size < 1 or self.eval_every < 1:
            raise ValueError("steps >= 0, n_envs >= 1, batch_size >= 1 and eval_every >= 1")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 < self.tau <= 1.0:
            raise ValueError("gamma must be in [0, 1] and tau in (0, 1]")
        if self.policy_delay < 1 or self.buffer_size < self.n_envs or self.critic_warmup < 0:
            raise ValueError("policy_delay >= 1, critic_warmup >= 0 and buffer_size >= n_envs")
        if self.reward_scale is not None and self.reward_scale <= 0:
            raise ValueError("reward_scale must be > 0")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class FinetuneResult:
    config: FinetuneConfig
    actor: SkillActor
    skill: list[float]
    curve: list[dict[str, float]] = field(default_factory=list)  # {"step", "eval_return", ...}
    env_steps: int = 0
    updates: int = 0
    wall_s: float = 0.0
    reward_scale: float = 1.0
    completed: bool = True

    @property
    def zero_shot_return(self) -> float:
        return float(self.curve[0]["eval_return"])

    @property
    def final_return(self) -> float:
        return float(self.curve[-1]["eval_return"])


def task_reward_on_obs(spec: EnvSpec, reward: TaskReward) -> TaskReward:
    """A reward compiled against ``spec.matching_schema`` applied to full observations."""

    def r(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return reward(spec.disc_state(s), spec.disc_state(s_next))

    return r


def eval_return(actor: SkillActor, spec: EnvSpec, z: torch.Tensor, reward: TaskReward) -> float:
    """Return of one deterministic episode of ``actor`` with skill ``z`` (d,) from the start."""
    states = rollout_skills(actor, spec, z[None], spec.horizon)
    return float(episode_returns(states, [task_reward_on_obs(spec, reward)], [spec.horizon])[0])


def finetune(
    library: SkillLibrary,
    reward: TaskReward,
    skill: torch.Tensor | list[float],
    cfg: FinetuneConfig,
    progress: FinetuneProgressFn | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> FinetuneResult:
    """TD3-finetune ``library``'s policy with z fixed to ``skill`` on ``reward`` (compiled
    against ``library.env.matching_schema``). Deterministic for a given config.

    ``progress`` is called at every learning-curve point; ``should_stop`` (cheap) before every
    env step, so a stop does not wait for the next evaluation. Either one stops the run
    (``completed`` False)."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    spec = library.env
    z = torch.as_tensor(skill, dtype=torch.float32).reshape(-1)
    if z.shape[0] != library.skill_dim:
        raise ValueError(
            f"the skill has {z.shape[0]} dims; the library's skills have {library.skill_dim}"
        )
    r_obs = task_reward_on_obs(spec, reward)
    low, high = spec.disc_bounds()
    obs_low = torch.full((spec.obs_dim,), -1.0)
    obs_high = torch.full((spec.obs_dim,), 1.0)
    if spec.disc_dim == spec.obs_dim:  # the observation box is the workspace box (planar)
        obs_low, obs_high = low, high

    actor = copy.deepcopy(library.actor)
    actor.requires_grad_(True)
    actor.train()
    critic_shape = PolicyShape(spec.obs_dim, library.skill_dim, spec.action_dim, cfg.hidden)
    critic = TwinCritic(critic_shape, obs_low, obs_high)
    prior = library.actor  # frozen: the skill as pretrained
    actor_t, critic_t = copy.deepcopy(actor), copy.deepcopy(critic)
    actor_t.requires_grad_(False)
    critic_t.requires_grad_(False)
    opt_actor = torch.optim.Adam(actor.parameters(), lr=cfg.lr)
    opt_critic = torch.optim.Adam(critic.parameters(), lr=cfg.critic_lr or cfg.lr)
    buffer = ReplayBuffer(
        cfg.buffer_size,
        {"obs": spec.obs_dim, "action": spec.action_dim, "next_obs": spec.obs_dim, "reward": ()},
    )

    result = FinetuneResult(cfg, actor, [float(x) for x in z])
    t0 = time.perf_counter()

    def record(step: int, extra: dict[str, float]) -> bool:
        point = {
            "step": float(step),
            "eval_return": eval_return(actor, spec, z, reward),
            "updates": float(result.updates),
            "wall_s": time.perf_counter() - t0,
            **extra,
        }
        result.curve.append(point)
        log.info("finetune step %d/%d eval return %.2f", step, cfg.steps, point["eval_return"])
        return progress is None or progress(step, cfg.steps, point) is not False

    if not record(0, {}):
        result.completed = False
        return result

    env = make_batched_env(spec, cfg.n_envs)
    obs = env.reset()
    zb = z.expand(cfg.n_envs, -1)
    scale = cfg.reward_scale
    t = 0
    iters = -(-cfg.steps // cfg.n_envs)  # ceil: at least the requested env steps
    next_eval = cfg.eval_every
    window: dict[str, list[float]] = {}
    for it in range(iters):
        if should_stop is not None and should_stop():
            result.completed = False
            break
        with torch.no_grad():
            noise = torch.randn(cfg.n_envs, spec.action_dim, generator=gen) * cfg.expl_std
            action = (actor(obs, zb) + noise).clamp(-1, 1)
        next_obs = env.step(action)
        buffer.add(obs=obs, action=action, next_obs=next_obs, reward=r_obs(obs, next_obs))
        obs, t = next_obs, t + 1
        if t == spec.horizon:
            obs, t = env.reset(), 0
        env_steps = (it + 1) * cfg.n_envs

        if buffer.size >= min(cfg.learning_starts, cfg.buffer_size):
            if scale is None:
                scale = max(float(buffer.held("reward").abs().mean()), 1e-8)
            b_obs, b_act, b_next, b_rew = buffer.sample(cfg.batch_size, gen)
            bz = z.expand(b_obs.shape[0], -1)
            with torch.no_grad():
                tn = (torch.randn(b_act.shape, generator=gen) * cfg.target_noise).clamp(
                    -cfg.target_noise_clip, cfg.target_noise_clip
                )
                next_a = (actor_t(b_next, bz) + tn).clamp(-1, 1)
                tq1, tq2 = critic_t(b_next, bz, next_a)
                target = b_rew / scale + cfg.gamma * torch.min(tq1, tq2)
            q1, q2 = critic(b_obs, bz, b_act)
            critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
            opt_critic.zero_grad(set_to_none=True)
            critic_loss.backward()
            opt_critic.step()
            result.updates += 1
            window.setdefault("critic_loss", []).append(critic_loss.item())
            if result.updates > cfg.critic_warmup and result.updates % cfg.policy_delay == 0:
                pi = actor(b_obs, bz)
                q = critic(b_obs, bz, pi)[0]
                if cfg.bc_weight > 0:
                    with torch.no_grad():
                        pi0 = prior(b_obs, bz)
                    actor_loss = -q.mean() / q.abs().mean().detach().clamp_min(
                        1e-6
                    ) + cfg.bc_weight * F.mse_loss(pi, pi0)
                else:
                    actor_loss = -q.mean()
                opt_actor.zero_grad(set_to_none=True)
                actor_loss.backward()
                opt_actor.step()
                soft_update(critic_t, critic, cfg.tau)
                soft_update(actor_t, actor, cfg.tau)
                window.setdefault("actor_loss", []).append(actor_loss.item())

        if env_steps >= next_eval or it == iters - 1:
            next_eval = (env_steps // cfg.eval_every + 1) * cfg.eval_every
            extra = {k: sum(v) / len(v) for k, v in window.items()}
            window.clear()
            result.env_steps = env_steps
            if not record(env_steps, extra):
                result.completed = False
                break
    result.env_steps = result.env_steps or 0
    result.reward_scale = float(scale or 1.0)
    result.wall_s = time.perf_counter() - t0
    actor.eval()
    actor.requires_grad_(False)
    return result


def write_finetuned(
    out_dir: str | os.PathLike[str],
    result: FinetuneResult,
    library: SkillLibrary,
    *,
    task: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write the finetuned policy as an immutable, checksummed artifact (atomically)."""
    actor = result.actor
    manifest: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "kind": ARTIFACT_KIND,
        "env": library.env.name,
        "base_library": {"digest": library.digest, "algo": library.manifest.get("algo")},
        "skill": result.skill,
        "skill_dim": library.skill_dim,
        "networks": {"policy": asdict(actor.shape)},
        "finetune": result.config.to_dict(),
        "task": task,
        "curve": result.curve,
        "zero_shot_return": result.zero_shot_return,
        "final_return": result.final_return,
        "training": {
            "env_steps": result.env_steps,
            "updates": result.updates,
            "wall_s": round(result.wall_s, 2),
            "reward_scale": result.reward_scale,
            "completed": result.completed,
        },
        "package_versions": package_versions(),
        "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        **(extra or {}),
    }
    return write_artifact(out_dir, {POLICY: actor.state_dict()}, manifest)


@dataclass
class FinetunedPolicy:
    path: Path
    manifest: dict[str, Any]
    actor: SkillActor
    skill: list[float]
    digest: str


def load_finetuned(path: str | os.PathLike[str]) -> FinetunedPolicy:
    """Load and verify a finetuned-policy artifact (safetensors + JSON only, no pickle)."""
    manifest, digest = verify_library(path)
    if manifest.get("kind") != ARTIFACT_KIND:
        raise LibraryError(f"not a finetuned policy (kind {manifest.get('kind')!r})", path)
    spec = get_env_spec(manifest["env"])
    low, high = spec.disc_bounds()
    try:
        p = manifest["networks"]["policy"]
        actor = SkillActor(PolicyShape.from_dict(p), low, high)
        actor.load_state_dict(load_file(str(Path(path) / POLICY)))
    except (KeyError, TypeError, RuntimeError) as e:
        raise LibraryError(f"cannot build the policy from the manifest ({e})", path) from None
    actor.eval()
    actor.requires_grad_(False)
    return FinetunedPolicy(Path(path), manifest, actor, list(manifest["skill"]), digest)
