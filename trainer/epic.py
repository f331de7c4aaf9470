"""EPIC distance between rewards, and the batched CIC matching loss (DESIGN.md section 4).

A reward is a batched function ``r(s, s') -> (B,)`` of transitions. EPIC canonicalises it on
sampled transitions (the constant term dropped, Pearson ignores it)

    C(r)_i = r(s_i, s'_i) + gamma * mean_j r(s'_i, X_j(s'_i)) - mean_j r(s_i, X_j(s_i))

and compares two rewards by D = sqrt((1 - rho(C(r_a), C(r_b))) / 2), rho the Pearson correlation
clipped to [-1, 1]. The canonical next-states X_j(x) are one shared set X_j ("workspace", the EPIC
reference) or x plus shared offsets ("local", "gaussian").

Potential shaping F = gamma * Phi(s') - Phi(s) is removed exactly (up to a constant, which Pearson
ignores) only with a shared canonical set: there C(F)_i = (gamma^2 - gamma) * mean_j Phi(X_j). With
per-state canonical sets the residual is C(F)_i = gamma * (gamma * Pbar(s'_i) - Pbar(s_i)), with
Pbar(x) = mean_j Phi(X_j(x)) — itself a shaping term, so "local" and "gaussian" canonicalisation are
NOT shaping-invariant. That is what the algebra says; tests check both identities.

The CIC intrinsic reward is linear in the skill embedding h(z), so its canonicalisation is
Phi h(z) / T with a z-independent N x e matrix Phi, and scoring K candidates costs O(K e^2)
(``CICMatchingContext``). ``GenericMatcher`` is the slow exact path for any r_int(s, s', z), and the
``*_reference`` functions are loop implementations used only by tests.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal, Protocol, cast

import numpy as np
import torch
from torch import Tensor

logger = logging.getLogger(__name__)

RewardFn = Callable[[Tensor, Tensor], Tensor]
"""r(s (B, d), s_next (B, d)) -> (B,)."""
SkillRewardFn = Callable[[Tensor, Tensor, Tensor], Tensor]
"""r(s (B, d), s_next (B, d), z (B, skill_dim)) -> (B,)."""

SamplingKind = Literal["workspace", "local", "gaussian"]
SAMPLING_KINDS: tuple[str, ...] = ("workspace", "local", "gaussian")
Anchor = Literal["each", "first"]
ANCHORS: tuple[str, ...] = ("each", "first")
Offsets = Literal["cube", "transitions"]
OFFSETS: tuple[str, ...] = ("cube", "transitions")
SkillReward = Literal["logit", "vmf"]
SKILL_REWARDS: tuple[str, ...] = ("logit", "vmf")
AblationMetric = Literal["l1", "l2", "l1_scale", "l2_scale"]
ABLATION_METRICS: tuple[str, ...] = ("l1", "l2", "l1_scale", "l2_scale")

# Bump when the sampling algorithm changes, so cached contexts keyed by SamplingConfig.key() expire.
SAMPLING_VERSION = 2
# Pairs per chunk: bounds memory at N * M = 1M pairs; 16k was the fastest size measured on CPU.
DEFAULT_MAX_PAIRS = 1 << 14
_EPS64 = float(torch.finfo(torch.float64).eps)


# ---------------------------------------------------------------------------------------------
# Sampling
# ---------------------------------------------------------------------------------------------


def _as_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float) or int(value) != value:
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class SamplingConfig:
    """How EPIC samples Pearson pairs and canonical states (all seeded by ``seed``).

    ``local_scale`` is the L-inf radius of the local offsets and ``gaussian_sigma`` the std of the
    Gaussian ones, both in the units of the discriminator input.
    """

    kind: SamplingKind = "workspace"
    n_pearson: int = 1024
    n_canonical: int = 1024
    gamma: float = 0.99
    local_scale: float = 10.0
    gaussian_sigma: float = 1.0
    seed: int = 0
    # Where the canonical states of the s' term are centred for "local"/"gaussian": "each"
    # (around s'_i itself) or "first" (around s_i, like the s term), which keeps potential
    # shaping removed up to a (gamma^2 - gamma) residual (see the module docstring).
    anchor: Anchor = "each"
    # What the offsets of "local" are drawn from: "cube" (uniform in the L-inf ball of
    # local_scale) or "transitions" (the displacements s' - s of the library's stored
    # pretraining transitions, so scored pairs look like the pairs the discriminator was
    # trained on; needs them, see make_samples' offset_pool).
    offsets: Offsets = "cube"
    # The CIC intrinsic reward EPIC scores: "logit" (the paper's cos / T; batched closed form) or
    # "vmf" (exp((cos - 1) / vmf_temperature), sharper; exact per candidate, see
    # trainer.epic_kernel). DADS libraries have their own reward and take "logit" only.
    skill_reward: SkillReward = "logit"
    vmf_temperature: float = 0.05

    def __post_init__(self) -> None:
        if self.skill_reward not in SKILL_REWARDS:
            raise ValueError(
                f"unknown skill_reward {self.skill_reward!r}; valid: {', '.join(SKILL_REWARDS)}")
        if self.offsets not in OFFSETS:
            raise ValueError(f"unknown offsets {self.offsets!r}; valid: {', '.join(OFFSETS)}")
        if self.offsets == "transitions" and self.kind != "local":
            raise ValueError("offsets 'transitions' applies to kind 'local' only")
        if self.anchor not in ANCHORS:
            raise ValueError(f"unknown anchor {self.anchor!r}; valid: {', '.join(ANCHORS)}")
        if self.kind not in SAMPLING_KINDS:
            raise ValueError(
                f"unknown sampling kind {self.kind!r}; valid: {', '.join(SAMPLING_KINDS)}"
            )
        # Coerce so that {"local_scale": 10} and {"local_scale": 10.0} give the same key().
        for name in ("n_pearson", "n_canonical", "seed"):
            object.__setattr__(self, name, _as_int(name, getattr(self, name)))
        for name in ("gamma", "local_scale", "gaussian_sigma", "vmf_temperature"):
            object.__setattr__(self, name, float(getattr(self, name)))
        # Below 0.02 the kernel underflows float32 on pairs a skill merely disagrees with.
        if not 0.02 <= self.vmf_temperature <= 10.0:
            raise ValueError(f"vmf_temperature must be in [0.02, 10], got {self.vmf_temperature}")
        if self.n_pearson < 2 or self.n_canonical < 1:
            raise ValueError("need n_pearson >= 2 and n_canonical >= 1")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma}")
        if self.local_scale <= 0 or self.gaussian_sigma <= 0:
            raise ValueError("local_scale and gaussian_sigma must be > 0")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SamplingConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown SamplingConfig fields {unknown}; valid: {sorted(known)}")
        return cls(**dict(data))

    def key(self) -> str:
        """Stable cache key: kind plus a hash of every field and the sampling algorithm version."""
        payload = json.dumps(
            {"version": SAMPLING_VERSION, **self.to_dict()}, sort_keys=True, separators=(",", ":")
        )
        return f"{self.kind}-{hashlib.sha256(payload.encode()).hexdigest()[:16]}"


@dataclass(frozen=True, eq=False)
class EpicSamples:
    """Pearson pairs and canonical samples.

    ``mode == "shared"``: ``canonical`` holds states X (M, d) shared by every row.
    ``mode == "offset"``: ``canonical`` holds offsets (M, d); the canonical states of x are
    x + offset_j, clipped to [clip_low, clip_high] when those are set.
    """

    s: Tensor  # (N, d)
    s_next: Tensor  # (N, d)
    canonical: Tensor  # (M, d)
    mode: Literal["shared", "offset"]
    gamma: float
    clip_low: Tensor | None = None
    clip_high: Tensor | None = None
    anchor: Anchor = "each"

    def __post_init__(self) -> None:
        if self.s.ndim != 2 or self.s.shape != self.s_next.shape:
            raise ValueError(
                f"s and s_next must both be (N, d), got {self.s.shape}, {self.s_next.shape}"
            )
        if self.canonical.ndim != 2 or self.canonical.shape[1] != self.s.shape[1]:
            raise ValueError(
                f"canonical must be (M, {self.s.shape[1]}), got {self.canonical.shape}"
            )
        if self.mode not in ("shared", "offset"):
            raise ValueError(f"mode must be 'shared' or 'offset', got {self.mode!r}")
        if (self.clip_low is None) != (self.clip_high is None):
            raise ValueError("clip_low and clip_high must be given together")

    @property
    def n(self) -> int:
        return int(self.s.shape[0])

    @property
    def m(self) -> int:
        return int(self.canonical.shape[0])

    @property
    def dim(self) -> int:
        return int(self.s.shape[1])

    @property
    def dtype(self) -> torch.dtype:
        return self.s.dtype

    def next_anchor(self, s: Tensor, s_next: Tensor) -> Tensor:
        """States around which the canonical samples of the s' term are drawn."""
        return s if self.anchor == "first" else s_next

    def canonical_for(self, x: Tensor) -> Tensor:
        """Canonical next-states (n, M, d) for the first states x (n, d)."""
        if self.mode == "shared":
            return self.canonical.unsqueeze(0).expand(x.shape[0], -1, -1)
        y = x.unsqueeze(1) + self.canonical.unsqueeze(0)
        if self.clip_low is not None and self.clip_high is not None:
            y = torch.clamp(y, min=self.clip_low, max=self.clip_high)
        return y

    def to(self, dtype: torch.dtype) -> EpicSamples:
        def cast_opt(t: Tensor | None) -> Tensor | None:
            return None if t is None else t.to(dtype)

        return EpicSamples(
            self.s.to(dtype),
            self.s_next.to(dtype),
            self.canonical.to(dtype),
            self.mode,
            self.gamma,
            cast_opt(self.clip_low),
            cast_opt(self.clip_high),
            self.anchor,
        )

    def to_tensors(self, prefix: str = "") -> dict[str, Tensor]:
        out = {
            f"{prefix}s": self.s,
            f"{prefix}s_next": self.s_next,
            f"{prefix}canonical": self.canonical,
            f"{prefix}offset_mode": torch.tensor(int(self.mode == "offset")),
            f"{prefix}gamma": torch.tensor(self.gamma, dtype=torch.float64),
            f"{prefix}anchor_first": torch.tensor(int(self.anchor == "first")),
        }
        if self.clip_low is not None and self.clip_high is not None:
            out[f"{prefix}clip_low"] = self.clip_low
            out[f"{prefix}clip_high"] = self.clip_high
        # safetensors rejects views that share storage.
        return {k: v.detach().contiguous().clone() for k, v in out.items()}

    @classmethod
    def from_tensors(cls, tensors: Mapping[str, Tensor], prefix: str = "") -> EpicSamples:
        return cls(
            s=tensors[f"{prefix}s"],
            s_next=tensors[f"{prefix}s_next"],
            canonical=tensors[f"{prefix}canonical"],
            mode="offset" if int(tensors[f"{prefix}offset_mode"]) else "shared",
            gamma=float(tensors[f"{prefix}gamma"]),
            clip_low=tensors.get(f"{prefix}clip_low"),
            clip_high=tensors.get(f"{prefix}clip_high"),
            anchor="first" if int(tensors.get(f"{prefix}anchor_first", torch.tensor(0))) else "each",
        )


def _as_pool(x: Tensor, d: int, name: str) -> Tensor:
    """Rows (P, d) in float64 to draw from with replacement; any leading shape is flattened."""
    pool = torch.as_tensor(x, dtype=torch.float64).detach()
    if pool.ndim == 0 or pool.shape[-1] != d:
        raise ValueError(f"{name} must have last dimension {d}, got shape {tuple(pool.shape)}")
    pool = pool.reshape(-1, d)
    if pool.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    return pool


def make_samples(
    low: Tensor,
    high: Tensor,
    cfg: SamplingConfig,
    pearson_states: Tensor | None = None,
    dtype: torch.dtype = torch.float32,
    offset_pool: Tensor | None = None,
) -> EpicSamples:
    """Draw Pearson pairs and canonical samples in the box [low, high] (see SamplingConfig).

    With ``pearson_states`` (e.g. rollout states, shape (P, d)), s_i are drawn from them with
    replacement and s'_i as the kind says. ``offset_pool`` (P, d) holds the displacements that
    ``offsets="transitions"`` draws from, with replacement. Draws are made in float64 and then
    cast, so the same seed gives the same samples in every dtype.
    """
    low64 = torch.as_tensor(low, dtype=torch.float64).flatten()
    high64 = torch.as_tensor(high, dtype=torch.float64).flatten()
    if low64.shape != high64.shape or not bool((high64 > low64).all()):
        raise ValueError("need low and high of one shape with high > low")
    d, n, m = low64.numel(), cfg.n_pearson, cfg.n_canonical
    gen = torch.Generator().manual_seed(cfg.seed)

    def uniform(k: int) -> Tensor:
        return low64 + (high64 - low64) * torch.rand(k, d, generator=gen, dtype=torch.float64)

    def cube(k: int) -> Tensor:
        return cfg.local_scale * (2.0 * torch.rand(k, d, generator=gen, dtype=torch.float64) - 1.0)

    def draw(pool: Tensor, k: int) -> Tensor:
        return pool[torch.randint(pool.shape[0], (k,), generator=gen)]

    offset_rows: Tensor | None = None
    if cfg.offsets == "transitions":
        if offset_pool is None:
            raise ValueError("offsets 'transitions' needs stored pretraining transitions "
                             "(offset_pool); use offsets 'cube'")
        offset_rows = _as_pool(offset_pool, d, "offset_pool")

    def offsets(k: int) -> Tensor:
        return cube(k) if offset_rows is None else draw(offset_rows, k)

    s = uniform(n) if pearson_states is None else draw(_as_pool(pearson_states, d, "pearson_states"), n)

    clip_low: Tensor | None = None
    clip_high: Tensor | None = None
    mode: Literal["shared", "offset"]
    if cfg.kind == "workspace":
        s_next, canonical, mode = uniform(n), uniform(m), "shared"
    elif cfg.kind == "local":
        s_next = torch.clamp(s + offsets(n), min=low64, max=high64)
        canonical, mode = offsets(m), "offset"
        clip_low, clip_high = low64.to(dtype), high64.to(dtype)
    else:  # gaussian: canonical = state + N(0, sigma^2), unclipped as in DESIGN.md ("Pearson + noise")
        s_next = uniform(n)
        canonical = cfg.gaussian_sigma * torch.randn(m, d, generator=gen, dtype=torch.float64)
        mode = "offset"
    return EpicSamples(
        s.to(dtype), s_next.to(dtype), canonical.to(dtype), mode, cfg.gamma, clip_low, clip_high,
        cfg.anchor,
    )


# ---------------------------------------------------------------------------------------------
# Canonicalisation and Pearson distance
# ---------------------------------------------------------------------------------------------


def _eval_reward(reward_fn: RewardFn, s: Tensor, s_next: Tensor) -> Tensor:
    r = reward_fn(s, s_next)
    if r.shape != (s.shape[0],):
        raise ValueError(f"reward_fn must return shape ({s.shape[0]},), got {tuple(r.shape)}")
    return r


def _mean_over_canonical(
    reward_fn: RewardFn, x: Tensor, samples: EpicSamples, anchor: Tensor | None = None
) -> Tensor:
    """mean_j r(x_i, X_j(a_i)) for a chunk of first states x (n, d) -> (n,); a = anchor or x."""
    canon = samples.canonical_for(x if anchor is None else anchor)
    first = x.unsqueeze(1).expand_as(canon)
    n, m, d = canon.shape
    r = _eval_reward(reward_fn, first.reshape(n * m, d), canon.reshape(n * m, d))
    return r.reshape(n, m).mean(dim=1)


def canonicalize(
    reward_fn: RewardFn, samples: EpicSamples, max_pairs: int = DEFAULT_MAX_PAIRS
) -> Tensor:
    """C(r) on the Pearson pairs, (N,). Chunked over rows so at most ~max_pairs pairs are live.

    Gradients flow if reward_fn is differentiable; wrap in torch.no_grad() when they are not needed.
    """
    rows = max(1, max_pairs // samples.m)
    out = []
    for start in range(0, samples.n, rows):
        s = samples.s[start : start + rows]
        s_next = samples.s_next[start : start + rows]
        direct = _eval_reward(reward_fn, s, s_next)
        from_next = _mean_over_canonical(
            reward_fn, s_next, samples, samples.next_anchor(s, s_next)
        )
        from_s = _mean_over_canonical(reward_fn, s, samples)
        out.append(direct + samples.gamma * from_next - from_s)
    return torch.cat(out)


def _constant_tol(x: Tensor) -> Tensor:
    """Centred norm at or below which a row counts as numerically constant (float64 rounding)."""
    return 16.0 * _EPS64 * math.sqrt(x.shape[-1]) * x.abs().amax(dim=-1)


def rho_to_distance(rho: Tensor) -> Tensor:
    """sqrt((1 - rho) / 2) with rho clipped to [-1, 1]: rho rounding above 1 gives 0, not 1.

    Gradient-safe at rho = 1 (the gradient there is set to 0 instead of inf).
    """
    x = 0.5 * (1.0 - rho.clamp(-1.0, 1.0))
    return torch.where(
        x > 0, torch.sqrt(x.clamp_min(torch.finfo(x.dtype).tiny)), torch.zeros_like(x)
    )


def batched_pearson_rho(a: Tensor, b: Tensor) -> Tensor:
    """Pearson correlation along the last dim (shapes broadcast), in float64, clipped to [-1, 1].

    A (numerically) constant vector has no correlation: rho = 0 by definition, i.e. distance
    sqrt(1/2), the distance of uncorrelated rewards. That keeps a degenerate reward from looking
    like a perfect (0) or worst (1) match.
    """
    a, b = torch.broadcast_tensors(a.to(torch.float64), b.to(torch.float64))
    ac = a - a.mean(dim=-1, keepdim=True)
    bc = b - b.mean(dim=-1, keepdim=True)
    na, nb = ac.norm(dim=-1), bc.norm(dim=-1)
    ok = (na > _constant_tol(a)) & (nb > _constant_tol(b))
    denom = torch.where(ok, na * nb, torch.ones_like(na))
    rho = torch.where(ok, (ac * bc).sum(dim=-1) / denom, torch.zeros_like(na))
    return rho.clamp(-1.0, 1.0)


def pearson_distance(a: Tensor, b: Tensor) -> float:
    """EPIC distance sqrt((1 - rho) / 2) between two canonicalised reward vectors (N,)."""
    return float(rho_to_distance(batched_pearson_rho(a.flatten(), b.flatten())))


def pearson_distance_batched(a: Tensor, b: Tensor) -> Tensor:
    """Row-wise EPIC distances between a (K, N) and b (N,) or (K, N) -> (K,) float64."""
    return rho_to_distance(batched_pearson_rho(a, b))


def epic_distance(r_a: RewardFn, r_b: RewardFn, samples: EpicSamples) -> float:
    """D_EPIC(r_a, r_b) on the given samples (chunked, vectorised)."""
    with torch.no_grad():
        return pearson_distance(canonicalize(r_a, samples), canonicalize(r_b, samples))


# ---------------------------------------------------------------------------------------------
# The CIC fast path
# ---------------------------------------------------------------------------------------------


class CICLike(Protocol):
    """What the fast path needs from a discriminator (CICDiscriminator satisfies it)."""

    temperature: float
    skill_dim: int

    def encode_state(self, s: Tensor) -> Tensor: ...
    def encode_next(self, s_next: Tensor) -> Tensor: ...
    def combine(self, enc_s: Tensor, enc_next: Tensor) -> Tensor: ...
    def embed_skills(self, z: Tensor) -> Tensor: ...
    def parameters(self) -> Any: ...


def _param_dtype(disc: CICLike) -> torch.dtype:
    return cast(Tensor, next(iter(disc.parameters()))).dtype


def _embed(disc: CICLike, z: Tensor) -> Tensor:
    """h(z) for candidates (K, skill_dim) (or one (skill_dim,)), as float64 (K, e)."""
    z = torch.atleast_2d(torch.as_tensor(z))
    if z.shape[-1] != disc.skill_dim:
        raise ValueError(f"candidates must be (K, {disc.skill_dim}), got {tuple(z.shape)}")
    return disc.embed_skills(z.to(_param_dtype(disc))).to(torch.float64)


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

    def rho(self, z: Tensor) -> Tensor:
        """Clipped Pearson correlation per candidate, (K,) float64."""
        h = _embed(self.disc, z)
        if self.c_norm == 0.0:  # constant external reward: rho = 0 by definition
            return (h * 0.0).sum(dim=-1)  # zeros that keep the graph, so GD sees a zero gradient
        q = ((h @ self.sigma) * h).sum(dim=-1)  # |centred C(r_int)|^2 * T^2
        ok = q > self.q_tol
        denom = torch.sqrt(q.clamp_min(max(self.q_tol, torch.finfo(q.dtype).tiny))) * self.c_norm
        rho = torch.where(ok, (h @ self.v) / denom, torch.zeros_like(q))
        return rho.clamp(-1.0, 1.0)

    def loss(self, z: Tensor) -> Tensor:
        """EPIC distance per candidate, (K,) float64."""
        return rho_to_distance(self.rho(z))

    __call__ = loss


class AblationMatcher:
    """Matching-metric ablations on the Pearson pairs, no canonicalisation (DESIGN.md section 5).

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
        return _embed(self.disc, z) @ self.g_pairs.T / self.disc.temperature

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


class CICMatchingContext:
    """State features of a CIC discriminator on fixed EPIC samples, computed once.

    Phi_i = g(s_i, s'_i) + gamma mean_j g(s'_i, X_j) - mean_j g(s_i, X_j)   (N, e)
    phi_c = Phi minus its column means, sigma = phi_c^T phi_c (float64). Every state is encoded
    once; only ``combine`` runs on the 2 N M canonical pairs (chunked, no grad).
    """

    def __init__(
        self,
        disc: CICLike,
        samples: EpicSamples,
        phi_c: Tensor,
        sigma: Tensor,
        g_pairs: Tensor,
        phi_scale: float,
    ) -> None:
        self.disc = disc
        self.samples = samples
        self.phi_c = phi_c
        self.sigma = sigma
        self.g_pairs = g_pairs
        self.phi_scale = phi_scale

    @classmethod
    def build(
        cls, disc: CICLike, samples: EpicSamples, max_pairs: int = DEFAULT_MAX_PAIRS
    ) -> CICMatchingContext:
        t0 = time.perf_counter()
        samples = samples.to(_param_dtype(disc))
        gamma, rows = samples.gamma, max(1, max_pairs // samples.m)
        with torch.no_grad():
            enc_s = disc.encode_state(samples.s)
            enc_sn_first = disc.encode_state(samples.s_next)  # s'_i as first state of r(s'_i, X_j)
            g_pairs = disc.combine(enc_s, disc.encode_next(samples.s_next))
            shared_next = disc.encode_next(samples.canonical) if samples.mode == "shared" else None

            def mean_g(first_enc: Tensor, first_states: Tensor) -> Tensor:
                # mean_j g(x_i, X_j(x_i)) for a chunk: (n, e)
                if shared_next is not None:
                    next_enc = shared_next.unsqueeze(0)
                else:
                    next_enc = disc.encode_next(samples.canonical_for(first_states))
                return disc.combine(first_enc.unsqueeze(1), next_enc).mean(dim=1)

            parts = []
            for a in range(0, samples.n, rows):
                b = a + rows
                from_next = mean_g(
                    enc_sn_first[a:b], samples.next_anchor(samples.s[a:b], samples.s_next[a:b])
                )
                from_s = mean_g(enc_s[a:b], samples.s[a:b])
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
        if c_norm <= float(_constant_tol(c)):
            c_norm = 0.0
        # Same "numerically constant" rule as batched_pearson_rho, in terms of sqrt(q) = |centred Phi h|.
        # phi_scale bounds max_i |Phi_i h|, as |h| = 1.
        q_tol = (16.0 * _EPS64 * math.sqrt(self.samples.n) * self.phi_scale) ** 2
        return TaskMatcher(self.disc, self.sigma, self.phi_c.T @ cc, c_norm, q_tol)

    def task_for_reward(self, reward_fn: RewardFn) -> TaskMatcher:
        """Canonicalise reward_fn on the context's samples and build its matcher."""
        with torch.no_grad():
            return self.task(canonicalize(reward_fn, self.samples))

    def ablation(self, reward_fn: RewardFn, metric: AblationMetric) -> AblationMatcher:
        """L1/L2 (+scale) matcher against reward_fn on the Pearson pairs."""
        with torch.no_grad():
            r_ext = _eval_reward(reward_fn, self.samples.s, self.samples.s_next)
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


# ---------------------------------------------------------------------------------------------
# Generic (slow, exact) path for any r_int(s, s', z)
# ---------------------------------------------------------------------------------------------


def _with_skill(reward_fn_z: SkillRewardFn, z: Tensor, s: Tensor, s_next: Tensor) -> Tensor:
    return reward_fn_z(s, s_next, z.to(s.dtype).expand(s.shape[0], -1))


class GenericMatcher:
    """EPIC loss for any skill-conditioned reward: canonicalises r_int(., ., z_k) per candidate.

    Cost O(K N M) reward evaluations. Gradients w.r.t. z are tracked only if z requires grad
    (memory then grows with N M per candidate).
    """

    def __init__(
        self,
        reward_fn_z: SkillRewardFn,
        samples: EpicSamples,
        c_ext: Tensor,
        max_pairs: int = DEFAULT_MAX_PAIRS,
    ) -> None:
        if c_ext.shape != (samples.n,):
            raise ValueError(f"c_ext must be ({samples.n},), got {tuple(c_ext.shape)}")
        self.reward_fn_z = reward_fn_z
        self.samples = samples
        self.c_ext = c_ext.detach().to(torch.float64)
        self.max_pairs = max_pairs

    def canonical_intrinsic(self, z: Tensor) -> Tensor:
        """C(r_int(., ., z_k)) for every candidate, (K, N)."""
        z = torch.atleast_2d(z)
        with torch.set_grad_enabled(torch.is_grad_enabled() and z.requires_grad):
            rows = [
                canonicalize(
                    functools.partial(_with_skill, self.reward_fn_z, zk),
                    self.samples,
                    self.max_pairs,
                )
                for zk in z
            ]
        return torch.stack(rows)

    def loss(self, z: Tensor) -> Tensor:
        return pearson_distance_batched(self.canonical_intrinsic(z), self.c_ext)

    __call__ = loss


# ---------------------------------------------------------------------------------------------
# Slow, obviously-correct references (tests only)
# ---------------------------------------------------------------------------------------------


def _canonical_states_literal(samples: EpicSamples, x: Tensor) -> Tensor:
    """The M canonical next-states of one state x, built one by one."""
    if samples.mode == "shared":
        return samples.canonical
    rows = []
    for j in range(samples.m):
        y = x + samples.canonical[j]
        if samples.clip_low is not None and samples.clip_high is not None:
            y = torch.maximum(torch.minimum(y, samples.clip_high), samples.clip_low)
        rows.append(y)
    return torch.stack(rows)


def canonicalize_reference(reward_fn: RewardFn, samples: EpicSamples) -> np.ndarray:
    """C(r) with an explicit loop over the Pearson pairs and literal means over j."""
    m, gamma = samples.m, samples.gamma
    out = np.empty(samples.n, dtype=np.float64)
    with torch.no_grad():
        for i in range(samples.n):
            s_i, sn_i = samples.s[i], samples.s_next[i]
            direct = float(reward_fn(s_i[None], sn_i[None])[0])
            x_next = _canonical_states_literal(samples, s_i if samples.anchor == "first" else sn_i)
            x_s = _canonical_states_literal(samples, s_i)
            mean_next = float(reward_fn(sn_i.repeat(m, 1), x_next).double().sum()) / m
            mean_s = float(reward_fn(s_i.repeat(m, 1), x_s).double().sum()) / m
            out[i] = direct + gamma * mean_next - mean_s
    return out


def pearson_distance_reference(a: np.ndarray, b: np.ndarray) -> float:
    """Textbook Pearson, rho = 0 for an exactly constant vector, clipped, then the EPIC distance."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ac, bc = a - a.mean(), b - b.mean()
    na, nb = float(np.sqrt((ac * ac).sum())), float(np.sqrt((bc * bc).sum()))
    rho = 0.0 if na == 0.0 or nb == 0.0 else float((ac * bc).sum()) / (na * nb)
    rho = min(1.0, max(-1.0, rho))
    return math.sqrt((1.0 - rho) / 2.0)


def epic_distance_reference(r_a: RewardFn, r_b: RewardFn, samples: EpicSamples) -> float:
    return pearson_distance_reference(
        canonicalize_reference(r_a, samples), canonicalize_reference(r_b, samples)
    )


def cic_loss_reference(disc: Any, z: Tensor, r_ext: RewardFn, samples: EpicSamples) -> float:
    """EPIC loss of one skill z (skill_dim,) with the full critic disc.reward on every pair."""
    z = torch.as_tensor(z).to(_param_dtype(disc)).flatten()
    samples = samples.to(_param_dtype(disc))

    def r_int(s: Tensor, s_next: Tensor) -> Tensor:
        return cast(Tensor, disc.reward(s, s_next, z))

    return epic_distance_reference(r_int, r_ext, samples)
