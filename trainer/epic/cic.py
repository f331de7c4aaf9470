"""Batched CIC matching: EPIC of CIC's intrinsic reward in closed form (docs/architecture.md).

The CIC intrinsic reward (the paper's logit cos(g(s, s'), h(z)) / T) is linear in the unit skill
embedding h(z), so its canonicalisation is Phi h(z) / T with a z-independent N x e matrix Phi (the
canonicalisation of trainer.epic.distance applied to the pair embeddings g), and scoring K
candidates costs O(K e^2) (``CICMatchingContext``, ``TaskMatcher``). ``AblationMatcher`` holds
the L1/L2 (+scale) matching-metric ablations on the Pearson pairs.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, cast

import torch
from torch import Tensor

from trainer.common import cancel
from trainer.common.batch import coalesce
from trainer.common.losses import LossFn, Scorer, owner
from trainer.epic.context import ABLATION_METRICS, AblationMetric, CanonicalisingContext
from trainer.epic.distance import (
    _EPS64,
    DEFAULT_MAX_PAIRS,
    RewardFn,
    constant_tol,
    pairs_reward,
    rho_to_distance,
)
from trainer.epic.sampling import EpicSamples

logger = logging.getLogger(__name__)


class CICLike(Protocol):
    """What the fast path needs from a discriminator (CICDiscriminator satisfies it)."""

    temperature: float
    skill_dim: int

    def encode_state(self, s: Tensor) -> Tensor: ...
    def encode_next(self, s_next: Tensor) -> Tensor: ...
    def combine(self, enc_s: Tensor, enc_next: Tensor) -> Tensor: ...
    def embed_skills(self, z: Tensor) -> Tensor: ...
    def parameters(self) -> Any: ...


class _Parametrised(Protocol):
    def parameters(self) -> Any: ...


def param_dtype(net: _Parametrised) -> torch.dtype:
    """dtype of a network's parameters (a CICLike discriminator or a SkillDynamics)."""
    return cast(Tensor, next(iter(net.parameters()))).dtype


def embed(disc: CICLike, z: Tensor) -> Tensor:
    """h(z) for candidates (K, skill_dim) (or one (skill_dim,)), as float64 (K, e)."""
    z = torch.atleast_2d(torch.as_tensor(z))
    if z.shape[-1] != disc.skill_dim:
        raise ValueError(f"candidates must be (K, {disc.skill_dim}), got {tuple(z.shape)}")
    return disc.embed_skills(z.to(param_dtype(disc))).to(torch.float64)


class TaskMatcher:
    """EPIC loss of candidate skills against one external reward; O(K e^2) per call.

    rho(z) = h(z).v / (sqrt(h(z)^T Sigma h(z)) |c|): the temperature cancels. Differentiable in z.
    """

    def __init__(self, disc: CICLike, sigma: Tensor, v: Tensor, c_norm: float, q_tol: float):
        self.disc = disc
        self.sigma = sigma
        self.v = v
        self.c_norm = c_norm
        self.q_tol = q_tol

    @property
    def batch_key(self) -> tuple[str, int, int]:
        """What matchers that score in one pass share: the discriminator and the context."""
        return ("cic-loss", id(self.disc), id(self.sigma))

    def loss(self, z: Tensor) -> Tensor:
        """EPIC distance per candidate, (K,) float64; differentiable in z. Without a gradient,
        the candidates of concurrent requests on the same context are scored in one pass where
        the service batches (trainer.runtime.batching)."""
        if torch.is_grad_enabled() and z.requires_grad:  # GD: its own graph
            return _loss_batch([(self, z)])[0]
        with torch.no_grad():
            return coalesce(self.batch_key, _loss_batch, (self, z))

    __call__ = loss

    def scorer(self) -> Scorer:
        """How batched searches score this matcher's candidates with other tasks' on the same
        context (trainer.selection.batched_search)."""
        return Scorer(self.batch_key, _score_many)


def _score_many(pairs: Sequence[tuple[LossFn, Tensor]]) -> list[Tensor]:
    return _loss_batch([(cast(TaskMatcher, owner(loss)), z) for loss, z in pairs])


def _loss_batch(items: Sequence[tuple[TaskMatcher, Tensor]]) -> list[Tensor]:
    """The EPIC distances of several matchers' candidates on one context (one discriminator
    and sigma), every candidate embedded and sigma-normed in one pass; one matcher's alone.

    rho(z) = h(z).v / (sqrt(h(z)^T Sigma h(z)) |c|): the temperature cancels. rho is 0 for a
    constant external reward and NaN (distance +inf) for a non-finite one, and 0 where the
    intrinsic reward is numerically constant (q below the matcher's tolerance). Products with
    each task's v stay per task and the rest is element by element, so a candidate's value
    depends on the batch only through the float32 embedding of a larger batch."""
    first = items[0][0]
    sizes = [int(z.shape[0]) for _, z in items]
    h = embed(first.disc, torch.cat([z for _, z in items]))
    q = ((h @ first.sigma) * h).sum(dim=-1)  # |centred C(r_int)|^2 * T^2
    hv = torch.cat([hk @ m.v for (m, _), hk in zip(items, h.split(sizes), strict=True)])

    def per_row(values: list[float]) -> Tensor:
        return torch.tensor(values, dtype=torch.float64).repeat_interleave(torch.tensor(sizes))

    q_tol = per_row([m.q_tol for m, _ in items])
    c_norm = per_row([m.c_norm for m, _ in items])
    denom = torch.sqrt(torch.maximum(q, q_tol.clamp_min(torch.finfo(q.dtype).tiny))) * c_norm
    rho = torch.where(q > q_tol, hv / denom, torch.zeros_like(q)).clamp(-1.0, 1.0)
    rho = torch.where(c_norm == 0.0, torch.zeros_like(rho), rho)
    rho = torch.where(torch.isfinite(c_norm), rho, torch.full_like(rho, math.nan))
    return list(rho_to_distance(rho).split(sizes))


class AblationMatcher:
    """Matching-metric ablations on the Pearson pairs, no canonicalisation (the paper's ablation).

    r_int = G h(z)^T / T with G = g(S, S') (the temperature matters: L1/L2 are not
    scale-invariant). "+scale" metrics first fit the best a >= 0 for a * r_int per candidate:
    L2 in closed form, a = max(0, <r_int, r_ext> / <r_int, r_int>); L1 as the weighted median of
    r_ext_i / r_int_i with weights |r_int_i| (the exact minimiser of sum |a r_int_i - r_ext_i|,
    a convex piecewise-linear function), projected onto a >= 0 (exact, since it is convex).
    """

    def __init__(self, disc: CICLike, g_pairs: Tensor, r_ext: Tensor, metric: AblationMetric):
        self._set_target(r_ext, g_pairs.shape[0], metric)
        self.disc = disc
        self.g_pairs = g_pairs.to(torch.float64)

    def _set_target(self, r_ext: Tensor, n: int, metric: AblationMetric) -> None:
        """Check and keep the external reward on the n Pearson pairs and the metric."""
        if metric not in ABLATION_METRICS:
            raise ValueError(f"unknown metric {metric!r}; valid: {', '.join(ABLATION_METRICS)}")
        if r_ext.shape != (n,):
            raise ValueError(f"r_ext must be ({n},), got {tuple(r_ext.shape)}")
        self.r_ext = r_ext.detach().to(torch.float64)
        self.metric = metric

    def intrinsic(self, z: Tensor) -> Tensor:
        """r_int on the Pearson pairs for every candidate, (K, N) float64."""
        return embed(self.disc, z) @ self.g_pairs.T / self.disc.temperature

    def scale(self, r_int: Tensor) -> Tensor:
        """Best a >= 0 per row of r_int (K, N) for the metric (ones for unscaled metrics)."""
        y = self.r_ext
        if self.metric == "l2_scale":
            xx = (r_int * r_int).sum(dim=-1)
            a = torch.where(
                xx > 0, (r_int * y).sum(dim=-1) / xx.clamp_min(1e-300), torch.zeros_like(xx)
            )
        elif self.metric == "l1_scale":
            a = _weighted_median(
                y / torch.where(r_int == 0, torch.ones_like(r_int), r_int), r_int.abs()
            )
        else:
            return torch.ones(r_int.shape[0], dtype=torch.float64)
        return a.clamp_min(0.0)

    def loss(self, z: Tensor) -> Tensor:
        r_int = self.intrinsic(z)
        diff = self.scale(r_int).unsqueeze(-1) * r_int - self.r_ext
        if self.metric in ("l1", "l1_scale"):
            return diff.abs().mean(dim=-1)
        return (diff * diff).mean(dim=-1)

    __call__ = loss


def _weighted_median(values: Tensor, weights: Tensor) -> Tensor:
    """Row-wise lower weighted median of values (K, N) with weights >= 0 (K, N) -> (K,).

    Rows with zero total weight give 0.
    """
    order = torch.argsort(values, dim=-1)
    v = torch.gather(values, -1, order)
    cum = torch.cumsum(torch.gather(weights, -1, order), dim=-1)
    total = cum[:, -1:]
    idx = torch.searchsorted(cum.detach().contiguous(), (0.5 * total).detach().contiguous())
    med = torch.gather(v, -1, idx.clamp_max(v.shape[-1] - 1)).squeeze(-1)
    return torch.where(total.squeeze(-1) > 0, med, torch.zeros_like(med))


@dataclass(frozen=True, eq=False, repr=False)
class CICMatchingContext(CanonicalisingContext[TaskMatcher]):
    """State features of a CIC discriminator on fixed EPIC samples, computed once.

    Phi_i = g(s_i, s'_i) + gamma mean_j g(s'_i, X_j) - mean_j g(s_i, X_j)   (N, e)
    phi_c = Phi minus its column means, sigma = phi_c^T phi_c (float64). Every state is encoded
    once; only ``combine`` runs on the 2 N M canonical pairs (chunked, no grad).
    """

    disc: CICLike
    samples: EpicSamples
    phi_c: Tensor
    sigma: Tensor
    g_pairs: Tensor
    phi_scale: float

    @classmethod
    def build(
        cls, disc: CICLike, samples: EpicSamples, max_pairs: int = DEFAULT_MAX_PAIRS
    ) -> CICMatchingContext:
        t0 = time.perf_counter()
        samples = samples.to(param_dtype(disc))
        gamma, rows = samples.gamma, max(1, max_pairs // samples.m)
        with torch.no_grad():
            enc_s = disc.encode_state(samples.s)
            enc_sn_first = disc.encode_state(samples.s_next)  # s'_i as first state of r(s'_i, X_j)
            g_pairs = disc.combine(enc_s, disc.encode_next(samples.s_next))
            shared_next = disc.encode_next(samples.canonical) if samples.mode == "shared" else None

            def encode_canonical(anchors: Tensor) -> Tensor:
                # encode_next of the canonical states X_j(x) around a chunk's anchors: (n|1, M, e)
                if shared_next is not None:
                    return shared_next.unsqueeze(0)
                return disc.encode_next(samples.canonical_for(anchors))

            def mean_g(first_enc: Tensor, next_enc: Tensor) -> Tensor:
                # mean_j g(x_i, X_j) for a chunk: (n, e)
                return disc.combine(first_enc.unsqueeze(1), next_enc).mean(dim=1)

            parts = []
            for a in range(0, samples.n, rows):
                cancel.checkpoint()
                b = a + rows
                around_s = encode_canonical(samples.s[a:b])
                # Anchor "first" draws both terms' canonical states around s_i: encode them once.
                around_next = (
                    around_s if samples.anchor == "first" else encode_canonical(samples.s_next[a:b])
                )
                from_next = mean_g(enc_sn_first[a:b], around_next)
                from_s = mean_g(enc_s[a:b], around_s)
                parts.append(g_pairs[a:b] + gamma * from_next - from_s)
            phi = torch.cat(parts).to(torch.float64)
        phi_c = phi - phi.mean(dim=0, keepdim=True)
        ctx = cls(disc, samples, phi_c, phi_c.T @ phi_c, g_pairs, float(phi.norm(dim=1).max()))
        logger.debug(
            "CIC matching context: N=%d M=%d e=%d in %.1f ms",
            samples.n,
            samples.m,
            phi.shape[1],
            1e3 * (time.perf_counter() - t0),
        )
        return ctx

    def task(self, c_ext: Tensor) -> TaskMatcher:
        """Matcher for an external reward given by its canonicalised vector C(r_ext), (N,)."""
        if c_ext.shape != (self.samples.n,):
            raise ValueError(f"c_ext must be ({self.samples.n},), got {tuple(c_ext.shape)}")
        c = c_ext.detach().to(torch.float64)
        cc = c - c.mean()
        c_norm = float(cc.norm())
        if c_norm <= float(constant_tol(c)):
            c_norm = 0.0
        # Same "numerically constant" rule as batched_pearson_rho, in terms of sqrt(q) = |centred Phi h|.
        # phi_scale bounds max_i |Phi_i h|, as |h| = 1.
        q_tol = (16.0 * _EPS64 * math.sqrt(self.samples.n) * self.phi_scale) ** 2
        return TaskMatcher(self.disc, self.sigma, self.phi_c.T @ cc, c_norm, q_tol)

    def ablation(self, reward_fn: RewardFn, metric: AblationMetric) -> AblationMatcher:
        """L1/L2 (+scale) matcher against reward_fn on the Pearson pairs."""
        r_ext = pairs_reward(reward_fn, self.samples)
        return AblationMatcher(self.disc, self.g_pairs, r_ext, metric)

    def to_tensors(self) -> dict[str, Tensor]:
        """Everything but the discriminator, as named tensors (safetensors-ready)."""
        out = {
            "phi_c": self.phi_c,
            "sigma": self.sigma,
            "g_pairs": self.g_pairs,
            "phi_scale": torch.tensor(self.phi_scale, dtype=torch.float64),
        }
        out = {k: v.detach().contiguous().clone() for k, v in out.items()}
        out.update(self.samples.to_tensors(prefix="samples."))
        return out

    @classmethod
    def from_tensors(cls, disc: CICLike, tensors: Mapping[str, Tensor]) -> CICMatchingContext:
        samples = EpicSamples.from_tensors(tensors, prefix="samples.")
        return cls(
            disc,
            samples,
            tensors["phi_c"],
            tensors["sigma"],
            tensors["g_pairs"],
            float(tensors["phi_scale"]),
        )
