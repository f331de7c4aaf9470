from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.service.support import Databases


@pytest.fixture(scope="session")
def databases(tmp_path_factory: pytest.TempPathFactory, pg_url: str | None) -> Iterator[Databases]:
    dbs = Databases(tmp_path_factory.mktemp("job-dbs"), pg_url)
    yield dbs
    dbs.drop_all()


# tiny_library_path: tests/conftest.py's tiny CIC library (format 2, with transitions and a model).
