"""Skill-conditioned deterministic actor and twin critic (DDPG/TD3 family, as in CIC)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from trainer.agents.nets import BoxNormalizer, center_skill, mlp


@dataclass(frozen=True)
class PolicyShape:
    """Sizes of a SkillActor, or of a TwinCritic (whose ``obs_dim`` may be a pair of states)."""

    obs_dim: int
    skill_dim: int
    action_dim: int
    hidden: int

    @classmethod
    def from_dict(cls, entry: Mapping[str, Any]) -> PolicyShape:
        """From an artifact manifest's ``networks.policy`` entry (``asdict`` of a shape)."""
        return cls(entry["obs_dim"], entry["skill_dim"], entry["action_dim"], entry["hidden"])


class SkillActor(nn.Module):
    """pi(s, z) -> action in [-1, 1]^a. Observations are normalised by the workspace box."""

    def __init__(self, shape: PolicyShape, low: torch.Tensor, high: torch.Tensor) -> None:
        super().__init__()
        self.shape = shape
        h = shape.hidden
        self.normalize_obs = BoxNormalizer(low, high)
        self.net = mlp([shape.obs_dim + shape.skill_dim, h, h, shape.action_dim])

    def forward(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(torch.cat([self.normalize_obs(obs), center_skill(z)], dim=-1)))

    def for_skills(self, z: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        """obs -> pi(obs, z) for fixed skills z (..., d): the skill's share of the first layer
        is computed once, not at every step of a rollout (the same function as ``forward``)."""
        first, rest = self.net[0], self.net[1:]
        assert isinstance(first, nn.Linear)
        o = self.shape.obs_dim
        skill_part = center_skill(z) @ first.weight[:, o:].T + first.bias
        w_obs = first.weight[:, :o]

        def act(obs: torch.Tensor) -> torch.Tensor:
            return torch.tanh(rest(skill_part + self.normalize_obs(obs) @ w_obs.T))

        return act


class TwinCritic(nn.Module):
    def __init__(self, shape: PolicyShape, low: torch.Tensor, high: torch.Tensor) -> None:
        super().__init__()
        self.normalize_obs = BoxNormalizer(low, high)
        in_dim, h = shape.obs_dim + shape.skill_dim + shape.action_dim, shape.hidden
        self.q1 = mlp([in_dim, h, h, 1])
        self.q2 = mlp([in_dim, h, h, 1])

    def forward(
        self, obs: torch.Tensor, z: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([self.normalize_obs(obs), center_skill(z), action], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    with torch.no_grad():
        for tp, sp in zip(target.parameters(), source.parameters(), strict=True):
            tp.lerp_(sp, tau)
