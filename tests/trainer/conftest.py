from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from trainer.epic import SamplingConfig
from trainer.evaluate import EvalBudget
from trainer.library import SkillLibrary, load_library
from trainer.pretrain_cic import CICConfig
from trainer.train_library import train_library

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


@pytest.fixture(scope="session")
def tiny_library_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real (tiny-budget) CIC library written through the normal artifact path."""
    out = tmp_path_factory.mktemp("libs") / "tiny"
    path, _ = train_library(CICConfig(seed=0, **TINY), out)
    return path


@pytest.fixture()
def tiny_library(tiny_library_path: Path) -> SkillLibrary:
    return load_library(tiny_library_path)
