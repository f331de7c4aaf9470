"""Which metric a library serves by default, and why.

At pretraining time a library's manifest records a ``selection`` entry: the metric recommended
for its env family and algorithm (chosen on dev goals, docs/benchmarks.md), its model's error and
the error above which the recommendation is not trusted. ``resolve_metric`` turns a request's
metric (or none) into the metric used, with the reason, so a response can say which it was.

The model error is the fraction of the variance of the one-step change of the features task
rewards see (the discriminator's) that the model does not explain on held-out transitions,
1 - R^2: 0 is a perfect model, 1 predicts the mean change. (Pooled over every observation
dimension instead, Fetch Push's velocities would hide a block model that serves its tasks well.)
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Any

from trainer.selection.metrics import EPIC, IMAGINED

# Above this model error the imagined return is not trusted and the default falls back to EPIC.
# The shipped models are far below it (planar 0.01, docs/benchmarks.md); a model that misses a
# third of the change of state would move skills to the wrong place within a few steps.
MAX_MODEL_ERROR = 0.3

# The recommended metric per (env, algo), measured on each family's dev goals only
# (docs/decisions.md, D38). Anything not listed recommends the paper's EPIC.
RECOMMENDED: Mapping[tuple[str, str], str] = {
    ("planar", "cic"): IMAGINED,
    ("fetch_reach", "cic"): IMAGINED,
    ("fetch_push", "cic"): IMAGINED,
    ("fetch_reach", "dads"): IMAGINED,
    ("planar", "dads"): IMAGINED,
}


def model_error(r2: float) -> float:
    return max(0.0, 1.0 - r2)


def selection_entry(env: str, algo: str, r2: float | None) -> dict[str, Any]:
    """The manifest's ``selection`` entry; ``r2`` is the model's held-out R^2 (None: no model)."""
    metric = RECOMMENDED.get((env, algo), EPIC) if r2 is not None else EPIC
    return {
        "recommended_metric": metric,
        "model_error": None if r2 is None else round(model_error(r2), 6),
        "max_model_error": MAX_MODEL_ERROR,
    }


@dataclass(frozen=True)
class MetricChoice:
    metric: str
    source: str  # "request", "library" (its recommendation) or "fallback"
    note: str

    def to_dict(self) -> dict[str, str]:
        return {"metric": self.metric, "metric_source": self.source, "metric_note": self.note}


def resolve_metric(
    manifest: Mapping[str, Any],
    requested: str | None = None,
    method_metrics: Collection[str] | None = None,
) -> MetricChoice:
    """The metric a selection uses: the request's, else the library's recommendation, else EPIC
    where the library recommends none, its model's error is above the recorded threshold, or
    the search method cannot score the recommended metric (``method_metrics``)."""
    if requested is not None:
        return MetricChoice(requested, "request", f"metric {requested!r} was requested")
    entry = manifest.get("selection")
    if not isinstance(entry, Mapping) or entry.get("recommended_metric") in (None, EPIC):
        why = "recommends 'epic'" if isinstance(entry, Mapping) else "records no recommendation"
        return MetricChoice(EPIC, "library", f"the library {why}")
    metric = str(entry["recommended_metric"])
    if method_metrics is not None and metric not in method_metrics:
        return MetricChoice(
            EPIC,
            "fallback",
            f"the library recommends {metric!r}, which this search method cannot score: "
            "using 'epic'",
        )
    err, limit = entry.get("model_error"), entry.get("max_model_error", MAX_MODEL_ERROR)
    if err is None or float(err) > float(limit):
        shown = "unknown" if err is None else f"{float(err):.3g}"
        return MetricChoice(
            EPIC,
            "fallback",
            f"the library recommends {metric!r} but its model error {shown} is above the "
            f"threshold {float(limit):.3g}: using 'epic'",
        )
    return MetricChoice(
        metric,
        "library",
        f"the library recommends {metric!r} (model error {float(err):.3g} <= {float(limit):.3g})",
    )
