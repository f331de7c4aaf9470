"""Batched zero-shot rollouts of skills: K skills (or K skill sequences) stepped together."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from trainer.agents.actor_critic import SkillActor
from trainer.common import cancel
from trainer.envs import EnvSpec, TaskReward, make_batched_env

__all__ = [
    "TaskReward",
    "episode_returns",
    "make_batched_env",
    "rollout_sequence",
    "rollout_skills",
]


@torch.no_grad()
def rollout_sequence(
    actor: SkillActor, spec: EnvSpec, skills: torch.Tensor, steps: Sequence[int]
) -> torch.Tensor:
    """Roll out K skill sequences from the env's start state with the deterministic policy.

    ``skills`` is (K, S, d): segment k runs skill skills[:, k] for steps[k] steps.
    Returns the visited states (K, sum(steps) + 1, obs_dim), the start state first.
    Envs without a torch twin are stepped in chunks of ``spec.batch_limit``.
    """
    if skills.dim() != 3 or skills.shape[1] != len(steps):
        raise ValueError("skills must be (K, segments, skill_dim) with one entry per segment")
    chunk = spec.batch_limit
    if skills.shape[0] > chunk:
        return torch.cat(
            [
                rollout_sequence(actor, spec, skills[i : i + chunk], steps)
                for i in range(0, skills.shape[0], chunk)
            ]
        )
    env = make_batched_env(spec, skills.shape[0])
    try:
        obs = env.reset()
        states = [obs]
        for k, n in enumerate(steps):
            z = skills[:, k]
            for _ in range(n):
                cancel.checkpoint()
                obs = env.step(actor(obs, z))
                states.append(obs)
    finally:
        env.close()
    return torch.stack(states, dim=1)


def rollout_skills(
    actor: SkillActor, spec: EnvSpec, skills: torch.Tensor, steps: int | None = None
) -> torch.Tensor:
    """One skill held for the whole episode (default: the env's horizon). (K, T + 1, obs_dim)."""
    return rollout_sequence(actor, spec, skills[:, None, :], [steps or spec.horizon])


def episode_returns(
    states: torch.Tensor,
    rewards: Sequence[TaskReward],
    steps: Sequence[int],
    spec: EnvSpec | None = None,
) -> torch.Tensor:
    """Sum of each segment's reward over its own transitions: (K,).

    Task rewards are compiled against the discriminator's features: with ``spec``, full
    observations are projected onto them first (planar's observation is already that space).
    """
    if spec is not None:
        states = spec.disc_state(states)
    total = torch.zeros(states.shape[0])
    t = 0
    for reward, n in zip(rewards, steps, strict=True):
        s, s_next = states[:, t : t + n], states[:, t + 1 : t + n + 1]
        k = states.shape[0]
        r = reward(s.reshape(k * n, -1), s_next.reshape(k * n, -1)).reshape(k, n)
        total += r.sum(dim=1)
        t += n
    return total
