"""The registry of matching metrics: what a candidate skill is scored by, the one place that
names them.

Each entry says which function builds its loss, whether it needs the library's model (a 409
where there is none, the model budget, and the rollout's steps matter), whether gradient
descent can descend it, what one search with it computes (for the cost model,
``trainer.runtime.cost``) and what its loss-landscape picture shows. The methods' metric lists,
the request schemas, the library checks, the loss cache keys and the CLI derive from
``METRICS``. To add a metric: write its loss factory (``LossRequest, **options -> LossFn``,
like those in ``trainer.selection.epic_metric``) and add one ``SelectionMetric`` here.

Like the method registry, this imports no torch: factories are named by dotted path and
imported on first use.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch

    from trainer.common.losses import LossFn
    from trainer.selection.view import MatchingView

EPIC = "epic"
IMAGINED = "imagined"
EPIC_IMAGINED = "epic+imagined"
IMAGINED_MIN = "imagined_min"
# The share of each batch EPIC shortlists for epic+imagined's imagined re-ranking.
SHORTLIST_FRACTION = 0.125
DEFAULT_METRIC = EPIC

LossFactory = Callable[..., "LossFn"]  # (LossRequest, **options) -> LossFn


@dataclass(frozen=True)
class SelectionMetric:
    name: str
    loss_path: str  # "module:function", imported on first use
    summary: str
    needs_model: bool = False
    differentiable: bool = True  # gd back-propagates through it
    options: Mapping[str, Any] = field(default_factory=dict)  # keywords of its loss factory
    # Cost terms: the share of a search's candidates EPIC scores, and the share rolled out in
    # the library's model (plus the pick's own view).
    epic_share: float = 1.0
    imagined_share: float = 0.0
    # The metric whose loss a landscape picture of a selection by this one shows (None: itself).
    landscape_as: str | None = None

    @property
    def factory(self) -> LossFactory:
        module, _, attr = self.loss_path.partition(":")
        fn: LossFactory = getattr(importlib.import_module(module), attr)
        return fn

    def loss(
        self, matching: MatchingView, reward: Any, steps: int, start: torch.Tensor | None
    ) -> LossFn:
        """Its loss of candidate skills for ``reward`` on ``matching``'s context."""
        from trainer.selection.view import LossRequest  # lazy: the registry imports no torch

        return self.factory(LossRequest(matching, reward, steps, start), **self.options)

    @property
    def pictured(self) -> str:
        return self.landscape_as or self.name


_EPIC_LOSS = "trainer.selection.epic_metric:epic_loss"
_ABLATION_LOSS = "trainer.selection.epic_metric:ablation_loss"

_REGISTERED: tuple[SelectionMetric, ...] = (
    SelectionMetric(EPIC, _EPIC_LOSS, "the paper's EPIC distance to the task reward"),
    # EPIC's ablations: direct L1/L2 on the Pearson pairs, with or without a fitted scale.
    SelectionMetric("l1", _ABLATION_LOSS, "L1 distance (ablation)", options={"kind": "l1"}),
    SelectionMetric("l2", _ABLATION_LOSS, "L2 distance (ablation)", options={"kind": "l2"}),
    SelectionMetric(
        "l1_scale",
        _ABLATION_LOSS,
        "L1 after a fitted scale (ablation)",
        options={"kind": "l1_scale"},
    ),
    SelectionMetric(
        "l2_scale",
        _ABLATION_LOSS,
        "L2 after a fitted scale (ablation)",
        options={"kind": "l2_scale"},
    ),
    SelectionMetric(
        IMAGINED,
        "trainer.selection.imagined_metric:imagined_metric_loss",
        "minus the return the skill earns inside the library's model (members' mean)",
        needs_model=True,
        differentiable=False,
        epic_share=0.0,
        imagined_share=1.0,
    ),
    SelectionMetric(
        EPIC_IMAGINED,
        "trainer.selection.imagined_metric:shortlist_metric_loss",
        "EPIC's best candidates of each batch re-ranked by the imagined return",
        needs_model=True,
        differentiable=False,
        options={"fraction": SHORTLIST_FRACTION},
        imagined_share=SHORTLIST_FRACTION,
        landscape_as=IMAGINED,  # +inf off the shortlist: the picture is the imagined return
    ),
    SelectionMetric(
        IMAGINED_MIN,
        "trainer.selection.imagined_metric:imagined_metric_loss",
        "minus the imagined return in the ensemble's least favourable member",
        needs_model=True,
        differentiable=False,
        options={"worst_member": True},
        epic_share=0.0,
        imagined_share=1.0,
    ),
)

METRIC_REGISTRY: dict[str, SelectionMetric] = {m.name: m for m in _REGISTERED}
METRICS: tuple[str, ...] = tuple(METRIC_REGISTRY)
ABLATION_METRICS: tuple[str, ...] = tuple(
    m.name for m in _REGISTERED if m.loss_path == _ABLATION_LOSS
)
MODEL_METRICS: tuple[str, ...] = tuple(m.name for m in _REGISTERED if m.needs_model)
DIFFERENTIABLE_METRICS: tuple[str, ...] = tuple(m.name for m in _REGISTERED if m.differentiable)


def get_metric(name: str) -> SelectionMetric:
    try:
        return METRIC_REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown metric {name!r}; valid: {', '.join(METRICS)}") from None


def needs_model(name: str) -> bool:
    """Whether metric ``name`` needs the library's model (False for a name not registered)."""
    entry = METRIC_REGISTRY.get(name)
    return entry is not None and entry.needs_model
