"""Skill-conditioned deterministic actor and twin critic (DDPG/TD3 family, as in CIC)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from trainer.agents.nets import BoxNormalizer, center_skill, fold_input_affine, mlp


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

    def for_skills(
        self, z: torch.Tensor, repeat: int = 1
    ) -> Callable[[torch.Tensor], torch.Tensor]:
        """obs (repeat * N, o) -> pi(obs, z) for N fixed skills z (N, d), each repeated
        ``repeat`` times (row r * N + i has skill i). The same function as ``forward``, with
        the skill's share of the first layer computed once and the observation box folded into
        it: a rollout calls it at every step, where the per-call overhead dominates."""
        layers = [m for m in self.net.children() if isinstance(m, nn.Linear)]
        first, hidden, last = layers[0], layers[1:-1], layers[-1]
        o = self.shape.obs_dim
        w_obs, bias = fold_input_affine(first, *self.normalize_obs.affine(), slice(0, o))
        skill_part = (center_skill(z) @ first.weight[:, o:].T + bias).repeat(repeat, 1)
        hidden_t = [(m.weight.T, m.bias) for m in hidden]
        last_t = (last.weight.T, last.bias)

        def act(obs: torch.Tensor) -> torch.Tensor:
            h = torch.addmm(skill_part, obs, w_obs).relu_()
            for w, b in hidden_t:
                h = torch.addmm(b, h, w).relu_()
            return torch.addmm(last_t[1], h, last_t[0]).tanh_()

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
