from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from trainer.epic import SamplingConfig
from trainer.evaluation.harness import EvalBudget
from trainer.library.format import SkillLibrary, load_library
from trainer.pipelines.train_library import train_library

TINY = dict(
    steps=6_400,
    n_envs=32,
    batch_size=128,
    learning_starts=1_024,
    buffer_size=20_000,
    hidden=64,
    log_every=50,
    dynamics_steps=100,
)
# An evaluation budget for tests: a few rollouts of each baseline.
TINY_EVAL = EvalBudget(
    oracle_skills=12,
    spearman_skills=8,
    env_rollout_skills=3,
    env_cem_iterations=1,
    env_cem_samples=4,
    env_cem_elites=2,
    gd_steps=5,
)


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    """``python -m service.cli ARGS`` in a fresh interpreter, as a user runs it (text output)."""
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args], capture_output=True, text=True
    )


def make_sampling_config(
    kind: str = "workspace", anchor: str = "each", **fields: Any
) -> SamplingConfig:
    """A SamplingConfig whose kind and anchor are the plain strings tests parametrize over."""
    return SamplingConfig(kind=kind, anchor=anchor, **fields)  # type: ignore[arg-type]


# tiny_library_path (a real tiny-budget CIC library of this TINY config, written through the
# normal artifact path) is tests/conftest.py's: trained once a run for every package.


@pytest.fixture()
def tiny_library(tiny_library_path: Path) -> SkillLibrary:
    return load_library(tiny_library_path)


def format1_copy(src: Path, out: Path) -> Path:
    """The library at ``src`` as format 1 wrote it: no transitions, no model, no recommendation."""
    from safetensors.torch import load_file

    from trainer.library.format import DISCRIMINATOR, POLICY, REPLAY, read_manifest, write_artifact

    manifest, _ = read_manifest(src)
    for key in ("dynamics", "selection", "files"):
        manifest.pop(key, None)
    manifest["networks"].pop("dynamics", None)
    manifest["format_version"] = 1
    tensors = {name: load_file(str(src / name)) for name in (POLICY, DISCRIMINATOR, REPLAY)}
    return write_artifact(out, tensors, manifest)


@pytest.fixture(scope="session")
def old_library_path(tiny_library_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A library of format 1: it serves EPIC only."""
    return format1_copy(tiny_library_path, tmp_path_factory.mktemp("libs") / "old")


@pytest.fixture(scope="session")
def tiny_dads_library_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real (tiny-budget) DADS library of format 2 without an ensemble: it imagines with its
    skill dynamics alone."""
    from tests.conftest import built_once
    from trainer.pretrain.dads import DADSConfig

    cfg = DADSConfig(seed=0, **{**TINY, "steps": 12_800, "dynamics_steps": 0})
    return built_once(
        tmp_path_factory, "tiny-dads", lambda out: train_library(cfg, out / "tiny-dads")[0]
    )
