"""Skill selection: minimise a batched loss over the skill support.

Every method takes ``loss_fn(Z (K, d)) -> (K,)`` (e.g. ``TaskMatcher.loss``), keeps every
candidate inside the support box [low, high] (the reference lets CEM and GD leave it), and
returns the best candidate it has *seen*, with the loss that was computed for it.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor

from trainer.common import cancel
from trainer.common.losses import LossFn, score_alone
from trainer.selection.methods import get_method
from trainer.selection.result import SelectionResult

logger = logging.getLogger(__name__)

Bound = float | Sequence[float] | Tensor
Seed = int | torch.Generator
# rollout(skills_so_far, steps_per_segment) -> states (T, d) visited during the LAST segment.
RolloutFn = Callable[[list[list[float]], list[int]], Tensor]
# make_loss_for_segment(k, pearson_states or None for the base samples) -> loss_fn
SegmentLossFactory = Callable[[int, Tensor | None], LossFn]


def _bounds(skill_dim: int, low: Bound, high: Bound) -> tuple[Tensor, Tensor]:
    lo = torch.as_tensor(low, dtype=torch.float32).flatten().expand(skill_dim).clone()
    hi = torch.as_tensor(high, dtype=torch.float32).flatten().expand(skill_dim).clone()
    if not bool((hi > lo).all()):
        raise ValueError(f"skill support needs high > low, got {lo.tolist()} .. {hi.tolist()}")
    return lo, hi


def _generator(seed: Seed) -> torch.Generator:
    return seed if isinstance(seed, torch.Generator) else torch.Generator().manual_seed(int(seed))


def _check(losses: Tensor, k: int) -> Tensor:
    if losses.shape != (k,):
        raise ValueError(f"loss_fn must return shape ({k},), got {tuple(losses.shape)}")
    # A NaN loss must never win the argmin.
    return torch.nan_to_num(losses.detach().to(torch.float64), nan=math.inf)


def _score(loss_fn: LossFn, z: Tensor) -> Tensor:
    with torch.no_grad():
        return _check(loss_fn(z), z.shape[0])


class _Best:
    """Tracks the best candidate seen so far."""

    def __init__(self) -> None:
        self.loss = math.inf
        self.skill: Tensor | None = None

    def update(self, z: Tensor, losses: Tensor) -> float:
        k = int(torch.argmin(losses))
        if float(losses[k]) < self.loss or self.skill is None:
            self.loss, self.skill = float(losses[k]), z[k].detach().clone()
        return float(losses[k])


def _result(
    best: _Best, method: str, scored: int, t0: float, history: list[float] | None
) -> SelectionResult:
    assert best.skill is not None
    elapsed = 1e3 * (time.perf_counter() - t0)
    logger.debug("%s: loss %.4f after %d candidates, %.1f ms", method, best.loss, scored, elapsed)
    return SelectionResult(
        skill=[float(x) for x in best.skill],
        loss=best.loss,
        method=method,
        candidates_scored=scored,
        elapsed_ms=elapsed,
        history=history,
    )


def _score_once(loss_fn: LossFn, z: Tensor, method: str, t0: float) -> SelectionResult:
    """The searches that score one set of candidates: the best of them."""
    best = _Best()
    best.update(z, _score(loss_fn, z))
    return _result(best, method, z.shape[0], t0, None)


def select_random(
    loss_fn: LossFn,
    skill_dim: int,
    low: Bound = 0.0,
    high: Bound = 1.0,
    seed: Seed = 0,
    n_candidates: int = 5000,
) -> SelectionResult:
    """Score n_candidates uniform skills at once; keep the lowest loss."""
    t0 = time.perf_counter()
    lo, hi = _bounds(skill_dim, low, high)
    z = lo + (hi - lo) * torch.rand(n_candidates, skill_dim, generator=_generator(seed))
    return _score_once(loss_fn, z, "random", t0)


def select_cem(
    loss_fn: LossFn,
    skill_dim: int,
    low: Bound = 0.0,
    high: Bound = 1.0,
    seed: Seed = 0,
    iterations: int = 5,
    samples: int = 1000,
    elites: int = 100,
    init_mean: float = 0.5,
    init_std: float = 0.25,
    min_std: float = 0.02,
) -> SelectionResult:
    """Cross-entropy method with a diagonal Gaussian: ``select_cem_batch`` of one problem.

    ``init_mean``, ``init_std`` and ``min_std`` are fractions of the support width (0.5 and 0.25
    on [0, 1]^d as in the paper). Samples are clipped to the support; the std is floored at
    min_std * width so the search cannot collapse onto a clipped face.
    """
    budget = (iterations, samples, elites, init_mean, init_std, min_std)
    return select_cem_batch([(loss_fn, seed)], score_alone, skill_dim, low, high, *budget)[0]


def select_cem_batch(
    problems: Sequence[tuple[LossFn, Seed]],
    score_many: Callable[[Sequence[tuple[LossFn, Tensor]]], list[Tensor]],
    skill_dim: int,
    low: Bound = 0.0,
    high: Bound = 1.0,
    iterations: int = 5,
    samples: int = 1000,
    elites: int = 100,
    init_mean: float = 0.5,
    init_std: float = 0.25,
    min_std: float = 0.02,
) -> list[SelectionResult]:
    """The cross-entropy method for B problems at once (same budget and support), each with
    its own loss and seed: each draws its own candidates from its own generator, as alone; the
    scoring (one ``score_many`` pass per iteration) and the Gaussian updates run over all of them
    together as (B, ...) tensors. ``select_cem`` is this at B = 1."""
    if not 0 < elites <= samples:
        raise ValueError(f"need 0 < elites <= samples, got {elites}, {samples}")
    t0 = time.perf_counter()
    lo, hi = _bounds(skill_dim, low, high)
    b = len(problems)
    gens = [_generator(seed) for _, seed in problems]
    width = hi - lo
    mean = (lo + init_mean * width).expand(b, skill_dim).clone()
    std = (init_std * width).expand(b, skill_dim).clone()
    floor = min_std * width
    best_loss = torch.full((b,), math.inf, dtype=torch.float64)
    best_z = torch.zeros(b, skill_dim)
    history: list[list[float]] = [[] for _ in range(b)]
    for it in range(iterations):
        cancel.checkpoint()
        noise = torch.stack([torch.randn(samples, skill_dim, generator=g) for g in gens])
        z = torch.clamp(mean[:, None] + std[:, None] * noise, min=lo, max=hi)  # (B, S, d)
        with torch.no_grad():
            scored = score_many([(loss, z[i]) for i, (loss, _) in enumerate(problems)])
        losses = torch.stack([_check(v, samples) for v in scored])  # (B, S) float64
        k = torch.argmin(losses, dim=1)
        it_best = losses.gather(1, k[:, None]).squeeze(1)
        better = it_best < best_loss if it else torch.ones(b, dtype=torch.bool)
        best_loss = torch.where(better, it_best, best_loss)
        best_z = torch.where(better[:, None], z[torch.arange(b), k], best_z)
        for i, value in enumerate(it_best.tolist()):
            history[i].append(value)
        idx = torch.topk(losses, elites, dim=1, largest=False).indices
        elite = z.gather(1, idx[..., None].expand(-1, -1, skill_dim))  # (B, elites, d)
        mean = elite.mean(dim=1)
        std = torch.maximum(elite.std(dim=1, unbiased=False), floor)
    elapsed = 1e3 * (time.perf_counter() - t0)
    return [
        SelectionResult(
            skill=[float(x) for x in best_z[i]],
            loss=float(best_loss[i]),
            method="cem",
            candidates_scored=iterations * samples,
            elapsed_ms=elapsed,
            history=history[i],
        )
        for i in range(b)
    ]


def select_gd(
    loss_fn: LossFn,
    skill_dim: int,
    low: Bound = 0.0,
    high: Bound = 1.0,
    seed: Seed = 0,
    steps: int = 500,
    lr: float = 5e-3,
    init: Sequence[float] | Tensor | None = None,
    restarts: int = 1,
) -> SelectionResult:
    """Projected Adam on z (the paper runs 5000 steps at lr 5e-3; 500 is our default budget).

    The first start is ``init`` (default: the support's centre), further ``restarts - 1`` starts
    are uniform; all run as one batch. z is clamped to the support after every step.
    """
    t0 = time.perf_counter()
    lo, hi = _bounds(skill_dim, low, high)
    start = lo + 0.5 * (hi - lo) if init is None else torch.as_tensor(init, dtype=torch.float32)
    starts = [torch.clamp(start.flatten().expand(skill_dim), min=lo, max=hi)]
    if restarts > 1:
        gen = _generator(seed)
        starts.extend(lo + (hi - lo) * torch.rand(restarts - 1, skill_dim, generator=gen))
    z = torch.stack(starts).requires_grad_(True)
    opt = torch.optim.Adam([z], lr=lr)
    best, history = _Best(), []
    for step in range(steps + 1):
        cancel.checkpoint()
        losses = loss_fn(z)
        history.append(best.update(z, _check(losses, z.shape[0])))
        if step == steps:
            break
        # autograd.grad, not backward(): no gradients pile up on the loss's own parameters.
        (grad,) = torch.autograd.grad(losses.sum(), z)
        z.grad = grad.nan_to_num(
            nan=0.0, posinf=0.0, neginf=0.0
        )  # a degenerate point must not poison z
        opt.step()
        with torch.no_grad():
            z.copy_(torch.clamp(z, min=lo, max=hi))
    return _result(best, "gd", (steps + 1) * z.shape[0], t0, history)


def select_grid(
    loss_fn: LossFn,
    skill_dim: int,
    low: Bound = 0.0,
    high: Bound = 1.0,
    seed: Seed = 0,
    n_points: int = 10,
) -> SelectionResult:
    """URLB-style sweep along the diagonal: z_k = low + k / (n - 1) * (high - low)."""
    del seed  # deterministic
    t0 = time.perf_counter()
    lo, hi = _bounds(skill_dim, low, high)
    frac = torch.linspace(0.0, 1.0, n_points).unsqueeze(1)
    return _score_once(loss_fn, lo + frac * (hi - lo), "grid", t0)


def select(
    method: str,
    loss_fn: LossFn,
    skill_dim: int,
    low: Bound = 0.0,
    high: Bound = 1.0,
    seed: Seed = 0,
    **budget: Any,
) -> SelectionResult:
    """Run one registered selection method (trainer.selection.methods) by name; ``budget`` goes to it."""
    return get_method(method).search(loss_fn, skill_dim, low, high, seed, **budget)


def select_sequence(
    segment_loss_fns: Sequence[LossFn],
    method: str,
    skill_dim: int,
    low: Bound = 0.0,
    high: Bound = 1.0,
    seed: int = 0,
    **budget: Any,
) -> list[SelectionResult]:
    """Offline sequencing: each segment matched independently (segment k uses seed + k)."""
    return [
        select(method, fn, skill_dim, low, high, seed + k, **budget)
        for k, fn in enumerate(segment_loss_fns)
    ]


def latter_half(states: Tensor) -> Tensor:
    """The Pearson states a segment matches on: the latter half of the previous segment's."""
    if states.ndim != 2 or states.shape[0] == 0:
        raise ValueError(f"need rollout states (T, d) with T > 0, got {tuple(states.shape)}")
    return states[states.shape[0] // 2 :]


def select_sequence_rollout(
    make_loss_for_segment: SegmentLossFactory,
    rollout: RolloutFn,
    steps_per_segment: int | Sequence[int],
    method: str,
    skill_dim: int,
    n_segments: int | None = None,
    low: Bound = 0.0,
    high: Bound = 1.0,
    seed: int = 0,
    **budget: Any,
) -> list[SelectionResult]:
    """Rollout sequencing: segment k >= 1 matches on the states of segment k - 1.

    Segment 0 uses the base samples (``make_loss_for_segment(0, None)``). For k >= 1 the skills
    chosen so far are rolled out (``rollout(skills[:k], steps[:k])`` returns the states of the
    last segment, k - 1) and the latter half of those states are the Pearson states of segment k.
    The reference indexes segment k - 2 from the third waypoint on; we do not. Each result's
    ``env_samples`` counts the steps of that rollout, sum(steps[:k]), assuming it starts from the
    initial state.
    """
    if isinstance(steps_per_segment, int):
        if n_segments is None:
            raise ValueError("n_segments is required when steps_per_segment is an int")
        steps = [steps_per_segment] * n_segments
    else:
        steps = [int(s) for s in steps_per_segment]
        if n_segments is not None and n_segments != len(steps):
            raise ValueError(f"n_segments={n_segments} but {len(steps)} segment lengths given")
    results: list[SelectionResult] = []
    for k in range(len(steps)):
        cancel.checkpoint()
        pearson: Tensor | None = None
        env_samples = 0
        if k > 0:
            pearson = latter_half(rollout([r.skill for r in results], steps[:k]))
            env_samples = sum(steps[:k])
        result = select(
            method, make_loss_for_segment(k, pearson), skill_dim, low, high, seed + k, **budget
        )
        result.env_samples = env_samples
        results.append(result)
    return results
