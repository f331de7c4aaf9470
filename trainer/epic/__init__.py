"""EPIC distance between rewards and the batched skill matching losses built on it.

``sampling`` draws the EPIC samples, ``distance`` canonicalises rewards and compares them by
Pearson distance, ``cic`` is the CIC closed form, ``kernel`` the vmf skill reward, ``dads`` the
DADS skill dynamics; ``context`` is the interface the three matching contexts share.

Pure math: imports only ``trainer.common`` (its cancellation and batchable-call seams, which do
nothing unless the runtime installed them) and ``trainer.agents`` (the networks it embeds
skills with). Never the searches, the metric registry, the runtime or the service.

May import: trainer.common, trainer.agents.
"""

from trainer.epic.cic import AblationMatcher, CICLike, CICMatchingContext, TaskMatcher
from trainer.epic.context import ABLATION_METRICS, AblationMetric, Matcher, MatchingContext
from trainer.epic.dads import DADSMatchingContext
from trainer.epic.degenerate import DegenerateReward
from trainer.epic.distance import (
    DEFAULT_MAX_PAIRS,
    RewardFn,
    batched_pearson_rho,
    canonicalize,
    epic_distance,
    pearson_distance,
    pearson_distance_batched,
    rho_to_distance,
)
from trainer.epic.kernel import MAX_KERNEL_PAIRS, CICKernelContext
from trainer.epic.sampling import (
    ANCHORS,
    OFFSETS,
    SAMPLING_KINDS,
    SAMPLING_VERSION,
    SKILL_REWARDS,
    Anchor,
    EpicSamples,
    Offsets,
    SamplingConfig,
    SamplingKind,
    SkillReward,
    make_samples,
)

__all__ = [
    "ABLATION_METRICS",
    "ANCHORS",
    "DEFAULT_MAX_PAIRS",
    "MAX_KERNEL_PAIRS",
    "OFFSETS",
    "SAMPLING_KINDS",
    "SAMPLING_VERSION",
    "SKILL_REWARDS",
    "AblationMatcher",
    "AblationMetric",
    "Anchor",
    "CICKernelContext",
    "CICLike",
    "CICMatchingContext",
    "DADSMatchingContext",
    "DegenerateReward",
    "EpicSamples",
    "Matcher",
    "MatchingContext",
    "Offsets",
    "RewardFn",
    "SamplingConfig",
    "SamplingKind",
    "SkillReward",
    "TaskMatcher",
    "batched_pearson_rho",
    "canonicalize",
    "epic_distance",
    "make_samples",
    "pearson_distance",
    "pearson_distance_batched",
    "rho_to_distance",
]
