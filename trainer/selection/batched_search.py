"""Concurrent searches as one: the CEM searches of several requests on one matching context,
run in lock step by one thread (trainer.runtime.batching).

The searches stay separate problems (each its own task, seed and candidates, each its own
result); only the arithmetic is shared: at every iteration the candidates of all of them are
scored in one pass (``Scorer.score_many``) and the CEM updates run as (B, ...) tensor
operations (``trainer.selection.search.select_cem_batch``, the one CEM: a request alone is its
B = 1). A loss that offers no ``Scorer`` (the imagined metric, a rollout-variant
segment) searches on its own thread as before; its model rollouts still batch where they run
(``trainer.selection.imagined_metric``).
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from typing import Any

from trainer.common.batch import coalesce
from trainer.common.losses import LossFn, scorer_of
from trainer.selection.result import SelectionResult
from trainer.selection.search import Bound, _bounds, select, select_cem_batch


def search(
    method: str,
    loss_fn: LossFn,
    skill_dim: int,
    low: Bound = 0.0,
    high: Bound = 1.0,
    seed: int = 0,
    **budget: Any,
) -> SelectionResult:
    """``trainer.selection.search.select``, joined with concurrent CEM searches on the same
    context where a batching hub is active (see the module doc)."""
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
