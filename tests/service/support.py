"""Helpers for service tests: fresh databases on both backends, a live uvicorn subprocess."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import text
from sqlalchemy.engine import make_url

from service.db import migrate
from service.db.engine import make_engine

BACKENDS = ["sqlite", "postgres"]
TOKEN = "test-token-0123456789"
ROOT = Path(__file__).resolve().parents[2]


def backend_params() -> list[Any]:
    return [
        pytest.param("sqlite", id="sqlite"),
        pytest.param("postgres", id="postgres", marks=pytest.mark.postgres),
    ]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Databases:
    """Throw-away databases: a SQLite file each, or on PostgreSQL one schema each (in one
    database made for this test session, dropped at its end; the URL sets search_path)."""

    def __init__(self, tmp: Path, pg_url: str | None) -> None:
        self.tmp = tmp
        self.pg_url = pg_url
        self.pg_db: str | None = None

    def _admin(self, url: str) -> Any:
        return make_engine(url, pool=False)

    def new(self, backend: str, tag: str = "db") -> str:
        if backend == "sqlite":
            d = self.tmp / f"{tag}-{uuid.uuid4().hex[:8]}"
            d.mkdir(parents=True)
            return f"sqlite:///{d / 'skillmatch.db'}"
        if not self.pg_url:
            pytest.skip("SKILLMATCH_TEST_PG_URL is not set")
        if self.pg_db is None:
            name = f"skillmatch_test_{uuid.uuid4().hex[:10]}"
            admin = self._admin(self.pg_url)
            try:
                with admin.connect().execution_options(isolation_level="AUTOCOMMIT") as c:
                    c.execute(text(f'CREATE DATABASE "{name}"'))
            finally:
                admin.dispose()
            self.pg_db = name
        schema = f"{tag}_{uuid.uuid4().hex[:10]}".lower()
        db_url = make_url(self.pg_url).set(database=self.pg_db)
        engine = self._admin(db_url.render_as_string(hide_password=False))
        try:
            with engine.begin() as c:
                c.execute(text(f'CREATE SCHEMA "{schema}"'))
        finally:
            engine.dispose()
        return db_url.update_query_dict({"options": f"-csearch_path={schema}"}).render_as_string(
            hide_password=False
        )

    def drop_all(self) -> None:
        if not self.pg_url or self.pg_db is None:
            return
        admin = self._admin(self.pg_url)
        try:
            with admin.connect().execution_options(isolation_level="AUTOCOMMIT") as c:
                c.execute(text(f'DROP DATABASE IF EXISTS "{self.pg_db}" WITH (FORCE)'))
        finally:
            admin.dispose()


def migrated(url: str) -> str:
    engine = make_engine(url, pool=False)
    try:
        migrate.upgrade(engine)
    finally:
        engine.dispose()
    return url


@dataclass
class LiveServer:
    """``skillmatch``'s app under uvicorn in a subprocess on 127.0.0.1 (random free port)."""

    data_dir: Path
    database_url: str
    env: dict[str, str] = field(default_factory=dict)
    proc: subprocess.Popen[bytes] | None = None
    port: int = 0
    log_path: Path | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def artifact_dir(self) -> Path:
        return self.data_dir / "artifacts"

    def start(self, timeout: float = 90.0, expect_ready: bool = True) -> LiveServer:
        self.port = free_port()
        env = {
            **os.environ,
            "SKILLMATCH_DATA_DIR": str(self.data_dir),
            "SKILLMATCH_DATABASE_URL": self.database_url,
            "PYTHONUNBUFFERED": "1",
            "OMP_NUM_THREADS": "1",
            **self.env,
        }
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = self.data_dir / f"server-{int(time.time() * 1000)}.log"
        log = self.log_path.open("wb")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "uvicorn",
                "service.app:create_app",
                "--factory",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--log-level",
                "warning",
                "--no-access-log",
            ],
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
        )
        log.close()
        if not expect_ready:
            return self
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{self.log()}")
            try:
                if httpx.get(self.url + "/healthz", timeout=1.0).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"server did not come up in {timeout} s:\n{self.log()}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path else ""

    def kill(self) -> None:
        """SIGKILL: no shutdown handlers, no flushing."""
        if self.proc is not None and self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.kill()

    def client(self, token: str | None = TOKEN, timeout: float = 60.0) -> httpx.Client:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=timeout)


@contextmanager
def live_server(
    data_dir: Path, database_url: str, library_path: Path, **env: str
) -> Iterator[LiveServer]:
    # No in-process job worker unless a test asks for one (SKILLMATCH_WORKER="true"): the
    # fuzzer submits jobs, and their training would compete with the tests for the CPU.
    base = {
        "SKILLMATCH_DEFAULT_LIBRARY_PATH": str(library_path),
        "SKILLMATCH_TOKENS": TOKEN,
        "SKILLMATCH_WORKER": "false",
    }
    server = LiveServer(data_dir, database_url, {**base, **env}).start()
    try:
        yield server
    finally:
        server.stop()


def library_variant(src: Path, dst: Path, **extra: Any) -> Path:
    """A copy of library ``src`` whose manifest has ``extra`` keys: valid, new digest."""
    dst.mkdir(parents=True)
    manifest = json.loads((src / "manifest.json").read_text())
    for name in manifest["files"]:
        shutil.copy2(src / name, dst / name)
    manifest.update(extra)
    (dst / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True))
    return dst
