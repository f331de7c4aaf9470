"""A live server for the SDK tests: uvicorn on 127.0.0.1, a migrated SQLite DB, auth on, the
default library registered, the in-process job worker running."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import skillmatch_client as sm

from tests.service.support import TOKEN, LiveServer, live_server, migrated


@pytest.fixture(scope="session")
def server(library_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    root = tmp_path_factory.mktemp("sdk-server")
    url = migrated(f"sqlite:///{root / 'skillmatch.db'}")
    # A 6 s lease: the worker heartbeats (and so sees a cancel) every second, not every 5 s.
    with live_server(
        root / "data", url, library_path, SKILLMATCH_WORKER="true", SKILLMATCH_LEASE_SECONDS="6"
    ) as s:
        yield s


@pytest.fixture()
def client(server: LiveServer) -> Iterator[sm.Client]:
    with sm.Client(server.url, token=TOKEN, timeout=60.0) as c:
        yield c


@pytest.fixture()
def server_env(server: LiveServer, monkeypatch: pytest.MonkeyPatch) -> LiveServer:
    """$SKILLMATCH_URL / $SKILLMATCH_TOKEN pointing at the live server."""
    monkeypatch.setenv("SKILLMATCH_URL", server.url)
    monkeypatch.setenv("SKILLMATCH_TOKEN", TOKEN)
    return server
