"""The imagined metric through matching, selection and the evaluation harness."""

from __future__ import annotations

import pytest
import torch

from trainer.evaluate import evaluate_task
from trainer.imagined_metric import MissingModelData, library_model
from trainer.library import SkillLibrary, load_library
from trainer.matching import Matching, sampling_config, segment_loss_fn, select_for_task
from trainer.spec import compile_task

from .conftest import TINY_EVAL

GOAL = {"goal": {"feature": "pos", "target": [60.0, -40.0]}}


def _task(lib: SkillLibrary, raw: dict = GOAL):  # noqa: ANN202
    return compile_task(raw, lib.env.matching_schema)


def test_imagined_selection_picks_the_best_imagined_candidate(tiny_library: SkillLibrary) -> None:
    m = Matching.build(
        tiny_library, sampling_config(tiny_library, {"n_pearson": 64, "n_canonical": 8})
    )
    task = _task(tiny_library)
    sel = select_for_task(m, task, "random", metric="imagined", n_candidates=64)
    assert sel.metric == "imagined" and sel.env_samples == 0
    loss = m.loss_fn(task.segments[0].reward, "imagined")
    # The 64 candidates select_random drew (seed 0): the pick is their best by imagined return.
    cands = torch.rand(64, tiny_library.skill_dim, generator=torch.Generator().manual_seed(0))
    losses = loss(cands)
    assert sel.segments[0].skill == cands[int(losses.argmin())].tolist()
    assert sel.segments[0].loss == pytest.approx(float(losses.min()))
    assert float(losses.max()) > float(losses.min())  # the model tells the candidates apart
    with pytest.raises(ValueError, match="cannot score metric 'imagined'"):
        select_for_task(m, task, "gd", metric="imagined")


def test_imagined_waypoints_chain_through_the_model(tiny_library: SkillLibrary) -> None:
    m = Matching.build(
        tiny_library, sampling_config(tiny_library, {"n_pearson": 64, "n_canonical": 8})
    )
    raw = {
        "waypoints": [
            {"goal": {"feature": "pos", "target": [40, 0]}, "steps": 30},
            {"goal": {"feature": "pos", "target": [40, 40]}, "steps": 30},
        ]
    }
    task = _task(tiny_library, raw)
    sel = select_for_task(m, task, "random", metric="imagined", n_candidates=32)
    skills = [r.skill for r in sel.segments]
    second = segment_loss_fn(m, task, 1, skills, "imagined")
    fresh = m.loss_fn(task.segments[1].reward, "imagined", 30)  # from the reset state instead
    z = torch.tensor([skills[1]])
    assert sel.env_samples == 0 and float(second(z)[0]) == pytest.approx(sel.segments[1].loss)
    assert float(second(z)[0]) != pytest.approx(float(fresh(z)[0]))


def test_the_harness_scores_the_imagined_metric(tiny_library: SkillLibrary) -> None:
    res = evaluate_task(
        tiny_library,
        _task(tiny_library),
        ["imagined", "irm_cem"],
        seeds=1,
        sampling={"n_pearson": 64, "n_canonical": 8},
        budget=TINY_EVAL,
    )
    assert res["methods"]["imagined"]["env_steps"] == 0
    assert -1.0 <= res["spearman_imagined"] <= 1.0


def test_a_library_without_a_model_says_what_is_missing() -> None:
    from trainer.assets import default_library_path

    old = load_library(default_library_path("planar"))
    with pytest.raises(MissingModelData, match="format 1.*pretrain it again"):
        library_model(old)
    m = Matching.build(old, sampling_config(old, {"n_pearson": 64, "n_canonical": 8}))
    with pytest.raises(MissingModelData):
        select_for_task(m, _task(old), "cem", metric="imagined")
