"""Fitting a new dynamics model for an existing library: a new version, its parent named."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from trainer import cli
from trainer.library.format import DYNAMICS, TRANSITIONS, LibraryError, load_library
from trainer.pipelines.fit_model import (
    FIT,
    TRANSITIONS_MISSING,
    CannotFitModel,
    check_fittable,
    fit_library_model,
)
from trainer.selection.default_metric import selection_entry

STEPS = 40  # per member: the fit takes well under a second


def test_the_new_version_has_a_new_model_and_everything_else_of_its_parent(
    tiny_library_path: Path, tmp_path: Path
) -> None:
    parent = load_library(tiny_library_path)
    seen: list[tuple[int, int]] = []

    def progress(step: int, total: int) -> bool:
        seen.append((step, total))
        return True

    path, report = fit_library_model(
        tiny_library_path, tmp_path / "v2", steps=STEPS, seed=7, progress=progress
    )
    new = load_library(path)  # verifies every checksum
    m, pm = new.manifest, parent.manifest
    assert new.has_model and new.dynamics is not None and new.digest != parent.digest
    assert m["parent"] == {"digest": parent.digest, "fit": FIT, "created_at": pm["created_at"]}
    assert m["dynamics"]["config"]["steps"] == STEPS and m["dynamics"]["config"]["seed"] == 7
    assert m["dynamics"]["held_out"] == report.to_dict()
    assert m["selection"] == selection_entry("planar", "cic", report.task_r2)
    assert m["networks"] == {**pm["networks"], "dynamics": m["networks"]["dynamics"]}
    changed = {"files", "dynamics", "selection", "networks", "created_at", "parent"}
    assert {k: v for k, v in m.items() if k not in changed} == {
        k: v for k, v in pm.items() if k not in changed
    }
    # the same files; every tensor but the model's identical to the parent's
    assert set(m["files"]) == set(pm["files"]) and TRANSITIONS in m["files"]
    for name in pm["files"]:
        old, fresh = load_file(str(tiny_library_path / name)), load_file(str(path / name))
        assert set(old) == set(fresh)
        same = all(torch.equal(old[k], fresh[k]) for k in old)
        assert same == (name != DYNAMICS), name
    total = new.dynamics.members * STEPS
    assert seen[-1] == (total, total) and [s for s, _ in seen] == sorted({s for s, _ in seen})
    # seeded: the same fit again is the same model
    again, _ = fit_library_model(tiny_library_path, tmp_path / "v2-again", steps=STEPS, seed=7)
    a, b = load_file(str(path / DYNAMICS)), load_file(str(again / DYNAMICS))
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_stopped_fit_writes_nothing(tiny_library_path: Path, tmp_path: Path) -> None:
    with pytest.raises(InterruptedError):
        fit_library_model(
            tiny_library_path, tmp_path / "out", steps=STEPS, progress=lambda s, t: False
        )
    assert list(tmp_path.iterdir()) == []


def test_format_1_libraries_are_refused(old_library_path: Path, tmp_path: Path) -> None:
    with pytest.raises(CannotFitModel, match="format 1 .*pretrain it again") as old:
        fit_library_model(old_library_path, tmp_path / "b")
    assert old.value.code == TRANSITIONS_MISSING and isinstance(old.value, ValueError)
    assert list(tmp_path.iterdir()) == []


def test_a_dads_library_gets_an_ensemble_beside_its_skill_dynamics(
    tiny_dads_library_path: Path, tmp_path: Path
) -> None:
    from trainer.selection.imagined_metric import imagination

    before = load_library(tiny_dads_library_path)
    assert before.dynamics is None and imagination(before).by_skill_dynamics
    path, report = fit_library_model(tiny_dads_library_path, tmp_path / "dads", steps=STEPS)
    after = load_library(path)
    assert after.dynamics is not None and not imagination(after).by_skill_dynamics
    assert after.manifest["parent"]["digest"] == before.digest
    assert after.manifest["selection"]["model_error"] == pytest.approx(1 - report.task_r2, abs=1e-6)


def test_a_format_2_library_without_transitions_is_refused() -> None:
    manifest = {"format_version": 2, "algo": "cic", "files": {"policy.safetensors": "0" * 64}}
    with pytest.raises(CannotFitModel, match="model_transitions > 0") as e:
        check_fittable(manifest, "lib@2")
    assert e.value.code == TRANSITIONS_MISSING and "lib@2" in e.value.message


def test_refuses_an_existing_output_and_no_steps(tiny_library_path: Path, tmp_path: Path) -> None:
    (tmp_path / "taken").mkdir()
    with pytest.raises(LibraryError, match="already exists"):
        fit_library_model(tiny_library_path, tmp_path / "taken", steps=STEPS)
    with pytest.raises(ValueError, match="steps"):
        fit_library_model(tiny_library_path, tmp_path / "none", steps=0)


def test_cli_fit_dynamics(
    tiny_library_path: Path,
    old_library_path: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "v2"
    argv = ["fit-dynamics", str(tiny_library_path), "--out", str(out), "--steps", str(STEPS)]
    assert cli.main([*argv, "--seed", "3", "--no-progress"]) == 0
    line = json.loads(capsys.readouterr().out)
    lib = load_library(out)
    assert line["path"] == str(out) and line["digest"] == lib.digest
    assert line["parent"]["digest"] == load_library(tiny_library_path).digest
    assert line["dynamics"] == lib.manifest["dynamics"] and lib.has_model
    assert set(line["dynamics"]["held_out"]) >= {"one_step_rmse", "r2", "n_holdout"}
    with pytest.raises(SystemExit, match="fit-dynamics: .*stores no transitions"):
        cli.main(["fit-dynamics", str(old_library_path), "--out", str(tmp_path / "x")])
