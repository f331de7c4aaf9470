"""The pages' figures without a server: the skill atlas and a selection's path from a library's
model or stored transitions (service.ui.workspace), the workspace's views and axis labels, and
the PNGs matplotlib draws of them (service.ui.charts)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from service.ui import charts, workspace
from trainer.envs import FETCH_PUSH, FETCH_REACH, FRANKA_KITCHEN, PLANAR
from trainer.library.format import SkillLibrary, load_library

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def library(library_path: Path) -> SkillLibrary:
    return load_library(library_path)


def test_workspace_views_and_units() -> None:
    assert [(x.label, y.label) for x, y in workspace.panels(PLANAR)] == [
        ("pos.x (workspace units)", "pos.y (workspace units)")
    ]
    reach = workspace.panels(FETCH_REACH)  # 3-D: a top and a side view
    assert [(x.label, y.label) for x, y in reach] == [
        ("grip.x (m)", "grip.y (m)"),
        ("grip.x (m)", "grip.z (m)"),
    ]
    assert [a.index for a in workspace.workspace_axes(FETCH_PUSH)] == [0, 1]
    kitchen = workspace.panels(FRANKA_KITCHEN)  # the env's own views, across features
    assert [(x.label, y.label) for x, y in kitchen] == [
        ("kettle.x (m)", "kettle.y (m)"),
        ("slide (m)", "hinge.y (rad)"),
        ("light.x (workspace units)", "hinge.x (rad)"),
    ]
    assert workspace.feature_slices(FETCH_REACH) == {"grip": slice(0, 3)}


def test_atlas_from_the_model_and_from_stored_transitions(library: SkillLibrary) -> None:
    atlas = workspace.skill_atlas(library)
    k, horizon = workspace.ATLAS_SKILLS, library.env.horizon
    assert "dynamics model" in atlas.source and atlas.paths is not None
    assert atlas.paths.shape == (k, horizon + 1, 2) and torch.isfinite(atlas.paths).all()
    assert atlas.start is not None and torch.equal(atlas.paths[:, 0], atlas.start.expand(k, 2))
    low, high = library.support
    assert ((atlas.skills >= low) & (atlas.skills <= high)).all()
    assert torch.equal(atlas.skills, workspace.atlas_skills(library))  # the same every time
    png = charts.atlas_png(atlas, library.env, "atlas")
    assert png.startswith(PNG)

    no_model = dataclasses.replace(library, dynamics=None)
    stored = workspace.skill_atlas(no_model)
    assert stored.source == "stored transitions" and stored.paths is None
    assert stored.points is not None and stored.labels is not None
    assert stored.points.shape[0] == stored.labels.shape[0] <= workspace.MAX_POINTS
    assert set(stored.labels.tolist()) <= set(range(k))
    assert charts.atlas_png(stored, library.env, "atlas").startswith(PNG)


def test_path_of_a_waypoint_selection(library: SkillLibrary) -> None:
    skills = [[0.1, 0.2, 0.3, 0.4], [0.9, 0.8, 0.7, 0.6]]
    path = workspace.skill_path(library, skills, [50, 30])
    assert path.states.shape == (81, 2) and path.bounds == [(0, 50), (50, 80)]
    assert path.source == "imagined in the library's model"
    real = workspace.skill_path(dataclasses.replace(library, dynamics=None), skills, [50, 30])
    assert real.source == "rolled out in the env" and real.states.shape == (81, 2)
    targets = [(0, "pos", [80.0, 0.0]), (1, "pos", [5.0]), (1, "nope", [1.0])]
    slices = workspace.feature_slices(library.env)
    assert charts.path_png(path, library.env, targets, slices, "path").startswith(PNG)


def test_learning_curves() -> None:
    points = [
        {"step": 100, "disc_loss": 4.0, "disc_acc": 0.1, "reward_apt": 0.5, "wall_s": 3.0},
        {"step": 200, "disc_loss": 3.5, "disc_acc": 0.2, "reward_apt": 0.6, "method": "x"},
        {"step": 300, "eval_return": float("nan")},
        {"no_step": 1.0},
    ]
    series = charts.metric_series(points)
    assert series == {
        "disc_loss": [(100.0, 4.0), (200.0, 3.5)],
        "disc_acc": [(100.0, 0.1), (200.0, 0.2)],
        "reward_apt": [(100.0, 0.5), (200.0, 0.6)],
    }
    assert charts.curves_png(series, "pretraining").startswith(PNG)
    assert charts.curves_png({}, "nothing yet").startswith(PNG)  # a placeholder


def test_a_job_page_names_every_version_a_sweep_registered() -> None:
    from service.ui.jobs import registered_versions

    assert registered_versions({"library": "a", "version": 2}) == [("a", 2)]
    sweep = {"members": [{"library": "a", "version": 3}, {"library": "a", "version": 4}, {}]}
    assert registered_versions(sweep) == [("a", 3), ("a", 4)]
    assert registered_versions({"library": "a"}) == [] and registered_versions(None) == []
