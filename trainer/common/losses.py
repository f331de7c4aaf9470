"""The loss protocol between the matching math and the searches.

A loss maps candidate skills ``Z (K, d)`` to their losses ``(K,)``. A matcher whose losses can
score many tasks' candidates in one pass (EPIC on one context) offers a ``Scorer``: the
searches of concurrent requests then run in lock step with one scoring pass per iteration.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from typing import Any

from torch import Tensor

LossFn = Callable[[Tensor], Tensor]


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


def score_alone(pairs: Sequence[tuple[LossFn, Tensor]]) -> list[Tensor]:
    """Each loss on its own candidates: the ``score_many`` of losses that share nothing."""
    return [loss(z) for loss, z in pairs]
