from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from trainer.library.format import (
    DISCRIMINATOR,
    DYNAMICS,
    MANIFEST,
    POLICY,
    REPLAY,
    TRANSITIONS,
    LibraryError,
    LibraryIntegrityError,
    load_library,
    verify_library,
    write_library,
)


def test_roundtrip_preserves_networks_and_manifest(tiny_library_path: Path) -> None:
    lib = load_library(tiny_library_path)
    m = lib.manifest
    assert m["env"] == "planar" and m["algo"] == "cic" and m["skill_dim"] == lib.skill_dim
    assert set(m["files"]) == {POLICY, DISCRIMINATOR, REPLAY, TRANSITIONS, DYNAMICS}
    # the pretraining sample for Relabel: (z, s, s') rows in discriminator space
    n = lib.replay["z"].shape[0]
    assert n > 0 and lib.replay["s"].shape == lib.replay["s_next"].shape == (n, 2)
    assert m["matching"]["kind"] in {"local", "workspace"}
    assert "torch" in m["package_versions"]
    # a second load gives the same networks
    again = load_library(tiny_library_path)
    z = torch.rand(5, lib.skill_dim)
    s = torch.rand(5, 2) * 200 - 100
    assert torch.equal(lib.actor(s, z), again.actor(s, z))
    assert torch.equal(
        lib.discriminator.reward(s, s + 1, z), again.discriminator.reward(s, s + 1, z)
    )


def test_digest_is_sha256_of_manifest(tiny_library_path: Path) -> None:
    import hashlib

    lib = load_library(tiny_library_path)
    assert lib.digest == hashlib.sha256((tiny_library_path / MANIFEST).read_bytes()).hexdigest()


@pytest.mark.parametrize("victim", [POLICY, DISCRIMINATOR])
def test_flipped_byte_is_detected(tiny_library_path: Path, tmp_path: Path, victim: str) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(tiny_library_path, copy)
    data = bytearray((copy / victim).read_bytes())
    data[len(data) // 2] ^= 0xFF
    (copy / victim).write_bytes(bytes(data))
    with pytest.raises(LibraryIntegrityError, match=victim):
        load_library(copy)


def test_missing_file_and_bad_manifest(tiny_library_path: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(tiny_library_path, copy)
    (copy / POLICY).unlink()
    with pytest.raises(LibraryIntegrityError, match="missing"):
        verify_library(copy)
    (copy / MANIFEST).write_text("{not json")
    with pytest.raises(LibraryError, match="not valid JSON"):
        verify_library(copy)
    with pytest.raises(LibraryError, match="not a skill library"):
        verify_library(tmp_path / "nowhere")


def test_manifest_cannot_point_outside_the_directory(
    tiny_library_path: Path, tmp_path: Path
) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(tiny_library_path, copy)
    m = json.loads((copy / MANIFEST).read_text())
    m["files"]["../../etc/passwd"] = "0" * 64
    (copy / MANIFEST).write_text(json.dumps(m))
    with pytest.raises(LibraryError, match="invalid file"):
        verify_library(copy)


def test_writes_are_atomic_and_versions_immutable(tiny_library_path: Path, tmp_path: Path) -> None:
    lib = load_library(tiny_library_path)
    kwargs = dict(
        env=lib.env,
        actor=lib.actor,
        discriminator=lib.discriminator,
        algo="cic",
        hyperparameters={},
        matching={"kind": "workspace"},
        seed=0,
    )
    out = write_library(tmp_path / "v", **kwargs)  # type: ignore[arg-type]
    with pytest.raises(LibraryError, match="immutable"):
        write_library(out, **kwargs)  # type: ignore[arg-type]

    class Boom(RuntimeError):
        pass

    def explode(*a: object, **k: object) -> None:
        raise Boom

    import trainer.library.format as library_mod

    orig = library_mod.json.dump
    library_mod.json.dump = explode  # type: ignore[assignment]
    try:
        with pytest.raises(Boom):
            write_library(tmp_path / "half", **kwargs)  # type: ignore[arg-type]
    finally:
        library_mod.json.dump = orig
    assert not (tmp_path / "half").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_weights_are_safetensors_not_pickle(tiny_library_path: Path) -> None:
    for name in (POLICY, DISCRIMINATOR):
        head = (tiny_library_path / name).read_bytes()[:2]
        assert head != b"\x80\x04" and head[:1] != b"P"  # neither a pickle nor a zip (torch.save)


def test_pretraining_keeps_model_data_and_fits_a_dynamics_model(tiny_library) -> None:  # noqa: ANN001
    from trainer.library.format import FORMAT_VERSION
    from trainer.models.dynamics import DynamicsEnsemble
    from trainer.pretrain.loop import PretrainConfig

    lib, m = tiny_library, tiny_library.manifest
    assert m["format_version"] == FORMAT_VERSION == 2 and {TRANSITIONS, DYNAMICS} <= set(m["files"])
    t = lib.transitions
    n = min(PretrainConfig().model_transitions, m["training"]["env_steps"])
    assert t["obs"].shape == (n, lib.env.obs_dim) and t["action"].shape == (n, lib.env.action_dim)
    assert t["skill"].shape == (n, lib.skill_dim) and set(t["first"].unique().tolist()) <= {
        0.0,
        1.0,
    }
    assert torch.equal(t["reset_obs"], torch.zeros_like(t["reset_obs"]))  # planar resets at 0
    assert isinstance(lib.dynamics, DynamicsEnsemble)
    held = m["dynamics"]["held_out"]
    assert held["n_train"] + held["n_holdout"] == n and 0.0 < held["one_step_rmse"] < 20.0
    assert m["dynamics"]["config"]["steps"] == m["hyperparameters"]["dynamics_steps"]


def test_format_1_libraries_still_load_without_model_data(old_library_path: Path) -> None:
    from trainer.library.format import load_library

    lib = load_library(old_library_path)
    assert lib.manifest["format_version"] == 1 and lib.transitions == {} and lib.dynamics is None
    assert not lib.has_model and lib.replay  # it still serves EPIC and Relabel


def test_the_shipped_planar_library_carries_a_trusted_model() -> None:
    from trainer.assets import default_library_path
    from trainer.library.format import load_library
    from trainer.selection.default_metric import resolve_metric

    lib = load_library(default_library_path("planar"))
    assert lib.manifest["format_version"] == 2 and lib.has_model
    assert resolve_metric(lib.manifest).to_dict()["metric_source"] == "library"
    assert resolve_metric(lib.manifest).metric == lib.manifest["selection"]["recommended_metric"]
