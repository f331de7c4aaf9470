"""The registry of matching metrics: what it declares is what scores, searches and costs."""

from __future__ import annotations

import math

import pytest
import torch

from trainer.epic import ABLATION_METRICS as EPIC_ABLATIONS
from trainer.library.format import SkillLibrary
from trainer.library.sampling import sampling_config
from trainer.runtime.cost import estimate_selection
from trainer.selection.matching import Matching, select_for_task
from trainer.selection.methods import METHODS, get_method
from trainer.selection.metrics import (
    ABLATION_METRICS,
    DIFFERENTIABLE_METRICS,
    METRIC_REGISTRY,
    METRICS,
    MODEL_METRICS,
    get_metric,
)
from trainer.spec import compile_task

GOAL = {"goal": {"feature": "pos", "target": [60.0, -40.0]}}


@pytest.fixture(scope="module")
def matching(tiny_library_path) -> Matching:  # noqa: ANN001
    from trainer.library.format import load_library

    lib = load_library(tiny_library_path)
    return Matching.build(lib, sampling_config(lib, {"n_pearson": 64, "n_canonical": 8}))


def _reward(lib: SkillLibrary):  # noqa: ANN202
    return compile_task(GOAL, lib.env.matching_schema).segments[0].reward


@pytest.mark.parametrize("name", METRICS)
def test_every_metric_scores_candidates_by_name(matching: Matching, name: str) -> None:
    z = torch.rand(16, matching.library.skill_dim, generator=torch.Generator().manual_seed(1))
    losses = matching.loss_fn(_reward(matching.library), name)(z)
    assert losses.shape == (16,)
    finite = torch.isfinite(losses)
    assert int(finite.sum()) >= 1  # epic+imagined leaves all but its shortlist at +inf
    if name != "epic+imagined":
        assert bool(finite.all())
    sel = select_for_task(
        matching,
        compile_task(GOAL, matching.library.env.matching_schema),
        "random",
        metric=name,
        n_candidates=32,
    )
    assert sel.metric == name and math.isfinite(sel.segments[0].loss)


def test_the_derived_lists_follow_the_entries() -> None:
    assert METRICS[0] == "epic" and len(set(METRICS)) == len(METRICS)
    assert ABLATION_METRICS == EPIC_ABLATIONS  # the ablations the EPIC math computes
    assert tuple(m for m in METRICS if METRIC_REGISTRY[m].needs_model) == MODEL_METRICS
    assert get_method("gd").metrics == DIFFERENTIABLE_METRICS
    assert not set(MODEL_METRICS) & set(DIFFERENTIABLE_METRICS)
    for method in METHODS.values():
        assert set(method.metrics) <= set(METRICS)
    assert (
        get_metric("epic+imagined").pictured == "imagined" and get_metric("epic").pictured == "epic"
    )
    with pytest.raises(ValueError, match="unknown metric 'vibes'; valid: epic, "):
        get_metric("vibes")


def test_the_cost_model_reads_each_metrics_cost_terms(matching: Matching) -> None:
    lib = matching.library

    def parts(metric: str) -> dict[str, float]:
        method = get_method("cem")
        est = estimate_selection(
            lib,
            method="cem",
            metric=metric,
            budget=method.defaults_for(metric),
            segments=[(8, None)],
            variant=None,
            n_pearson=64,
            n_canonical=8,
            context_cached=True,
        )
        return dict(est.parts)

    assert "imagined rollouts" not in parts("epic") and parts("epic")["epic candidates"] > 0
    assert "epic candidates" not in parts("imagined") and parts("imagined")["imagined rollouts"] > 0
    both = parts("epic+imagined")
    assert both["epic candidates"] > 0
    # A shortlist of an eighth of the candidates is imagined (plus the pick's own view).
    assert both["imagined rollouts"] < parts("imagined")["imagined rollouts"]
