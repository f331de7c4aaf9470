"""Batched EPIC matching for DADS skill dynamics (docs/architecture.md, "The math of batched EPIC").

The DADS intrinsic reward r(x, y, z) = log q_n((y - x) / delta_scale | x, z) is not linear in a
skill embedding, so the CIC trick (trainer.epic.cic.CICMatchingContext) does not apply. What is
shared is the structure of the canonicalisation

    C(r)(z)_i = r(s_i, s'_i, z) + gamma mean_j r(s'_i, X_j(a_i), z) - mean_j r(s_i, X_j(s_i), z):

every term has s_i or s'_i as its *first* state, and the network only sees the first state and z.
So the network runs once per (state, z) — 2 N per candidate instead of 2 N (M + 1) — and the M
canonical points are density evaluations against those mixture parameters. A diagonal Gaussian's
log-density is a quadratic form in u = (X_j - x_i) / delta_scale,

    log N_c(u) = [u^2, u, 1] . [-lambda_c / 2, lambda_c mu_c, b_c],   lambda_c = exp(-2 log_std_c),

so all K C M component log-densities of a row are one small matrix product (torch.bmm over rows),
followed by a log-sum-exp over components and the mean over j. Work is O(K N (M C d)) flops and
O(K N M C) exps, done in float64 (so the expansion's cancellation is harmless), in blocks of
(candidates x rows) whose live size is bounded by ``max_floats``. With gradients enabled (gradient
descent on z) each block is checkpointed: only z's embedding is kept, the block is recomputed in
the backward pass.

The states, canonical points and anchors are exactly trainer.epic.distance.canonicalize's
(``samples.canonical_for``, ``samples.next_anchor``), so "shared" and "offset" (clipped or not)
canonical sets agree with the slow reference ``epic_distance_reference`` (tests/trainer).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from typing import cast

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from trainer.agents.dads_dynamics import MixtureParams, SkillDynamics, mixture_log_prob
from trainer.common import cancel
from trainer.common.batch import coalesce
from trainer.common.losses import LossFn, Scorer, owner
from trainer.epic.cic import AblationMatcher, param_dtype
from trainer.epic.context import AblationMetric, CanonicalisingContext
from trainer.epic.distance import RewardFn, batched_pearson_rho, pairs_reward, rho_to_distance
from trainer.epic.sampling import EpicSamples

logger = logging.getLogger(__name__)

# Floats live per block (float64 component log-densities dominate): 4M floats = 32 MiB, small
# enough to stay near the caches; larger blocks measured no faster on one CPU thread.
DEFAULT_MAX_FLOATS = 1 << 22
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def _to64(p: MixtureParams) -> MixtureParams:
    return p[0].to(torch.float64), p[1].to(torch.float64), p[2].to(torch.float64)


def _quadratic(p: MixtureParams) -> Tensor:
    """Coefficients (..., C, 2d + 1) with log N_c(u) + log w_c = coef_c . [u^2, u, 1]."""
    log_w, mean, log_std = p
    lam = torch.exp(-2.0 * log_std)
    lam_mu = lam * mean
    const = log_w - 0.5 * (lam_mu * mean).sum(-1) - log_std.sum(-1) - mean.shape[-1] * _HALF_LOG_2PI
    return torch.cat([-0.5 * lam, lam_mu, const.unsqueeze(-1)], dim=-1)


def _features(u: Tensor) -> Tensor:
    """[u^2, u, 1] for normalised deltas u (..., d) -> (..., 2d + 1)."""
    return torch.cat([u * u, u, torch.ones_like(u[..., :1])], dim=-1)


def _mean_log_density(coef: Tensor, feats: Tensor) -> Tensor:
    """mean_j log sum_c exp(coef[k, i, c] . feats[i, j]) for coef (kc, r, C, f), feats (r, M, f).

    Returns (kc, r). One bmm over rows, (r, C kc, f) @ (r, f, M), laid out with the component
    axis outermost so the log-sum-exp over C works on contiguous slices (reducing a size-C
    middle axis measured several times slower). Computed in coef's dtype, float64 by default:
    the expansion lambda (u - mu)^2 = lambda u^2 - 2 lambda mu u + lambda mu^2 loses about
    eps * (|mu| / std)^2 absolutely, which float32 makes visible when a confident component
    (|mu| >> std) sits near a canonical point. The mean over j always accumulates in float64.
    """
    kc, r, c, f = coef.shape
    m = feats.shape[1]
    if c == 1:
        # One Gaussian: the log-density is linear in the features, so its mean over j is the
        # log-density formula applied to the mean features, O(K N d) instead of O(K N M d).
        mean_feats = feats.sum(dim=1, dtype=torch.float64) / m  # (r, f)
        return (coef[:, :, 0].to(torch.float64) * mean_feats).sum(dim=-1)
    a = coef.permute(1, 2, 0, 3).reshape(r, c * kc, f)
    logits = torch.bmm(a, feats.transpose(1, 2)).view(r, c, kc * m)
    # The max carries no gradient: the log-sum-exp's derivative is exact without it.
    top = logits.amax(dim=1, keepdim=True).detach()
    if torch.is_grad_enabled():
        lse = (logits - top).exp().sum(dim=1).log() + top.squeeze(1)
    else:  # the same in place; summing C slices beats sum(dim=1) about 3x on CPU
        ex = logits.sub_(top).exp_()
        acc = ex[:, 0].clone()
        for j in range(1, c):
            acc.add_(ex[:, j])
        lse = acc.log_().add_(top.squeeze(1))
    return (lse.view(r, kc, m).sum(dim=-1, dtype=torch.float64) / m).T


class DADSTaskMatcher:
    """EPIC loss of candidate skills against one canonicalised external reward c_ext (N,)."""

    def __init__(self, ctx: DADSMatchingContext, c_ext: Tensor) -> None:
        if c_ext.shape != (ctx.samples.n,):
            raise ValueError(f"c_ext must be ({ctx.samples.n},), got {tuple(c_ext.shape)}")
        self.ctx = ctx
        self.disc = ctx.disc
        self.c_ext = c_ext.detach().to(torch.float64)

    def rho(self, z: Tensor) -> Tensor:
        """Clipped Pearson correlation per candidate, (K,) float64 (0 for a constant vector).
        Without a gradient, C(r_int) of concurrent requests' candidates on the same context
        (it does not depend on the task) is computed in one pass where the service batches
        (trainer.runtime.batching)."""
        if torch.is_grad_enabled() and torch.as_tensor(z).requires_grad:
            return batched_pearson_rho(self.ctx.canonical_intrinsic(z), self.c_ext)
        z = torch.atleast_2d(torch.as_tensor(z))
        intrinsic = coalesce(("dads-canonical", id(self.ctx)), self.ctx.canonical_many, z)
        return batched_pearson_rho(intrinsic, self.c_ext)

    def loss(self, z: Tensor) -> Tensor:
        """EPIC distance per candidate (K, skill_dim) -> (K,) float64; differentiable in z."""
        return rho_to_distance(self.rho(z))

    __call__ = loss

    def scorer(self) -> Scorer:
        """How batched searches score this matcher's candidates with other tasks' on the same
        context (trainer.selection.batched_search): C(r_int) of all of them in one pass."""
        return Scorer(("dads-canonical", id(self.ctx)), _score_many)


def _score_many(pairs: Sequence[tuple[LossFn, Tensor]]) -> list[Tensor]:
    matchers = [cast(DADSTaskMatcher, owner(loss)) for loss, _ in pairs]
    intrinsic = matchers[0].ctx.canonical_many([z for _, z in pairs])
    return [
        rho_to_distance(batched_pearson_rho(c, m.c_ext))
        for m, c in zip(matchers, intrinsic, strict=True)
    ]


class DADSAblationMatcher(AblationMatcher):
    """L1/L2 (+scale) between r_int = log q_n and r_ext on the Pearson pairs, no canonicalisation.

    Subclasses AblationMatcher so the metric definitions (``scale``, ``loss``: the closed-form L2
    scale and the weighted-median L1 scale, a >= 0) are the CIC path's, not a copy; only where
    r_int comes from differs. r_int is in normalised-delta units (see SkillDynamics.reward), so
    unscaled L1/L2 depend on delta_scale.
    """

    def __init__(self, ctx: DADSMatchingContext, r_ext: Tensor, metric: AblationMetric) -> None:
        # Not super().__init__: that one wants a CIC discriminator and its pair embeddings.
        self._set_target(r_ext, ctx.samples.n, metric)
        self.ctx = ctx
        self.dynamics = ctx.disc

    def intrinsic(self, z: Tensor) -> Tensor:
        """r_int on the Pearson pairs for every candidate, (K, N) float64."""
        return self.ctx.intrinsic(z)


class DADSMatchingContext(CanonicalisingContext[DADSTaskMatcher]):
    """A SkillDynamics on fixed EPIC samples: the z-independent state encodings, computed once.

    Same interface as trainer.epic.cic.CICMatchingContext (``build``, ``task``, ``task_for_reward``,
    ``ablation``, ``samples``, ``disc``), so callers can swap them. Building is cheap (2 N state
    encodings); the work is per candidate, see the module docstring. The encodings are a
    snapshot of the weights: rebuild after training the dynamics further.
    """

    def __init__(
        self,
        disc: SkillDynamics,
        samples: EpicSamples,
        enc_s: Tensor,
        enc_sn: Tensor,
        max_floats: int = DEFAULT_MAX_FLOATS,
        density_dtype: torch.dtype = torch.float64,
    ) -> None:
        self.disc = disc
        self.samples = samples
        self.max_floats = max_floats
        self.density_dtype = density_dtype
        self._enc_s = enc_s
        self._enc_sn = enc_sn
        s64 = samples.to(torch.float64)
        self._s64 = s64
        self._scale = disc.delta_scale.detach().to(torch.float64)
        self._anchor64 = s64.next_anchor(s64.s, s64.s_next)
        self._u_pairs = (s64.s_next - s64.s) / self._scale

    @classmethod
    def build(
        cls,
        dynamics: SkillDynamics,
        samples: EpicSamples,
        max_floats: int = DEFAULT_MAX_FLOATS,
        density_dtype: torch.dtype = torch.float64,
    ) -> DADSMatchingContext:
        """Encode every Pearson state once.

        density_dtype float32 (opt-in) made scoring 1.1-1.8x faster in our measurements but loses
        accuracy for confident components (see _mean_log_density); float64 is exact.
        """
        t0 = time.perf_counter()
        if samples.dim != dynamics.state_dim:
            raise ValueError(f"samples have dim {samples.dim}, dynamics {dynamics.state_dim}")
        samples = samples.to(param_dtype(dynamics))
        with torch.no_grad():
            enc_s = dynamics.encode_state(samples.s)
            enc_sn = dynamics.encode_state(samples.s_next)
        ctx = cls(dynamics, samples, enc_s, enc_sn, max_floats, density_dtype)
        logger.debug(
            "DADS matching context: N=%d M=%d in %.1f ms",
            samples.n,
            samples.m,
            1e3 * (time.perf_counter() - t0),
        )
        return ctx

    # -------------------------------------------------------------------------------- scoring

    def embed(self, z: Tensor) -> Tensor:
        """Skill part of the first layer for candidates (K, skill_dim) or (skill_dim,)."""
        z = torch.atleast_2d(torch.as_tensor(z))
        if z.ndim != 2 or z.shape[-1] != self.disc.skill_dim:
            raise ValueError(f"candidates must be (K, {self.disc.skill_dim}), got {tuple(z.shape)}")
        return self.disc.encode_skill(z.to(self._enc_s.dtype))

    def _block_shape(self, k: int, m: int) -> tuple[int, int]:
        """(rows, candidates) per block so that about max_floats floats are live.

        Rows are the outer loop, so the canonical features of a row chunk (z-independent) are
        built once and reused by every candidate chunk; they get at most a quarter of the budget.
        """
        n, f = self.samples.n, 2 * self.disc.state_dim + 1
        per_pair = self._per_pair(m)
        rows = n if m == 0 else min(n, max(1, self.max_floats // (8 * m * f)))
        rows = max(1, min(rows, self.max_floats // per_pair))
        return rows, max(1, min(k, self.max_floats // (rows * per_pair)))

    def _per_pair(self, m: int) -> int:
        """Floats live per (candidate, row) of a block with m canonical points (both terms)."""
        d, c, h = self.disc.state_dim, self.disc.components, self.disc.shape.hidden
        logits = 2 * c * m if c > 1 else 0  # one component: closed form, no (M,) logits
        return logits + 2 * (3 * h + c * (4 * d + 2))

    def _canonical_features(self, a: int, b: int) -> tuple[Tensor, Tensor]:
        """[u^2, u, 1] of the canonical deltas of the s and the s' terms, rows a:b, (r, M, f)."""
        s64, scale = self._s64, self._scale
        s, sn = s64.s[a:b], s64.s_next[a:b]
        u_s = (s64.canonical_for(s) - s.unsqueeze(1)) / scale
        u_sn = (s64.canonical_for(self._anchor64[a:b]) - sn.unsqueeze(1)) / scale
        dt = self.density_dtype
        return _features(u_s).to(dt), _features(u_sn).to(dt)

    def _params(self, enc: Tensor, enc_z: Tensor) -> MixtureParams:
        """float64 mixture parameters (kc, r, ...) for cached state encodings (r, h), skills (kc, h)."""
        return _to64(self.disc.heads(enc.unsqueeze(0) + enc_z.unsqueeze(1), consume=True))

    def _canonical_block(
        self, enc_z: Tensor, a: int, b: int, feats_s: Tensor, feats_sn: Tensor
    ) -> Tensor:
        """C(r_int)(z) on rows a:b for the candidate encodings enc_z (kc, h) -> (kc, b - a)."""
        p_s = self._params(self._enc_s[a:b], enc_z)
        p_sn = self._params(self._enc_sn[a:b], enc_z)
        direct = mixture_log_prob(self._u_pairs[a:b], *p_s)
        dt = self.density_dtype
        from_s = _mean_log_density(_quadratic(p_s).to(dt), feats_s)
        from_sn = _mean_log_density(_quadratic(p_sn).to(dt), feats_sn)
        return direct + self.samples.gamma * from_sn - from_s

    def _pairs_block(self, enc_z: Tensor, a: int, b: int) -> Tensor:
        return mixture_log_prob(self._u_pairs[a:b], *self._params(self._enc_s[a:b], enc_z))

    def _run(self, z: Tensor, canonical: bool) -> Tensor:
        enc_z = self.embed(z)
        k, n = enc_z.shape[0], self.samples.n
        rows, kc = self._block_shape(k, self.samples.m if canonical else 0)
        # Checkpoint only when a gradient is wanted: then memory stays at one block too.
        grad = torch.is_grad_enabled() and enc_z.requires_grad
        out = []
        for a in range(0, n, rows):
            cancel.checkpoint()
            b = min(n, a + rows)
            feats: tuple[Tensor, ...] = ()
            if canonical:
                with torch.no_grad():
                    feats = self._canonical_features(a, b)
            block = self._canonical_block if canonical else self._pairs_block
            parts = []
            for k0 in range(0, k, kc):
                ez = enc_z[k0 : k0 + kc]
                if grad:
                    parts.append(checkpoint(block, ez, a, b, *feats, use_reentrant=False))
                else:
                    parts.append(block(ez, a, b, *feats))
            out.append(torch.cat(parts, dim=0))
        return torch.cat(out, dim=1)

    def canonical_intrinsic(self, z: Tensor) -> Tensor:
        """C(r_int(., ., z_k)) on the Pearson pairs for every candidate, (K, N) float64.

        Gradients flow to z when z requires grad (and grad mode is on).
        """
        return self._run(z, canonical=True)

    def canonical_many(self, zs: Sequence[Tensor]) -> list[Tensor]:
        """``canonical_intrinsic`` of several candidate batches, computed as one."""
        with torch.no_grad():
            out = self.canonical_intrinsic(torch.cat(list(zs)))
        return list(out.split([int(z.shape[0]) for z in zs]))

    def intrinsic(self, z: Tensor) -> Tensor:
        """r_int(s_i, s'_i, z_k) on the Pearson pairs, (K, N) float64."""
        return self._run(z, canonical=False)

    # ------------------------------------------------------------------------------ matchers

    def task(self, c_ext: Tensor) -> DADSTaskMatcher:
        """Matcher for an external reward given by its canonicalised vector C(r_ext), (N,)."""
        return DADSTaskMatcher(self, c_ext)

    def ablation(self, reward_fn: RewardFn, metric: AblationMetric) -> DADSAblationMatcher:
        """L1/L2 (+scale) matcher against reward_fn on the Pearson pairs."""
        return DADSAblationMatcher(self, pairs_reward(reward_fn, self.samples), metric)

    # ----------------------------------------------------------------------------- storage

    def to_tensors(self) -> dict[str, Tensor]:
        """The samples as named tensors; the encodings are cheap and rebuilt on load."""
        return self.samples.to_tensors(prefix="samples.")

    @classmethod
    def from_tensors(
        cls, disc: SkillDynamics, tensors: Mapping[str, Tensor]
    ) -> DADSMatchingContext:
        return cls.build(disc, EpicSamples.from_tensors(tensors, prefix="samples."))
