"""The EPIC metrics' losses: the paper's EPIC distance, and its L1/L2 ablations.

Loss factories of the metric registry (``trainer.selection.metrics``): each takes a
``LossRequest`` (the matching view, the task reward, the rollout's steps and start, which these
ignore) and returns the loss of candidate skills on the view's precomputed context.
"""

from __future__ import annotations

from trainer.common.losses import LossFn
from trainer.epic.degenerate import checked_matcher
from trainer.selection.view import LossRequest


def epic_loss(req: LossRequest) -> LossFn:
    """EPIC refuses a reward whose canonicalisation is not finite or constant on the samples
    (DegenerateReward): no candidate could be ranked by it."""
    return checked_matcher(req.matching.context, req.reward).loss


def ablation_loss(req: LossRequest, *, kind: str) -> LossFn:
    """Direct L1/L2 distances on the Pearson pairs (``kind``: l1, l2, l1_scale, l2_scale)."""
    return req.matching.context.ablation(req.reward, kind).loss  # type: ignore[arg-type]
