"""Concurrent searches as one: the CEM searches of several requests on one matching context,
run in lock step by one thread (trainer.runtime.batching).

The searches stay separate problems (each its own task, seed and candidates, each its own
result); only the arithmetic is shared: at every iteration the candidates of all of them are
scored in one pass (``Scorer.score_many``) and the CEM updates run as (B, ...) tensor
operations. A request alone runs ``trainer.selection.search.select_cem`` itself, with the same numbers as
without batching. A loss that offers no ``Scorer`` (the imagined metric, a rollout-variant
segment) searches on its own thread as before; its model rollouts still batch where they run
(``trainer.selection.imagined_metric``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from trainer.common import cancel
from trainer.runtime.batching import coalesce
from trainer.selection.search import (
    Bound,
    LossFn,
    SelectionResult,
    _bounds,
    _check,
    _generator,
    select,
    select_cem,
)


@dataclass(frozen=True)
class Scorer:
    """How a family of losses scores many tasks' candidates at once: ``key`` names what they
    share (a context), ``score_many([(loss, z), ...])`` returns each loss's values."""

    key: Hashable
    score_many: Callable[[Sequence[tuple[LossFn, Tensor]]], list[Tensor]]


def owner(loss: LossFn) -> Any:
    """The object a bound-method loss belongs to (its matcher), else None."""
    return getattr(loss, "__self__", None)


def scorer_of(loss: LossFn) -> Scorer | None:
    """The loss's ``Scorer``: a bound ``loss`` method of a matcher that defines ``scorer()``."""
    make = getattr(owner(loss), "scorer", None)
    return make() if callable(make) else None


def search(
    method: str,
    loss_fn: LossFn,
    skill_dim: int,
    low: Bound = 0.0,
    high: Bound = 1.0,
    seed: int = 0,
    **budget: Any,
) -> SelectionResult:
    """``trainer.selection.search.select``, joined with concurrent CEM searches on the same context where
    a batching hub is active (see the module doc)."""
    scorer = scorer_of(loss_fn) if method == "cem" else None
    if scorer is None:
        return select(method, loss_fn, skill_dim, low, high, seed, **budget)
    lo, hi = _bounds(skill_dim, low, high)
    key: tuple[Hashable, ...] = ("cem", scorer.key, skill_dim, tuple(lo.tolist()))
    key += (tuple(hi.tolist()), *sorted(budget.items()))

    def run(problems: Sequence[tuple[LossFn, int]]) -> list[SelectionResult]:
        return select_cem_batch(problems, scorer.score_many, skill_dim, lo, hi, **budget)

    result: SelectionResult = coalesce(key, run, (loss_fn, seed))
    return result


def select_cem_batch(
    problems: Sequence[tuple[LossFn, int]],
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
    """``select_cem`` for B problems at once (same budget and support), each with its own loss
    and seed: each draws its own candidates from its own generator, as alone; the scoring and
    the Gaussian updates run over all of them together. One problem is ``select_cem`` itself."""
    if len(problems) == 1:
        loss, seed = problems[0]
        return [
            select_cem(
                loss, skill_dim, low, high, seed, iterations, samples, elites,
                init_mean, init_std, min_std,
            )
        ]  # fmt: skip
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
