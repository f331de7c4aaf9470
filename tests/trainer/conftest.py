from __future__ import annotations

from pathlib import Path

import pytest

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
)


@pytest.fixture(scope="session")
def tiny_library_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real (tiny-budget) CIC library written through the normal artifact path."""
    out = tmp_path_factory.mktemp("libs") / "tiny"
    path, _ = train_library(CICConfig(seed=0, **TINY), out)
    return path


@pytest.fixture()
def tiny_library(tiny_library_path: Path) -> SkillLibrary:
    return load_library(tiny_library_path)
