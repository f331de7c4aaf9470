"""The EPIC metrics' losses: the paper's EPIC distance, and its L1/L2 ablations.

Loss factories of the metric registry (``trainer.selection.metrics``): each takes the matching
view, the task reward, the rollout's steps and start (which these ignore) and returns the loss
of candidate skills on the view's precomputed context.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch

from trainer.common.losses import LossFn
from trainer.epic.degenerate import checked_matcher

if TYPE_CHECKING:
    from trainer.selection.view import MatchingView


def epic_loss(
    matching: MatchingView, reward: Any, steps: int, start: torch.Tensor | None
) -> LossFn:
    """EPIC refuses a reward whose canonicalisation is not finite or constant on the samples
    (DegenerateReward): no candidate could be ranked by it."""
    return checked_matcher(matching.context, reward).loss


def ablation_loss(
    matching: MatchingView, reward: Any, steps: int, start: torch.Tensor | None, *, kind: str
) -> LossFn:
    """Direct L1/L2 distances on the Pearson pairs (``kind``: l1, l2, l1_scale, l2_scale)."""
    return matching.context.ablation(reward, kind).loss  # type: ignore[arg-type]
