"""Rewards EPIC cannot rank skills by: not finite, or constant, on the sampled states.

A NaN or infinite reward makes every Pearson correlation NaN, and a constant one makes it 0 for
every candidate: either way every skill "matches" alike, and the pick says nothing. Selection
(``trainer.selection.matching.select_for_task``) refuses such a reward once per task, before any search,
with a :class:`DegenerateReward` that says which case it is and on how many states; the low
level (``batched_pearson_rho``, the matchers) keeps its conventions (constant: rho 0, NaN:
distance +inf).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import torch
from torch import Tensor

from trainer.epic.context import Matcher, MatchingContext
from trainer.epic.distance import RewardFn, canonicalize, constant_tol, pairs_reward
from trainer.epic.sampling import EpicSamples

DegenerateKind = Literal[
    "non_finite", "constant", "canonical_non_finite", "canonical_constant", "no_finite_loss"
]


class DegenerateReward(ValueError):
    """A reward no skill can be matched to: ``kind`` says why, ``bad`` of ``total`` states."""

    def __init__(
        self,
        kind: DegenerateKind,
        message: str,
        *,
        location: str | None = None,
        bad: int | None = None,
        total: int | None = None,
    ) -> None:
        super().__init__(message)
        self.kind = kind
        self.message = message
        self.location = location
        self.bad = bad
        self.total = total

    def at(self, location: str) -> DegenerateReward:
        """The same error, placed at ``location`` in the task (e.g. ``"waypoints[1].reward"``)."""
        return DegenerateReward(
            self.kind, self.message, location=location, bad=self.bad, total=self.total
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "message": self.message,
            "location": self.location,
            "bad": self.bad,
            "total": self.total,
        }

    def __str__(self) -> str:
        return f"{self.location}: {self.message}" if self.location else self.message

    def __reduce__(self) -> tuple[Any, ...]:  # keyword arguments survive pickling
        return (_rebuild, (self.kind, self.message, self.location, self.bad, self.total))


def _rebuild(
    kind: DegenerateKind, message: str, location: str | None, bad: int | None, total: int | None
) -> DegenerateReward:
    return DegenerateReward(kind, message, location=location, bad=bad, total=total)


def _values_tol(values: Tensor) -> float:
    """Centred norm at or below which values count as constant: rounding in their own dtype."""
    eps = float(torch.finfo(values.dtype).eps) if values.is_floating_point() else 0.0
    v = values.to(torch.float64)
    return 16.0 * eps * math.sqrt(v.numel()) * float(v.abs().max())


def check_values(values: Tensor) -> None:
    """Refuse reward values (N,) on sampled states that are not all finite, or are constant."""
    values = values.detach()
    n = int(values.numel())
    if n == 0:
        return
    bad = n - int(torch.isfinite(values).sum())
    if bad:
        raise DegenerateReward(
            "non_finite",
            f"the reward is not finite on {bad} of {n} sampled states (NaN or infinite: e.g. "
            "the log of a negative number, a division by zero, a float32 overflow)",
            bad=bad,
            total=n,
        )
    v = values.to(torch.float64)
    if float((v - v.mean()).norm()) <= _values_tol(values):
        raise DegenerateReward(
            "constant",
            f"the reward is constant over the sampled states ({float(v.mean()):.6g}), so every "
            "skill matches equally",
            bad=n,
            total=n,
        )


def check_pairs(reward_fn: RewardFn, samples: EpicSamples) -> None:
    """Refuse a reward that is not finite, or constant, on the Pearson pairs (s_i, s'_i): one
    evaluation of the reward on the N pairs."""
    check_values(pairs_reward(reward_fn, samples))


def check_canonical(c: Tensor) -> None:
    """Refuse a canonicalised reward C(r) (N,) that is not finite or is constant.

    The constant rule is the matchers' own (``constant_tol``): where it holds, every candidate
    would get rho 0. With finite, non-constant pairs this is a reward that is not finite on some
    canonical states around them, or one that is pure potential shaping there.
    """
    n = int(c.numel())
    bad = n - int(torch.isfinite(c).sum())
    if bad:
        raise DegenerateReward(
            "canonical_non_finite",
            f"the reward's EPIC canonicalisation is not finite on {bad} of {n} sampled states: "
            "the reward is not finite on some of the canonical states around them",
            bad=bad,
            total=n,
        )
    c64 = c.detach().to(torch.float64)
    if float((c64 - c64.mean()).norm()) <= float(constant_tol(c64)):
        raise DegenerateReward(
            "canonical_constant",
            "the reward is constant over the sampled states once EPIC removes potential shaping "
            "(its canonicalisation is constant), so every skill matches equally",
            bad=n,
            total=n,
        )


def checked_matcher(context: MatchingContext, reward_fn: RewardFn) -> Matcher:
    """``context.task_for_reward(reward_fn)``, refusing a degenerate canonicalisation (one
    canonicalisation, as the unchecked call)."""
    with torch.no_grad():
        c = canonicalize(reward_fn, context.samples)
    check_canonical(c)
    return context.task(c)


def check_loss(loss: float, metric: str) -> None:
    """After a search: a best loss that is not finite means no candidate could be scored."""
    if not math.isfinite(loss):
        raise DegenerateReward(
            "no_finite_loss",
            f"no candidate skill has a finite {metric} loss: the reward is not finite on the "
            "states the skills reach",
        )
