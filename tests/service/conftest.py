from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.service.support import Databases, LiveServer, backend_params, fresh_live_server


@pytest.fixture(scope="session")
def databases(tmp_path_factory: pytest.TempPathFactory, pg_url: str | None) -> Iterator[Databases]:
    dbs = Databases(tmp_path_factory.mktemp("dbs"), pg_url)
    yield dbs
    dbs.drop_all()


@pytest.fixture(scope="module", params=backend_params())
def backend(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture(scope="module")
def server(
    backend: str, databases: Databases, library_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    """A live server with auth on (tests.service.support.TOKEN), migrated fresh DB."""
    with fresh_live_server("api", backend, databases, library_path, tmp_path_factory) as s:
        yield s


@pytest.fixture(scope="module")
def client(server: LiveServer) -> Iterator[httpx.Client]:
    with server.client() as c:
        yield c
