"""Matching contexts stored on disk (trainer.runtime.context_store): what is loaded scores exactly
like what was built, and a file that is stale, corrupted or for something else is rebuilt."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from trainer.epic import SamplingConfig
from trainer.library.format import SkillLibrary, load_library
from trainer.library.sampling import merge_sampling
from trainer.runtime.context_store import context_path, load_context, load_or_build, save_context
from trainer.selection.matching import Matching
from trainer.spec import compile_task

GOAL = {"goal": {"feature": "pos", "target": [30.0, -20.0]}}


def _sampling(lib: SkillLibrary, **over: object) -> SamplingConfig:
    base = {"n_pearson": 64, "n_canonical": 16, **over}
    return SamplingConfig.from_dict(merge_sampling(lib.manifest.get("matching", {}), base))


def _losses(m: Matching, lib: SkillLibrary) -> torch.Tensor:
    reward = compile_task(GOAL, lib.env.matching_schema).segments[0].reward
    z = torch.rand(32, lib.skill_dim, generator=torch.Generator().manual_seed(0))
    return m.loss_fn(reward, "epic")(z)


@pytest.mark.parametrize("which", ["cic", "dads"])
def test_a_stored_context_scores_exactly_like_a_built_one(
    which: str, tiny_library_path: Path, tiny_dads_library_path: Path, tmp_path: Path
) -> None:
    lib = load_library(tiny_library_path if which == "cic" else tiny_dads_library_path)
    sampling = _sampling(lib)
    built = Matching.build(lib, sampling)
    assert save_context(tmp_path, built) == context_path(tmp_path, lib.digest, sampling)
    loaded = load_context(tmp_path, lib, sampling)
    assert loaded is not None and type(loaded.context) is type(built.context)
    assert torch.equal(_losses(loaded, lib), _losses(built, lib))


def test_load_or_build_stores_once_then_loads(tiny_library: SkillLibrary, tmp_path: Path) -> None:
    sampling = _sampling(tiny_library)
    first = load_or_build(tmp_path, tiny_library, sampling)
    path = context_path(tmp_path, tiny_library.digest, sampling)
    assert path.is_file() and path.with_suffix(".json").is_file()
    stamp = path.stat().st_mtime_ns
    again = load_or_build(tmp_path, tiny_library, sampling)
    assert path.stat().st_mtime_ns == stamp  # loaded, not rebuilt
    assert torch.equal(_losses(first, tiny_library), _losses(again, tiny_library))


def test_a_corrupted_or_foreign_file_is_ignored_and_rebuilt(
    tiny_library: SkillLibrary, tmp_path: Path
) -> None:
    sampling = _sampling(tiny_library)
    path = save_context(tmp_path, Matching.build(tiny_library, sampling))
    assert path is not None
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    assert load_context(tmp_path, tiny_library, sampling) is None  # checksum mismatch
    rebuilt = load_or_build(tmp_path, tiny_library, sampling)
    assert load_context(tmp_path, tiny_library, sampling) is not None  # rewritten whole
    assert rebuilt.context is not None
    # A sidecar that names another sampling (a renamed file) is not trusted either.
    meta = json.loads(path.with_suffix(".json").read_text())
    meta["sampling"]["n_pearson"] = 128
    path.with_suffix(".json").write_text(json.dumps(meta))
    assert load_context(tmp_path, tiny_library, sampling) is None
    path.with_suffix(".json").unlink()
    assert load_context(tmp_path, tiny_library, sampling) is None


def test_a_context_without_a_tensor_form_is_not_stored(
    tiny_library: SkillLibrary, tmp_path: Path
) -> None:
    vmf = _sampling(tiny_library, skill_reward="vmf")
    assert save_context(tmp_path, Matching.build(tiny_library, vmf)) is None
    assert load_or_build(tmp_path, tiny_library, vmf).context is not None
    assert not any(tmp_path.rglob("*.safetensors"))
