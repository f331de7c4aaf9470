"""CIC's contrastive skill discriminator (Laskin et al. 2022), as IRM uses it.

The intrinsic reward of a transition under skill z is the discriminator logit
    r_int(s, s', z) = <g(s, s'), h(z)> / T,
with g = normalize(pred_net([state_net(s), next_state_net(s')])) and
h = normalize(skill_net(z)). It is linear in h(z), which is what makes batched
EPIC exact (docs/architecture.md, "The math of batched EPIC").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, get_args

import torch
import torch.nn.functional as F
from torch import nn

from trainer.agents.nets import BoxNormalizer, center_skill, mlp

# "pair": g(s, s') as in CIC. "next": g(s') only -- the state net goes unused, so the reward is a
# function of the state reached and is never asked about a pair it has not seen.
DiscInputs = Literal["pair", "next"]


def check_choice(name: str, value: str, choices: Any) -> None:
    """A ValueError naming ``name`` unless ``value`` is one of the ``Literal`` ``choices``."""
    if value not in get_args(choices):
        raise ValueError(f"unknown {name} {value!r}; valid: {', '.join(get_args(choices))}")


def check_disc_inputs(value: str) -> None:
    check_choice("disc_inputs", value, DiscInputs)


@dataclass(frozen=True)
class DiscriminatorShape:
    state_dim: int
    skill_dim: int
    hidden: int = 64
    embed: int = 64
    temperature: float = 0.5
    inputs: DiscInputs = "pair"

    def __post_init__(self) -> None:  # also guards manifests read from disk
        check_disc_inputs(self.inputs)


class CICDiscriminator(nn.Module):
    def __init__(self, shape: DiscriminatorShape, low: torch.Tensor, high: torch.Tensor) -> None:
        super().__init__()
        self.shape = shape
        self.skill_dim = shape.skill_dim
        self.temperature = shape.temperature
        h, e = shape.hidden, shape.embed
        self.normalize_state = BoxNormalizer(low, high)
        # Not built at all for "next": a net that never runs would still be trained and stored.
        self.state_net = mlp([shape.state_dim, h, h, e]) if shape.inputs == "pair" else None
        self.next_state_net = mlp([shape.state_dim, h, h, e])
        self.pred_net = mlp([2 * e, h, e])
        self.skill_net = mlp([shape.skill_dim, h, h, e])

    # The state part and the skill part are separate so that EPIC can share
    # the state features across all candidate skills.
    def encode_state(self, s: torch.Tensor) -> torch.Tensor:
        if self.state_net is None:  # inputs "next": the first state carries nothing
            return torch.zeros(*s.shape[:-1], self.shape.embed, dtype=s.dtype, device=s.device)
        return self.state_net(self.normalize_state(s))

    def encode_next(self, s_next: torch.Tensor) -> torch.Tensor:
        return self.next_state_net(self.normalize_state(s_next))

    def combine(self, enc_s: torch.Tensor, enc_next: torch.Tensor) -> torch.Tensor:
        """Unit-norm pair embedding g from encoded states (shapes broadcast)."""
        enc_s, enc_next = torch.broadcast_tensors(enc_s, enc_next)
        return F.normalize(self.pred_net(torch.cat([enc_s, enc_next], dim=-1)), dim=-1)

    def embed_pairs(self, s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return self.combine(self.encode_state(s), self.encode_next(s_next))

    def embed_skills(self, z: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.skill_net(center_skill(z)), dim=-1)

    def reward(self, s: torch.Tensor, s_next: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """r_int(s, s', z), batched over the leading dims (z broadcasts)."""
        g = self.embed_pairs(s, s_next)
        hz = self.embed_skills(z)
        return (g * hz).sum(-1) / self.temperature

    def contrastive_logits(
        self, s: torch.Tensor, s_next: torch.Tensor, z: torch.Tensor
    ) -> torch.Tensor:
        """(B, B) logits: pair i against skill j; the positives are on the diagonal."""
        return self.embed_pairs(s, s_next) @ self.embed_skills(z).T / self.temperature

    def contrastive_loss(
        self, s: torch.Tensor, s_next: torch.Tensor, z: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """CPC loss and top-1 accuracy (chance = 1/B)."""
        logits = self.contrastive_logits(s, s_next, z)
        target = torch.arange(logits.shape[0], device=logits.device)
        loss = F.cross_entropy(logits, target)
        acc = (logits.argmax(dim=1) == target).float().mean()
        return loss, acc
