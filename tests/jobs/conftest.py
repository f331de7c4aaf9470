from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.service.support import Databases


@pytest.fixture(scope="session")
def databases(tmp_path_factory: pytest.TempPathFactory, pg_url: str | None) -> Iterator[Databases]:
    dbs = Databases(tmp_path_factory.mktemp("job-dbs"), pg_url)
    yield dbs
    dbs.drop_all()


@pytest.fixture(scope="session")
def tiny_library_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real CIC library trained with a tiny budget (a few seconds)."""
    from tests.jobs.support import TINY_HP
    from trainer.pretrain_cic import CICConfig
    from trainer.train_library import train_library

    out = tmp_path_factory.mktemp("job-libs") / "tiny"
    path, _ = train_library(CICConfig(seed=0, steps=6_400, **TINY_HP), out)
    return path
