"""CIC pretraining (Laskin et al. 2022) on a batched env, CleanRL style: one readable file.

RL reward = kNN particle entropy (APT) of the reached state + the discriminator's
positive logit. Without the logit term every skill ends in the same place and the
discriminator stays at chance (measured), so both weights default to 1.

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
from typing import Any, Literal

import torch
import torch.nn.functional as F

from trainer.agents.actor_critic import SkillActor, TwinCritic, soft_update
from trainer.agents.cic_discriminator import CICDiscriminator, DiscriminatorShape
from trainer.envs import get_env_spec
from trainer.envs.planar import BatchedPlanar

log = logging.getLogger(__name__)

PairMode = Literal["step", "start"]
# Called every log interval with (env_steps_done, env_steps_total, metrics); return False to stop.
ProgressFn = Callable[[int, int, dict[str, float]], bool]


@dataclass
class CICConfig:
    env: str = "planar"
    skill_dim: int = 4
    steps: int = 1_000_000  # env steps, summed over the parallel envs
    seed: int = 0
    n_envs: int = 32
    batch_size: int = 512
    buffer_size: int = 300_000
    learning_starts: int = 8_192
    hidden: int = 128  # 256 halves the updates per second on this CPU
    disc_hidden: int = 64
    embed: int = 64
    temperature: float = 0.5
    lr: float = 3e-4
    disc_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.01
    expl_std_start: float = 1.0
    expl_std_end: float = 0.1
    expl_decay_steps: int = 150_000  # skills separate only once the noise is low
    target_noise: float = 0.2
    target_noise_clip: float = 0.5
    knn_k: int = 16
    apt_weight: float = 1.0
    logit_weight: float = 1.0
    pair_mode: PairMode = "step"
    threads: int = 1
    log_every: int = 500  # updates

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class PretrainResult:
    config: CICConfig
    actor: SkillActor
    discriminator: CICDiscriminator
    metrics: list[dict[str, float]] = field(default_factory=list)
    wall_s: float = 0.0
    env_steps: int = 0
    updates: int = 0
    completed: bool = True


class ReplayBuffer:
    """Fixed-size ring of transitions kept as preallocated tensors."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, skill_dim: int) -> None:
        self.capacity = capacity
        self.obs = torch.zeros(capacity, obs_dim)
        self.action = torch.zeros(capacity, action_dim)
        self.next_obs = torch.zeros(capacity, obs_dim)
        self.skill = torch.zeros(capacity, skill_dim)
        self.start = torch.zeros(capacity, obs_dim)
        self.size = 0
        self._next = 0

    def add(self, obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor,
            skill: torch.Tensor, start: torch.Tensor) -> None:
        n = obs.shape[0]
        idx = (torch.arange(n) + self._next) % self.capacity
        self.obs[idx], self.action[idx], self.next_obs[idx] = obs, action, next_obs
        self.skill[idx], self.start[idx] = skill, start
        self._next = (self._next + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch: int, gen: torch.Generator) -> tuple[torch.Tensor, ...]:
        idx = torch.randint(0, self.size, (batch,), generator=gen)
        return self.obs[idx], self.action[idx], self.next_obs[idx], self.skill[idx], self.start[idx]


class RunningMean:
    def __init__(self) -> None:
        self.mean = 1.0
        self.count = 0

    def update(self, x: float) -> float:
        self.count += 1
        self.mean += (x - self.mean) / min(self.count, 1000)
        return self.mean


def apt_reward(x: torch.Tensor, k: int, scale: RunningMean) -> torch.Tensor:
    """Particle-entropy reward: log(1 + mean distance to the k nearest states in the batch)."""
    d = torch.cdist(x, x)
    knn = d.topk(k + 1, dim=1, largest=False).values[:, 1:].mean(dim=1)
    return torch.log1p(knn / max(scale.update(float(knn.mean())), 1e-8))


def skill_support(skill_dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.zeros(skill_dim), torch.ones(skill_dim)


def pretrain_cic(cfg: CICConfig, progress: ProgressFn | None = None) -> PretrainResult:
    """Train a CIC skill library; deterministic for a given config (seeded, single thread)."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    spec = get_env_spec(cfg.env)
    if spec.name != "planar":
        raise ValueError(f"CIC pretraining on {spec.name!r} is not implemented yet")
    env = BatchedPlanar(cfg.n_envs)
    low, high = spec.disc_bounds()
    obs_dim, act_dim, d = spec.obs_dim, spec.action_dim, cfg.skill_dim

    actor = SkillActor(obs_dim, d, act_dim, cfg.hidden, low, high)
    critic_in = obs_dim * (2 if cfg.pair_mode == "start" else 1)
    crit_low = torch.cat([low, low]) if cfg.pair_mode == "start" else low
    crit_high = torch.cat([high, high]) if cfg.pair_mode == "start" else high
    critic = TwinCritic(critic_in, d, act_dim, cfg.hidden, crit_low, crit_high)
    actor_t, critic_t = copy.deepcopy(actor), copy.deepcopy(critic)
    disc = CICDiscriminator(
        DiscriminatorShape(spec.disc_dim, d, cfg.disc_hidden, cfg.embed, cfg.temperature), low, high
    )
    opt_actor = torch.optim.Adam(actor.parameters(), lr=cfg.lr)
    opt_critic = torch.optim.Adam(critic.parameters(), lr=cfg.lr)
    opt_disc = torch.optim.Adam(disc.parameters(), lr=cfg.disc_lr)
    buffer = ReplayBuffer(cfg.buffer_size, obs_dim, act_dim, d)
    apt_scale = RunningMean()

    def critic_obs(obs: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
        return torch.cat([obs, start], dim=-1) if cfg.pair_mode == "start" else obs

    result = PretrainResult(cfg, actor, disc)
    iters = cfg.steps // cfg.n_envs
    obs = env.reset()
    t = 0
    z = torch.zeros(cfg.n_envs, d)
    start = obs.clone()
    window: dict[str, list[float]] = {}
    t0 = time.perf_counter()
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
        buffer.add(obs, action, next_obs, z, start)
        obs, t = next_obs, t + 1
        if t == spec.horizon:
            obs, t = env.reset(), 0

        if buffer.size < cfg.learning_starts:
            continue
        b_obs, b_act, b_next, b_z, b_start = buffer.sample(cfg.batch_size, gen)
        pair_s = b_start if cfg.pair_mode == "start" else b_obs

        disc_loss, disc_acc = disc.contrastive_loss(pair_s, b_next, b_z)
        opt_disc.zero_grad(set_to_none=True)
        disc_loss.backward()
        opt_disc.step()

        with torch.no_grad():
            r_apt = apt_reward(disc.normalize_state(b_next), cfg.knn_k, apt_scale)
            r_logit = disc.reward(pair_s, b_next, b_z)
            reward = cfg.apt_weight * r_apt + cfg.logit_weight * r_logit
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
            ("disc_loss", disc_loss.item()), ("disc_acc", disc_acc.item()),
            ("critic_loss", critic_loss.item()), ("actor_loss", actor_loss.item()),
            ("reward_apt", float(r_apt.mean())), ("reward_logit", float(r_logit.mean())),
        ):
            window.setdefault(k, []).append(v)
        if result.updates % cfg.log_every == 0 or it == iters - 1:
            point = {k: sum(v) / len(v) for k, v in window.items()}
            point.update(env_steps=float(env_steps), updates=float(result.updates),
                         wall_s=time.perf_counter() - t0, chance_acc=1.0 / cfg.batch_size)
            window.clear()
            result.metrics.append(point)
            log.info("step %d/%d disc_acc %.3f disc_loss %.3f critic %.3f", env_steps, cfg.steps,
                     point["disc_acc"], point["disc_loss"], point["critic_loss"])
            if progress is not None and progress(env_steps, cfg.steps, point) is False:
                result.completed = False
                break
    result.wall_s = time.perf_counter() - t0
    result.env_steps = min(cfg.steps, (it + 1) * cfg.n_envs) if iters else 0
    return result
