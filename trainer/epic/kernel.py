"""EPIC matching with the sharpened CIC reward (the "vmf" skill reward; docs/decisions.md).

CIC's discriminator scores a transition against a skill by the cosine between the pair embedding
g(s, s') and the skill embedding h(z). The paper's intrinsic reward is the logit cos / T, linear in
h(z), which gives the O(K e^2) closed form of ``trainer.epic.cic.CICMatchingContext``. As a
function of the state that logit is the cosine of an angle on the embedding sphere: flat near the
skill's end point and flat again far from it. Pearson against a distance-shaped task reward then
favours skills whose profile is broad over ones that end at the goal (measured on planar).

The "vmf" reward is the von Mises-Fisher kernel of the same two embeddings,

    r(s, s', z) = exp((cos(g(s, s'), h(z)) - 1) / tau),

a monotone transform of the logit (the reference code's exp(cos / T) with a matching temperature
tau, shifted so it never overflows; the shift is a constant factor, which Pearson ignores). A small
tau keeps only where the discriminator places the skill. It is not linear in h(z), so each
candidate is canonicalised exactly on cached pair embeddings: O(N M e) per candidate instead of
O(e^2), which is why this path wants few canonical samples (M of 16 suffices, measured).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import torch
from torch import Tensor

from trainer.common import cancel
from trainer.epic.cic import AblationMatcher, AblationMetric, CICLike, embed, param_dtype
from trainer.epic.context import CanonicalisingContext
from trainer.epic.distance import RewardFn, pairs_reward, pearson_distance_batched
from trainer.epic.sampling import EpicSamples

logger = logging.getLogger(__name__)

# Cached canonical pair embeddings: 2 N M rows of e floats. 1024 x 64 pairs x 2 x 64 floats = 32 MB.
MAX_KERNEL_PAIRS = 1024 * 64
# Candidates scored per chunk: bounds the (N M, chunk) intermediate at ~64 MB in float32.
CANDIDATE_CHUNK = 256


def vmf(cos: Tensor, tau: float) -> Tensor:
    return torch.exp((cos - 1.0) / tau)


class KernelTaskMatcher:
    """EPIC loss of candidate skills under the vmf reward against one canonicalised task reward."""

    def __init__(self, ctx: CICKernelContext, c_ext: Tensor) -> None:
        self.ctx = ctx
        self.c_ext = c_ext.detach().to(torch.float64)

    def canonical_intrinsic(self, z: Tensor) -> Tensor:
        """C(r_vmf(., ., z_k)) on the Pearson pairs for every candidate, (K, N) float64."""
        ctx, s = self.ctx, self.ctx.samples
        n, m = s.n, s.m
        h_all = embed(ctx.disc, z).to(ctx.g_direct.dtype)
        rows = []
        for a in range(0, h_all.shape[0], CANDIDATE_CHUNK):
            cancel.checkpoint()
            h = h_all[a : a + CANDIDATE_CHUNK].T  # (e, k)
            direct = vmf(ctx.g_direct @ h, ctx.tau)
            from_next = vmf(ctx.g_next @ h, ctx.tau).reshape(n, m, -1).mean(dim=1)
            from_s = vmf(ctx.g_s @ h, ctx.tau).reshape(n, m, -1).mean(dim=1)
            rows.append((direct.double() + s.gamma * from_next.double() - from_s.double()).T)
        return torch.cat(rows)

    def loss(self, z: Tensor) -> Tensor:
        """EPIC distance per candidate, (K,) float64; differentiable in z."""
        return pearson_distance_batched(self.canonical_intrinsic(z), self.c_ext)

    __call__ = loss


class KernelAblationMatcher(AblationMatcher):
    """L1/L2 (+scale) of the vmf reward against the task reward on the Pearson pairs."""

    def __init__(self, ctx: CICKernelContext, r_ext: Tensor, metric: AblationMetric) -> None:
        super().__init__(ctx.disc, ctx.g_direct, r_ext, metric)
        self.tau = ctx.tau

    def intrinsic(self, z: Tensor) -> Tensor:
        return vmf(embed(self.disc, z) @ self.g_pairs.T, self.tau)


@dataclass(frozen=True, eq=False, repr=False)
class CICKernelContext(CanonicalisingContext[KernelTaskMatcher]):
    """Pair embeddings of a CIC discriminator on fixed EPIC samples, for the vmf reward.

    g_direct (N, e) for the Pearson pairs; g_next and g_s (N M, e) for the canonical pairs
    (s'_i, X_j) and (s_i, X_j), X_j around the anchor of each term as in ``canonicalize``.
    Same interface as ``trainer.epic.cic.CICMatchingContext`` (trainer.epic.MatchingContext).
    """

    disc: CICLike
    samples: EpicSamples
    tau: float
    g_direct: Tensor
    g_next: Tensor
    g_s: Tensor

    @classmethod
    def build(cls, disc: CICLike, samples: EpicSamples, tau: float) -> CICKernelContext:
        """Caches 2 N M + N pair embeddings; callers keep N M within MAX_KERNEL_PAIRS and tau in
        the range SamplingConfig allows (trainer.library.sampling.check_skill_reward)."""
        t0 = time.perf_counter()
        samples = samples.to(param_dtype(disc))
        with torch.no_grad():
            enc_s = disc.encode_state(samples.s)
            g_direct = disc.combine(enc_s, disc.encode_next(samples.s_next))

            def canonical_pairs(first_enc: Tensor, anchor: Tensor) -> Tensor:
                next_enc = disc.encode_next(samples.canonical_for(anchor))  # (N, M, e)
                g = disc.combine(first_enc.unsqueeze(1), next_enc)
                return g.reshape(-1, g.shape[-1]).contiguous()

            g_next = canonical_pairs(
                disc.encode_state(samples.s_next), samples.next_anchor(samples.s, samples.s_next)
            )
            g_s = canonical_pairs(enc_s, samples.s)
        logger.debug(
            "CIC kernel context: N=%d M=%d in %.1f ms",
            samples.n,
            samples.m,
            1e3 * (time.perf_counter() - t0),
        )
        return cls(disc, samples, float(tau), g_direct, g_next, g_s)

    def task(self, c_ext: Tensor) -> KernelTaskMatcher:
        if c_ext.shape != (self.samples.n,):
            raise ValueError(f"c_ext must be ({self.samples.n},), got {tuple(c_ext.shape)}")
        return KernelTaskMatcher(self, c_ext)

    def ablation(self, reward_fn: RewardFn, metric: AblationMetric) -> KernelAblationMatcher:
        return KernelAblationMatcher(self, pairs_reward(reward_fn, self.samples), metric)
