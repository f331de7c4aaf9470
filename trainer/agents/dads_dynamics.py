"""DADS's skill dynamics (Sharma et al. 2020), the discriminator side, as IRM uses it.

q(delta | s, z) predicts the change of state delta = s' - s under skill z as a mixture of
``components`` diagonal Gaussians. It is fitted by maximum likelihood on transitions of the skill
policies; the policy's reward is the DADS one (``rl_reward``)

    r_dads = log q(delta | s, z) - log (1/L) sum_l q(delta | s, z_l),   z_l ~ p(z) = U[0, 1]^d,

and the intrinsic reward IRM matches is the log-density itself, r_int = log q(delta | s, z)
(``reward``). The density is over the *normalised* delta delta_n = delta / delta_scale, so one
network fits state dimensions of very different step sizes. log q(delta) = log q_n(delta_n) -
sum(log delta_scale): a constant, which EPIC (Pearson) and the DADS ratio ignore.

As in the CIC discriminator, the first layer on [normalize(s), center_skill(z)] is split into a
state part and a skill part (the same function as one Linear on the concatenation), so batched
EPIC encodes every state once and shares it across all candidate skills (trainer.epic.dads).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from trainer.agents.nets import BoxNormalizer, center_skill

# Learned log-std (in normalised-delta units) is softly clamped to this range: a component
# collapsing onto a few training points would otherwise give arbitrarily large likelihoods,
# and a far too wide one makes the skill reward flat.
LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)

MixtureParams = tuple[torch.Tensor, torch.Tensor, torch.Tensor]
"""(log_weights (..., C), mean (..., C, d), log_std (..., C, d)) of a diagonal Gaussian mixture."""


@dataclass(frozen=True)
class DynamicsShape:
    """Size of a SkillDynamics.

    ``fixed_std=None`` learns a per-component, per-dimension log-std (softly clamped to
    [LOG_STD_MIN, LOG_STD_MAX]); a number fixes every std to it (normalised-delta units), as the
    DADS paper's default does, which turns maximum likelihood into a weighted regression.
    """

    state_dim: int
    skill_dim: int
    hidden: int = 64
    components: int = 4
    fixed_std: float | None = None

    def __post_init__(self) -> None:
        if min(self.state_dim, self.skill_dim, self.hidden, self.components) < 1:
            raise ValueError(f"every size of {self} must be >= 1")
        if self.fixed_std is not None and not self.fixed_std > 0:
            raise ValueError(f"fixed_std must be > 0, got {self.fixed_std}")


def _soft_clamp(x: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """Clamp with non-zero gradients everywhere (the PETS/MBPO log-variance bound)."""
    x = high - F.softplus(high - x)
    return low + F.softplus(x - low)


def mixture_log_prob(
    delta_n: torch.Tensor, log_w: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor
) -> torch.Tensor:
    """log sum_c w_c N(delta_n; mean_c, diag(exp(log_std_c))^2), batched (shapes broadcast).

    delta_n (..., d); log_w (..., C) normalised; mean, log_std (..., C, d) -> (...).
    Log-sum-exp over components, so far-away points give large negative values, not -inf.
    """
    z = (delta_n.unsqueeze(-2) - mean) * torch.exp(-log_std)
    per_comp = -0.5 * (z * z).sum(-1) - log_std.sum(-1) - mean.shape[-1] * _HALF_LOG_2PI
    return torch.logsumexp(log_w + per_comp, dim=-1)


def delta_scale_from(s: torch.Tensor, s_next: torch.Tensor, floor: float = 1e-6) -> torch.Tensor:
    """Typical one-step |delta| per dimension (mean absolute change), floored: a delta_scale."""
    return (s_next - s).abs().reshape(-1, s.shape[-1]).mean(dim=0).clamp_min(floor)


class SkillDynamics(nn.Module):
    """q(delta | s, z): a mixture of diagonal Gaussians over delta / delta_scale."""

    delta_scale: torch.Tensor

    def __init__(
        self,
        shape: DynamicsShape,
        low: torch.Tensor,
        high: torch.Tensor,
        delta_scale: torch.Tensor | float | None = None,
    ) -> None:
        super().__init__()
        self.shape = shape
        self.skill_dim = shape.skill_dim
        self.state_dim = shape.state_dim
        self.components = shape.components
        h, c, d = shape.hidden, shape.components, shape.state_dim
        if low.numel() != d or high.numel() != d:
            raise ValueError(
                f"low and high must have {d} entries, got {low.numel()}, {high.numel()}"
            )
        self.normalize_state = BoxNormalizer(low, high)
        # First hidden layer = relu(state_in(normalize(s)) + skill_in(center_skill(z))).
        self.state_in = nn.Linear(d, h)
        self.skill_in = nn.Linear(shape.skill_dim, h, bias=False)
        n_std = 0 if shape.fixed_std is not None else c * d
        # mlp([h, h, out]) with an in-place ReLU on the Linear's own output (autograd-safe, and
        # it saves an allocation per call: about a quarter of the trunk's time on CPU). The same
        # state_dict keys as mlp().
        self.trunk = nn.Sequential(
            nn.Linear(h, h), nn.ReLU(inplace=True), nn.Linear(h, c + c * d + n_std)
        )
        # A buffer, so the scale the trainer chose travels in the state_dict with the weights.
        self.register_buffer("delta_scale", torch.ones(d))
        if delta_scale is not None:
            self.set_delta_scale(delta_scale)

    def set_delta_scale(self, scale: torch.Tensor | float) -> None:
        """Fix the unit of the modelled delta, e.g. to delta_scale_from(s, s') of training data."""
        t = torch.as_tensor(scale, dtype=self.delta_scale.dtype).flatten()
        t = t.expand(self.state_dim) if t.numel() == 1 else t
        if t.shape != (self.state_dim,) or not bool((t > 0).all()) or not bool(t.isfinite().all()):
            raise ValueError(f"delta_scale must be positive and finite, ({self.state_dim},)")
        with torch.no_grad():
            self.delta_scale.copy_(t)

    # The state part and the skill part are separate so that EPIC can share the state
    # features across all candidate skills.
    def encode_state(self, s: torch.Tensor) -> torch.Tensor:
        """State part of the first layer's pre-activation, (..., hidden). Independent of z."""
        return self.state_in(self.normalize_state(s))

    def encode_skill(self, z: torch.Tensor) -> torch.Tensor:
        """Skill part of the first layer's pre-activation, (..., hidden)."""
        return self.skill_in(center_skill(z))

    def heads(self, pre: torch.Tensor, consume: bool = False) -> MixtureParams:
        """Mixture parameters from the summed first-layer pre-activation (..., hidden).

        consume=True lets it apply the ReLU to pre in place: pass it only for a temporary.
        """
        out = self.trunk(pre.relu_() if consume else torch.relu(pre))
        c, d = self.components, self.state_dim
        lead = out.shape[:-1]
        log_w = torch.log_softmax(out[..., :c], dim=-1)
        mean = out[..., c : c + c * d].reshape(*lead, c, d)
        if self.shape.fixed_std is not None:
            log_std = torch.full_like(mean, math.log(self.shape.fixed_std))
        else:
            # contiguous: softplus on the strided slice measured 10x slower on CPU
            raw = out[..., c + c * d :].contiguous().view(*lead, c, d)
            log_std = _soft_clamp(raw, LOG_STD_MIN, LOG_STD_MAX)
        return log_w, mean, log_std

    def params(self, s: torch.Tensor, z: torch.Tensor) -> MixtureParams:
        """One network evaluation per (state, skill): leading dims of s and z broadcast."""
        return self.heads(self.encode_state(s) + self.encode_skill(z), consume=True)

    log_prob_delta = staticmethod(mixture_log_prob)

    def normalized_delta(self, s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return (s_next - s) / self.delta_scale.to(s.dtype)

    def reward(self, s: torch.Tensor, s_next: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """r_int(s, s', z) = log q_n((s' - s) / delta_scale | s, z), batched (z broadcasts).

        In normalised-delta units: the true log q(s' - s) differs by the constant
        -sum(log delta_scale), irrelevant under EPIC. (It does shift L1/L2 ablation losses.)
        """
        log_w, mean, log_std = self.params(s, z)
        return mixture_log_prob(self.normalized_delta(s, s_next), log_w, mean, log_std)

    def loss(
        self, s: torch.Tensor, s_next: torch.Tensor, z: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Negative log-likelihood of the observed deltas (batch mean) and detached diagnostics."""
        log_w, mean, log_std = self.params(s, z)
        delta_n = self.normalized_delta(s, s_next)
        nll = -mixture_log_prob(delta_n, log_w, mean, log_std).mean()
        with torch.no_grad():
            pred = (log_w.exp().unsqueeze(-1) * mean).sum(-2)  # mixture mean
            metrics = {
                "nll": nll.detach(),
                "mse": ((pred - delta_n) ** 2).mean(),
                "std": log_std.exp().mean(),
            }
        return nll, metrics

    @torch.no_grad()
    def rl_reward(
        self,
        s: torch.Tensor,
        s_next: torch.Tensor,
        z: torch.Tensor,
        gen: torch.Generator,
        n_prior: int = 64,
    ) -> torch.Tensor:
        """DADS reward log q(delta|s,z) - log (1/L) sum_l q(delta|s,z_l), z_l ~ U[0,1]^d, (B,).

        The L = n_prior alternative skills are drawn per row with gen, and all B * L densities
        come from one network call on the shared state encoding. Log-sum-exp keeps it finite when
        the densities underflow. Leading dims of s are kept: (...,) for s (..., d).
        """
        if n_prior < 1:
            raise ValueError(f"n_prior must be >= 1, got {n_prior}")
        s2 = s.reshape(-1, self.state_dim)
        b = s2.shape[0]
        delta_n = self.normalized_delta(s2, s_next.reshape(-1, self.state_dim))
        enc_s = self.encode_state(s2)
        z2 = torch.as_tensor(z, dtype=enc_s.dtype, device=s.device).expand(b, self.skill_dim)
        own = mixture_log_prob(delta_n, *self.heads(enc_s + self.encode_skill(z2), consume=True))
        prior = torch.rand(
            b, n_prior, self.skill_dim, generator=gen, device=gen.device, dtype=enc_s.dtype
        ).to(s.device)
        alt = mixture_log_prob(
            delta_n.unsqueeze(1),
            *self.heads(enc_s.unsqueeze(1) + self.encode_skill(prior), consume=True),
        )
        r = own - (torch.logsumexp(alt, dim=1) - math.log(n_prior))
        return r.reshape(s.shape[:-1])
