"""The imagined metric through matching, selection and the evaluation harness."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from trainer.evaluation.harness import evaluate_task
from trainer.library.format import SkillLibrary, load_library
from trainer.library.sampling import sampling_config
from trainer.selection.imagined_metric import MissingModelData, imagination
from trainer.selection.matching import Matching, segment_loss_fn, select_for_task
from trainer.spec import compile_task

from .conftest import TINY_EVAL

GOAL = {"goal": {"feature": "pos", "target": [60.0, -40.0]}}


def _task(lib: SkillLibrary, raw: dict = GOAL):  # noqa: ANN202
    return compile_task(raw, lib.env.matching_schema)


def _matching(lib: SkillLibrary) -> Matching:
    return Matching.build(lib, sampling_config(lib, {"n_pearson": 64, "n_canonical": 8}))


def test_imagined_selection_picks_the_best_imagined_candidate(tiny_library: SkillLibrary) -> None:
    m = _matching(tiny_library)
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
    m = _matching(tiny_library)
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


def test_a_library_without_a_model_says_what_is_missing(old_library_path: Path) -> None:
    old = load_library(old_library_path)
    assert not old.has_model
    with pytest.raises(MissingModelData, match="format 1.*pretrain it again.*fit-dynamics"):
        imagination(old)
    m = Matching.build(old, sampling_config(old, {"n_pearson": 64, "n_canonical": 8}))
    for metric in ("imagined", "epic+imagined"):
        with pytest.raises(MissingModelData):
            select_for_task(m, _task(old), "cem", metric=metric)
    # EPIC still serves it, and its selection reports no imagined view.
    sel = select_for_task(m, _task(old), "random", n_candidates=16).to_dict()
    assert sel["metric"] == "epic" and sel["imagined_return"] is None


def test_the_shortlist_metric_reranks_epic_s_best_by_imagined_return(
    tiny_library: SkillLibrary,
) -> None:
    m = _matching(tiny_library)
    task = _task(tiny_library)
    reward = task.segments[0].reward
    sel = select_for_task(m, task, "random", metric="epic+imagined", n_candidates=64)
    cands = torch.rand(64, tiny_library.skill_dim, generator=torch.Generator().manual_seed(0))
    epic = m.loss_fn(reward, "epic")(cands)
    imagined = m.loss_fn(reward, "imagined")(cands)
    short = torch.topk(epic, 8, largest=False).indices  # 1/8 of the batch
    best = short[int(imagined[short].argmin())]
    assert sel.segments[0].skill == cands[best].tolist()
    assert sel.segments[0].loss == pytest.approx(float(imagined[best]))
    # Off the shortlist nothing is imagined: +inf, so no search keeps it.
    losses = m.loss_fn(reward, "epic+imagined")(cands)
    assert int(torch.isfinite(losses).sum()) == 8
    view = sel.to_dict()
    assert view["imagined_return"] == pytest.approx(-float(imagined[best]), rel=1e-5)
    assert view["epic_loss"] == pytest.approx(float(epic[best]), rel=1e-5)


def test_every_selection_reports_both_views_and_the_ensemble_spread(
    tiny_library: SkillLibrary,
) -> None:
    m = _matching(tiny_library)
    task = _task(tiny_library)
    out = select_for_task(m, task, "random", metric="epic", n_candidates=16).to_dict()
    z = torch.tensor([out["skill"]])
    got = imagination(tiny_library).returns(task.segments[0].reward, tiny_library.env.horizon, z)
    assert out["imagined_return"] == pytest.approx(float(got.mean[0]))
    assert out["imagined_std"] == pytest.approx(float(got.std[0]))
    assert out["imagined_std"] > 0  # five members disagree somewhat on a tiny run


def test_dads_libraries_imagine_with_their_own_skill_dynamics(tiny_dads_library_path: Path) -> None:
    lib = load_library(tiny_dads_library_path)
    assert lib.has_model and lib.dynamics is None  # no separate model is needed
    assert lib.manifest["selection"]["model_error"] is not None
    m = Matching.build(lib, sampling_config(lib, {"n_pearson": 32, "n_canonical": 8}))
    task = _task(lib)
    sel = select_for_task(m, task, "random", metric="imagined", n_candidates=32)
    cands = torch.rand(32, lib.skill_dim, generator=torch.Generator().manual_seed(0))
    losses = m.loss_fn(task.segments[0].reward, "imagined")(cands)
    assert sel.segments[0].skill == cands[int(losses.argmin())].tolist()
    assert float(losses.max()) > float(losses.min())
    out = sel.to_dict()
    assert out["env_samples"] == 0 and out["imagined_std"] is None  # one model: no spread


def test_the_worst_member_metric_ranks_by_the_least_favourable_member(
    tiny_library: SkillLibrary,
) -> None:
    m = _matching(tiny_library)
    task = _task(tiny_library)
    reward, horizon = task.segments[0].reward, tiny_library.env.horizon
    cands = torch.rand(64, tiny_library.skill_dim, generator=torch.Generator().manual_seed(0))
    members = imagination(tiny_library).returns(reward, horizon, cands).per_member  # (E, K)
    worst = m.loss_fn(reward, "imagined_min")(cands)
    assert torch.allclose(worst, -members.min(dim=0).values)
    mean = m.loss_fn(reward, "imagined")(cands)
    assert bool((worst >= mean - 1e-9).all()) and bool((worst > mean + 1e-6).any())
    sel = select_for_task(m, task, "random", metric="imagined_min", n_candidates=64)
    assert sel.metric == "imagined_min" and sel.env_samples == 0
    assert sel.segments[0].skill == cands[int(worst.argmin())].tolist()
