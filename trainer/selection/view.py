"""What selection reads of a matching context: the protocol the metrics' loss factories (``LossRequest``)
and the task selection take, so a wrapper (the service's loss cache) serves wherever a
``trainer.selection.matching.Matching`` does, without the core calling back into a subclass."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import torch

from trainer.common.losses import LossFn
from trainer.epic import MatchingContext, SamplingConfig
from trainer.library.format import SkillLibrary


class MatchingView(Protocol):
    """What selection reads of a matching: a ``Matching``, or a wrapper around one (the
    service's, which memoises ``loss_fn`` per task reward)."""

    @property
    def library(self) -> SkillLibrary: ...

    @property
    def sampling(self) -> SamplingConfig: ...

    @property
    def context(self) -> MatchingContext: ...

    def loss_fn(
        self,
        reward: Any,
        metric: str = ...,
        steps: int | None = ...,
        start: torch.Tensor | None = ...,
    ) -> LossFn: ...


@dataclass(frozen=True)
class LossRequest:
    """What a metric's loss factory is asked for: the loss of candidate skills for ``reward`` on
    ``matching``'s context; ``steps`` and ``start`` (None: the env's reset states) are the
    imagined rollout's, which the EPIC metrics ignore."""

    matching: MatchingView
    reward: Any
    steps: int
    start: torch.Tensor | None = None
