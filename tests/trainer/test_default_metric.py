"""Which metric a library serves by default (trainer.selection.default_metric)."""

from __future__ import annotations

from pathlib import Path

import pytest

from trainer.library.format import load_library
from trainer.selection.default_metric import MAX_MODEL_ERROR, resolve_metric, selection_entry
from trainer.selection.methods import get_method


def _manifest(metric: str, error: float | None, limit: float = MAX_MODEL_ERROR) -> dict:
    return {
        "selection": {"recommended_metric": metric, "model_error": error, "max_model_error": limit}
    }


def test_the_request_wins_whatever_the_library_recommends() -> None:
    got = resolve_metric(_manifest("imagined", 0.01), "epic")
    assert (got.metric, got.source) == ("epic", "request")


def test_a_trusted_model_serves_the_recommendation() -> None:
    got = resolve_metric(_manifest("imagined", 0.01))
    assert (got.metric, got.source) == ("imagined", "library")
    assert "0.01" in got.note


@pytest.mark.parametrize("error", [0.5, None])
def test_an_untrusted_model_falls_back_to_epic_and_says_why(error: float | None) -> None:
    got = resolve_metric(_manifest("imagined", error, limit=0.3))
    assert (got.metric, got.source) == ("epic", "fallback")
    assert "threshold 0.3" in got.note


def test_libraries_without_a_recommendation_serve_epic() -> None:
    for manifest in ({}, _manifest("epic", None), {"selection": "garbage"}):
        got = resolve_metric(manifest)
        assert (got.metric, got.source) == ("epic", "library")


def test_a_method_that_cannot_score_the_recommendation_gets_epic() -> None:
    got = resolve_metric(_manifest("imagined", 0.01), None, get_method("gd").metrics)
    assert (got.metric, got.source) == ("epic", "fallback")
    assert "cannot score" in got.note


def test_the_recommendation_needs_a_model() -> None:
    assert selection_entry("planar", "cic", None)["recommended_metric"] == "epic"
    entry = selection_entry("planar", "cic", 0.99)
    assert entry["recommended_metric"] == "imagined"
    assert entry["model_error"] == pytest.approx(0.01)
    assert selection_entry("some_env", "cic", 0.99)["recommended_metric"] == "epic"


def test_pretraining_records_the_recommendation(
    tiny_library_path: Path, old_library_path: Path
) -> None:
    lib = load_library(tiny_library_path)
    held_out = lib.manifest["dynamics"]["held_out"]
    assert held_out["feature_r2"] == pytest.approx(held_out["r2"])  # planar: features = obs
    assert lib.manifest["selection"] == selection_entry("planar", "cic", held_out["feature_r2"])
    assert resolve_metric(load_library(old_library_path).manifest).metric == "epic"
