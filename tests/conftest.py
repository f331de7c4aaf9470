"""Fixtures shared by every test package (keep this small)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

PG_ENV = "SKILLMATCH_TEST_PG_URL"
# The local CLI keeps matching contexts under ~/.cache by default: not the tests' to fill.
os.environ.setdefault("SKILLMATCH_CONTEXT_CACHE", tempfile.mkdtemp(prefix="skillmatch-contexts-"))


@pytest.fixture(scope="session")
def library_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real skill library: the shipped default when it exists, else one trained once
    per session (about 20-30 s of CPU)."""
    from trainer.assets import default_library_path

    shipped = default_library_path("planar")
    if (shipped / "manifest.json").is_file():
        return shipped
    from trainer.pretrain_cic import CICConfig
    from trainer.train_library import train_library

    out = tmp_path_factory.mktemp("service-lib") / "planar-small"
    path, _ = train_library(CICConfig(steps=12000, learning_starts=2048), out)
    return path


@pytest.fixture(scope="session")
def pg_url() -> str | None:
    """Admin URL of the PostgreSQL server (CI: scripts/ensure_postgres.sh), or None."""
    return os.environ.get(PG_ENV) or None
