from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.s3_support import S3Server
from tests.service.support import (
    Databases,
    LiveServer,
    backend_params,
    fresh_live_server,
    store_params,
)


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


# The registry's tests run on both artifact stores: "local" (the directory) and "s3" (moto's
# S3-compatible server, the directory as the server's read-through cache). They take
# registry_server / registry_client instead of server / client; the other tests stay local.


@pytest.fixture(scope="module", params=store_params())
def store_backend(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture(scope="module")
def s3_server(
    backend: str,
    databases: Databases,
    library_path: Path,
    s3: S3Server,
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[LiveServer]:
    """``server`` with its artifacts in object storage (a prefix of its own)."""
    url = s3.new_url("api")
    with fresh_live_server(
        "api-s3", backend, databases, library_path, tmp_path_factory, SKILLMATCH_ARTIFACT_URL=url
    ) as s:
        yield s


@pytest.fixture(scope="module")
def registry_server(store_backend: str, backend: str, request: pytest.FixtureRequest) -> LiveServer:
    """``server`` (local store) or ``s3_server``, on the same database backend."""
    name = "server" if store_backend == "local" else "s3_server"
    return request.getfixturevalue(name)  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def registry_client(registry_server: LiveServer) -> Iterator[httpx.Client]:
    with registry_server.client() as c:
        yield c
