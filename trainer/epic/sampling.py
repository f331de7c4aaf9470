"""EPIC samples: the Pearson pairs (s_i, s'_i) and canonical next-states X_j (docs/architecture.md).

The canonical next-states X_j(x) are one shared set X_j ("workspace", the EPIC reference) or x plus
shared offsets ("local", "gaussian"); ``SamplingConfig`` says which, ``make_samples`` draws them
(seeded, in float64, then cast) and ``EpicSamples`` holds them. What the choice means for
potential shaping is in trainer.epic.distance.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

import torch
from torch import Tensor

SamplingKind = Literal["workspace", "local", "gaussian"]
SAMPLING_KINDS: tuple[str, ...] = ("workspace", "local", "gaussian")
Anchor = Literal["each", "first"]
ANCHORS: tuple[str, ...] = ("each", "first")
Offsets = Literal["cube", "transitions"]
OFFSETS: tuple[str, ...] = ("cube", "transitions")
SkillReward = Literal["logit", "vmf"]
SKILL_REWARDS: tuple[str, ...] = ("logit", "vmf")

# Bump when the sampling algorithm changes, so cached contexts keyed by SamplingConfig.key() expire.
SAMPLING_VERSION = 2

# The canonical states of every Pearson row, X_j(s_i) (N, M, d), are kept once computed while
# they take at most this many elements (32 MB in float32; the shipped planar sampling has 2M):
# every task reward's canonicalisation reads them, and recomputing them (an add and a clip over
# N x M x d) cost half of it (17.3 -> 7.6 ms, then 4.0 ms feature-major, on the shipped planar
# sampling, one thread).
CANONICAL_CACHE_ELEMENTS = 1 << 23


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
    # shaping removed up to a (gamma^2 - gamma) residual (see trainer.epic.distance).
    anchor: Anchor = "each"
    # What the offsets of "local" are drawn from: "cube" (uniform in the L-inf ball of
    # local_scale) or "transitions" (the displacements s' - s of the library's stored
    # pretraining transitions, so scored pairs look like the pairs the discriminator was
    # trained on; needs them, see make_samples' offset_pool).
    offsets: Offsets = "cube"
    # The CIC intrinsic reward EPIC scores: "logit" (the paper's cos / T; batched closed form) or
    # "vmf" (exp((cos - 1) / vmf_temperature), sharper; exact per candidate, see
    # trainer.epic.kernel). DADS libraries have their own reward and take "logit" only.
    skill_reward: SkillReward = "logit"
    vmf_temperature: float = 0.05

    def __post_init__(self) -> None:
        if self.skill_reward not in SKILL_REWARDS:
            raise ValueError(
                f"unknown skill_reward {self.skill_reward!r}; valid: {', '.join(SKILL_REWARDS)}"
            )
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

    @functools.cached_property
    def _row_canonical(self) -> Tensor | None:
        if self.mode == "shared" or self.n * self.m * self.dim > CANONICAL_CACHE_ELEMENTS:
            return None
        # Feature-major storage, (d, N, M), seen as (N, M, d): a reward reads feature columns,
        # and contiguous columns halved the shipped goal's canonicalisation (same numbers).
        return self.canonical_for(self.s).permute(2, 0, 1).contiguous().permute(1, 2, 0)

    def canonical_rows(self, start: int, stop: int) -> Tensor:
        """``canonical_for(s[start:stop])``, the canonical states around Pearson rows
        start..stop, from the kept (N, M, d) tensor where it is small enough (the same numbers)."""
        kept = self._row_canonical
        if kept is None:
            return self.canonical_for(self.s[start:stop])
        return kept[start:stop]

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
            anchor="first"
            if int(tensors.get(f"{prefix}anchor_first", torch.tensor(0)))
            else "each",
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
            raise ValueError(
                "offsets 'transitions' needs stored pretraining transitions "
                "(offset_pool); use offsets 'cube'"
            )
        offset_rows = _as_pool(offset_pool, d, "offset_pool")

    def offsets(k: int) -> Tensor:
        return cube(k) if offset_rows is None else draw(offset_rows, k)

    s = (
        uniform(n)
        if pearson_states is None
        else draw(_as_pool(pearson_states, d, "pearson_states"), n)
    )

    clip_low: Tensor | None = None
    clip_high: Tensor | None = None
    mode: Literal["shared", "offset"]
    if cfg.kind == "workspace":
        s_next, canonical, mode = uniform(n), uniform(m), "shared"
    elif cfg.kind == "local":
        s_next = torch.clamp(s + offsets(n), min=low64, max=high64)
        canonical, mode = offsets(m), "offset"
        clip_low, clip_high = low64.to(dtype), high64.to(dtype)
    else:  # gaussian: canonical = state + N(0, sigma^2), unclipped ("Pearson + noise")
        s_next = uniform(n)
        canonical = cfg.gaussian_sigma * torch.randn(m, d, generator=gen, dtype=torch.float64)
        mode = "offset"
    return EpicSamples(
        s.to(dtype),
        s_next.to(dtype),
        canonical.to(dtype),
        mode,
        cfg.gamma,
        clip_low,
        clip_high,
        cfg.anchor,
    )
