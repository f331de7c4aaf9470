"""The HRL baseline of the paper's Table 3: a TD3 manager over the skill space (issue 19).

The manager acts once per segment (the timescale of the task's reward changes, as in the
paper): from the current observation it outputs a skill z in the library's support, the fixed
pretrained skill policy runs z for the segment in the real task env, and the segment's summed
reward is the manager's reward. It starts from random weights and learns with TD3 (twin
critics, target policy smoothing, delayed actor updates) within a fixed budget of env steps;
its score is the return of its deterministic policy after the budget. The skill policy stays
fixed (the paper also reports finetuning it; not done here).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from trainer.agents.nets import mlp
from trainer.evaluation.seq_tasks import Runner


@dataclass(frozen=True)
class ManagerConfig:
    env_steps: int = 3000  # the budget (low-level env steps, all episodes together)
    hidden: int = 64
    lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.01
    expl_std: float = 0.2  # of the support's width
    target_noise: float = 0.1
    target_clip: float = 0.25
    updates_per_segment: int = 8
    batch_size: int = 64
    policy_delay: int = 2
    warmup_episodes: int = 5  # uniform random skills first
    seed: int = 0


def train_manager(runner: Runner, cfg: ManagerConfig) -> tuple[list[list[float]], dict[str, float]]:
    """Train a manager on ``runner``'s task within ``cfg.env_steps``; its greedy sequence and
    the figures of the run."""
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    lib = runner.lib
    low, high = (torch.as_tensor(b, dtype=torch.float32) for b in lib.support)
    n_seg, o, d = len(runner.compiled.segments), runner.obs_dim, lib.skill_dim
    # The segment index is part of the manager's state: the reward changes with it.
    state_dim = o + n_seg
    actor = nn.Sequential(mlp([state_dim, cfg.hidden, cfg.hidden, d]), nn.Sigmoid())
    critics = nn.ModuleList([mlp([state_dim + d, cfg.hidden, cfg.hidden, 1]) for _ in range(2)])
    actor_t, critics_t = copy.deepcopy(actor), copy.deepcopy(critics)
    a_opt = torch.optim.Adam(actor.parameters(), lr=cfg.lr)
    c_opt = torch.optim.Adam(critics.parameters(), lr=cfg.lr)
    buf: list[tuple[torch.Tensor, torch.Tensor, float, torch.Tensor, float]] = []

    def state(obs: np.ndarray, k: int) -> torch.Tensor:
        onehot = torch.zeros(n_seg)
        onehot[min(k, n_seg - 1)] = 1.0
        return torch.cat([torch.as_tensor(obs[:o], dtype=torch.float32), onehot])

    def to_skill(u: torch.Tensor) -> list[float]:  # u in [0, 1]^d -> the support
        return [float(x) for x in low + (high - low) * u.clamp(0.0, 1.0)]

    def update(step: int) -> None:
        idx = torch.randint(len(buf), (min(cfg.batch_size, len(buf)),), generator=gen)
        s, u, r, s2, done = (
            torch.stack([buf[i][0] for i in idx]),
            torch.stack([buf[i][1] for i in idx]),
            torch.tensor([buf[i][2] for i in idx]),
            torch.stack([buf[i][3] for i in idx]),
            torch.tensor([buf[i][4] for i in idx]),
        )
        with torch.no_grad():
            noise = (torch.randn_like(u) * cfg.target_noise).clamp(
                -cfg.target_clip, cfg.target_clip
            )
            u2 = (actor_t(s2) + noise).clamp(0.0, 1.0)
            q2 = torch.min(*(c(torch.cat([s2, u2], 1)).squeeze(1) for c in critics_t))
            target = r + cfg.gamma * (1.0 - done) * q2
        loss = torch.stack(
            [((c(torch.cat([s, u], 1)).squeeze(1) - target) ** 2).mean() for c in critics]
        ).sum()
        c_opt.zero_grad()
        loss.backward()
        c_opt.step()
        if step % cfg.policy_delay == 0:
            a_loss = -critics[0](torch.cat([s, actor(s)], 1)).mean()
            a_opt.zero_grad()
            a_loss.backward()
            a_opt.step()
            with torch.no_grad():
                for net, tgt in ((actor, actor_t), (critics, critics_t)):
                    for p, pt in zip(net.parameters(), tgt.parameters(), strict=True):
                        pt.mul_(1 - cfg.tau).add_(cfg.tau * p)

    spent0, episodes, updates, returns = runner.env_steps, 0, 0, []
    while runner.env_steps - spent0 + runner.task_steps <= cfg.env_steps:
        saved, obs = runner.start()
        total = 0.0
        for k in range(n_seg):
            s = state(obs, k)
            if episodes < cfg.warmup_episodes:
                u = torch.rand(d, generator=gen)
            else:
                with torch.no_grad():
                    u = (actor(s[None])[0] + cfg.expl_std * torch.randn(d, generator=gen)).clamp(
                        0, 1
                    )
            r, saved = runner.segment(saved, k, to_skill(u))
            obs = saved[2]
            total += r
            buf.append((s, u, r, state(obs, k + 1), float(k == n_seg - 1)))
            for _ in range(cfg.updates_per_segment):
                updates += 1
                update(updates)
        returns.append(total)
        episodes += 1
    # The greedy sequence of the trained manager (one more rollout, counted).
    saved, obs = runner.start()
    chosen = []
    for k in range(n_seg):
        with torch.no_grad():
            z = to_skill(actor(state(obs, k)[None])[0])
        chosen.append(z)
        _, saved = runner.segment(saved, k, z)
        obs = saved[2]
    figures = {
        "episodes": float(episodes),
        "updates": float(updates),
        "env_steps": float(runner.env_steps - spent0),
        "last_episode_returns_mean": float(np.mean(returns[-5:])) if returns else float("nan"),
    }
    return chosen, figures
