"""Skill-conditioned deterministic actor and twin critic (DDPG/TD3 family, as in CIC)."""

from __future__ import annotations

import torch
from torch import nn

from trainer.agents.nets import BoxNormalizer, center_skill, mlp


class SkillActor(nn.Module):
    """pi(s, z) -> action in [-1, 1]^a. Observations are normalised by the workspace box."""

    def __init__(
        self,
        obs_dim: int,
        skill_dim: int,
        action_dim: int,
        hidden: int,
        low: torch.Tensor,
        high: torch.Tensor,
    ) -> None:
        super().__init__()
        self.obs_dim, self.skill_dim, self.action_dim, self.hidden = (
            obs_dim,
            skill_dim,
            action_dim,
            hidden,
        )
        self.normalize_obs = BoxNormalizer(low, high)
        self.net = mlp([obs_dim + skill_dim, hidden, hidden, action_dim])

    def forward(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(torch.cat([self.normalize_obs(obs), center_skill(z)], dim=-1)))


class TwinCritic(nn.Module):
    def __init__(
        self,
        obs_dim: int,
        skill_dim: int,
        action_dim: int,
        hidden: int,
        low: torch.Tensor,
        high: torch.Tensor,
    ) -> None:
        super().__init__()
        self.normalize_obs = BoxNormalizer(low, high)
        in_dim = obs_dim + skill_dim + action_dim
        self.q1 = mlp([in_dim, hidden, hidden, 1])
        self.q2 = mlp([in_dim, hidden, hidden, 1])

    def forward(
        self, obs: torch.Tensor, z: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([self.normalize_obs(obs), center_skill(z), action], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    with torch.no_grad():
        for tp, sp in zip(target.parameters(), source.parameters(), strict=True):
            tp.lerp_(sp, tau)
