"""A library artifact that selection can serve: the library checks, then what every /select
reads of its manifest besides the networks (its recommended metric), read once here.

``trainer.library.check`` checks the artifact itself and knows no metric; this adds the checks
that need the metric registry, so the library package never imports selection.
"""

from __future__ import annotations

import os

from trainer.library.check import CheckedLibrary, check_library
from trainer.library.files import ArtifactInvalid
from trainer.library.format import MANIFEST
from trainer.selection.default_metric import resolve_metric
from trainer.selection.metrics import METRICS


def check_servable(path: str | os.PathLike[str]) -> CheckedLibrary:
    """``check_library``, and the manifest's selection entry (``ArtifactInvalid`` naming it)."""
    checked = check_library(path)
    entry = checked.manifest.get("selection")
    metric = entry.get("recommended_metric") if isinstance(entry, dict) else None
    if metric not in (None, *METRICS):
        raise ArtifactInvalid(
            MANIFEST, f"unknown metric {metric!r}", "selection.recommended_metric"
        )
    try:
        resolve_metric(checked.manifest)
    except (TypeError, ValueError) as e:
        raise ArtifactInvalid(MANIFEST, f"cannot be read ({e})", "selection") from None
    return checked
