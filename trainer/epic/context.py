"""The interface shared by the matching contexts, so callers (trainer.selection.matching) can swap them.

A context holds a skill discriminator's z-independent work on fixed EPIC samples, and builds, per
external reward, a matcher whose ``loss`` scores candidate skills. Three satisfy it:
``CICMatchingContext`` (the CIC closed form, trainer.epic.cic), ``CICKernelContext`` (the vmf
skill reward, trainer.epic.kernel) and ``DADSMatchingContext`` (DADS skill dynamics,
trainer.epic.dads). All three subclass ``CanonicalisingContext``, which gives them
``task_for_reward`` on top of their own ``task``.
"""

from __future__ import annotations

from typing import Generic, Literal, Protocol, TypeVar

import torch
from torch import Tensor

from trainer.epic.distance import RewardFn, canonicalize
from trainer.epic.sampling import EpicSamples

# The paper's matching-metric ablations: direct L1/L2 on the Pearson pairs, with or without a
# fitted scale (no canonicalisation).
AblationMetric = Literal["l1", "l2", "l1_scale", "l2_scale"]
ABLATION_METRICS: tuple[str, ...] = ("l1", "l2", "l1_scale", "l2_scale")


class Matcher(Protocol):
    """Scores candidate skills against one external reward (lower is a better match)."""

    def loss(self, z: Tensor) -> Tensor:
        """Loss per candidate, z (K, skill_dim) -> (K,) float64."""
        ...


class MatchingContext(Protocol):
    """What trainer.selection.matching needs from a context (all three contexts satisfy it)."""

    @property
    def samples(self) -> EpicSamples:
        """The EPIC samples (Pearson pairs, canonical states) the context was built on."""
        ...

    def task_for_reward(self, reward_fn: RewardFn) -> Matcher:
        """EPIC matcher: canonicalise reward_fn on the samples, compare by Pearson distance."""
        ...

    def task(self, c_ext: Tensor) -> Matcher:
        """EPIC matcher for a reward given by its canonicalised vector C(r_ext), (N,)."""
        ...

    def ablation(self, reward_fn: RewardFn, metric: AblationMetric) -> Matcher:
        """L1/L2 (+scale) matcher against reward_fn on the Pearson pairs, no canonicalisation."""
        ...


M = TypeVar("M", bound=Matcher)


class CanonicalisingContext(Generic[M]):
    """The EPIC half of a context: ``task_for_reward`` canonicalises, ``task`` builds the matcher.

    A context subclasses it with its matcher type and defines ``samples`` and ``task``.
    """

    samples: EpicSamples

    def task(self, c_ext: Tensor) -> M:
        """Matcher for an external reward given by its canonicalised vector C(r_ext), (N,)."""
        raise NotImplementedError

    def task_for_reward(self, reward_fn: RewardFn) -> M:
        """Canonicalise reward_fn on the context's samples and build its matcher."""
        with torch.no_grad():
            return self.task(canonicalize(reward_fn, self.samples))
