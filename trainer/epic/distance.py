"""EPIC canonicalisation and the Pearson (EPIC) distance between rewards (docs/architecture.md).

A reward is a batched function ``r(s, s') -> (B,)`` of transitions. EPIC canonicalises it on
sampled transitions (the constant term dropped, Pearson ignores it)

    C(r)_i = r(s_i, s'_i) + gamma * mean_j r(s'_i, X_j(a_i)) - mean_j r(s_i, X_j(s_i))

and compares two rewards by D = sqrt((1 - rho(C(r_a), C(r_b))) / 2), rho the Pearson correlation
clipped to [-1, 1] (0 for a numerically constant vector; NaN where a vector is not finite, and a
NaN rho is distance +inf, the worst: a non-finite reward never looks like a match). The
canonical next-states X_j(x) are one shared set X_j ("workspace", the EPIC reference) or x plus
shared offsets ("local", "gaussian"), see trainer.epic.sampling; a_i is s'_i (anchor "each") or
s_i (anchor "first").

Potential shaping F = gamma * Phi(s') - Phi(s) is removed exactly (up to a constant, which Pearson
ignores) only with a shared canonical set: there C(F)_i = (gamma^2 - gamma) * mean_j Phi(X_j). With
per-state canonical sets the residual is C(F)_i = gamma * (gamma * Pbar(a_i) - Pbar(s_i)), with
Pbar(x) = mean_j Phi(X_j(x)): for anchor "each" itself a shaping term, so "local" and "gaussian"
canonicalisation are NOT shaping-invariant; anchor "first" leaves (gamma^2 - gamma) * Pbar(s_i).
That is what the algebra says; tests check both identities.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

from trainer.common import cancel
from trainer.epic.sampling import EpicSamples

RewardFn = Callable[[Tensor, Tensor], Tensor]
"""r(s (B, d), s_next (B, d)) -> (B,)."""

# Pairs per chunk: bounds memory at N * M = 1M pairs; 16k was the fastest size measured on CPU
# for the context builds (through the discriminator). A task reward's canonicalisation is
# cheaper per pair, and reads canonical states its context keeps (trainer.epic.sampling):
# fastest at 256k pairs (3.7 -> 2.1 ms for a goal on the shipped planar sampling, one thread,
# against 64k; the numbers are the same, row by row), and four chunks instead of sixteen are
# also fewer torch calls, each a GIL hand-off under concurrent requests.
DEFAULT_MAX_PAIRS = 1 << 14
CANONICALIZE_MAX_PAIRS = 1 << 18
_EPS64 = float(torch.finfo(torch.float64).eps)


def _eval_reward(reward_fn: RewardFn, s: Tensor, s_next: Tensor) -> Tensor:
    r = reward_fn(s, s_next)
    if r.shape != (s.shape[0],):
        raise ValueError(f"reward_fn must return shape ({s.shape[0]},), got {tuple(r.shape)}")
    return r


def _mean_over_canonical(
    reward_fn: RewardFn, x: Tensor, canon: Tensor, uses_prev: bool = True
) -> Tensor:
    """mean_j r(x_i, X_j) for first states x (n, d) and their canonical states (n, M, d) -> (n,).
    A reward that never reads its first state (``uses_prev`` False) is handed the canonical
    states there too, which spares copying x out to (n * M, d)."""
    n, m, d = canon.shape
    second = canon.reshape(n * m, d)
    first = x.unsqueeze(1).expand_as(canon).reshape(n * m, d) if uses_prev else second
    return _eval_reward(reward_fn, first, second).reshape(n, m).mean(dim=1)


def canonicalize(
    reward_fn: RewardFn, samples: EpicSamples, max_pairs: int = CANONICALIZE_MAX_PAIRS
) -> Tensor:
    """C(r) on the Pearson pairs, (N,). Chunked over rows so at most ~max_pairs pairs are live.

    Gradients flow if reward_fn is differentiable; wrap in torch.no_grad() when they are not needed.
    """
    rows = max(1, max_pairs // samples.m)
    # A reward of s' alone (a compiled spec that never reads ``prev``) takes the same values in
    # both canonical terms when they share their canonical states: the anchor "first" centres
    # both on s_i, and a shared set is the same for every state. Then one term is the other,
    # computed once: the same numbers (bit for bit) for half the reward evaluations.
    uses_prev = getattr(reward_fn, "uses_prev", True) is not False
    same_terms = not uses_prev and (samples.mode == "shared" or samples.anchor == "first")
    out = []
    for start in range(0, samples.n, rows):
        cancel.checkpoint()
        stop = start + rows
        s, s_next = samples.s[start:stop], samples.s_next[start:stop]
        direct = _eval_reward(reward_fn, s, s_next)
        from_s = _mean_over_canonical(reward_fn, s, samples.canonical_rows(start, stop), uses_prev)
        from_next = (
            from_s
            if same_terms
            else _mean_over_canonical(
                reward_fn,
                s_next,
                samples.canonical_rows(start, stop)
                if samples.anchor == "first"  # the s' term's canonical states are s_i's too
                else samples.canonical_for(s_next),
                uses_prev,
            )
        )
        out.append(direct + samples.gamma * from_next - from_s)
    return torch.cat(out)


def constant_tol(x: Tensor) -> Tensor:
    """Centred norm at or below which a row counts as numerically constant (float64 rounding)."""
    return 16.0 * _EPS64 * math.sqrt(x.shape[-1]) * x.abs().amax(dim=-1)


def rho_to_distance(rho: Tensor) -> Tensor:
    """sqrt((1 - rho) / 2) with rho clipped to [-1, 1]: rho rounding above 1 gives 0, not 1.

    A NaN rho (a non-finite reward) is +inf, worse than any real distance, never 0.
    Gradient-safe at rho = 1 (the gradient there is set to 0 instead of inf).
    """
    x = 0.5 * (1.0 - rho.clamp(-1.0, 1.0))
    d = torch.where(x > 0, torch.sqrt(x.clamp_min(torch.finfo(x.dtype).tiny)), torch.zeros_like(x))
    return torch.where(torch.isnan(rho), torch.full_like(d, math.inf), d)


def batched_pearson_rho(a: Tensor, b: Tensor) -> Tensor:
    """Pearson correlation along the last dim (shapes broadcast), in float64, clipped to [-1, 1].

    A (numerically) constant vector has no correlation: rho = 0 by definition, i.e. distance
    sqrt(1/2), the distance of uncorrelated rewards. That keeps a degenerate reward from looking
    like a perfect (0) or worst (1) match. A row with a non-finite entry has rho = NaN (distance
    +inf), whatever the constant rule would say of it.
    """
    a, b = torch.broadcast_tensors(a.to(torch.float64), b.to(torch.float64))
    ac = a - a.mean(dim=-1, keepdim=True)
    bc = b - b.mean(dim=-1, keepdim=True)
    na, nb = ac.norm(dim=-1), bc.norm(dim=-1)
    ok = (na > constant_tol(a)) & (nb > constant_tol(b))
    denom = torch.where(ok, na * nb, torch.ones_like(na))
    rho = torch.where(ok, (ac * bc).sum(dim=-1) / denom, torch.zeros_like(na))
    finite = torch.isfinite(a).all(dim=-1) & torch.isfinite(b).all(dim=-1)
    return torch.where(finite, rho.clamp(-1.0, 1.0), torch.full_like(rho, math.nan))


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


def pairs_reward(reward_fn: RewardFn, samples: EpicSamples) -> Tensor:
    """r(s_i, s'_i) on the Pearson pairs, (N,), without gradients (what the ablations compare)."""
    with torch.no_grad():
        return _eval_reward(reward_fn, samples.s, samples.s_next)
