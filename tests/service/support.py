"""Helpers for service tests: fresh databases on both backends, a live uvicorn subprocess."""

from __future__ import annotations

import json
import shutil
import subprocess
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
from sqlalchemy.engine import Engine, make_url

from service import devserver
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


def store_params() -> list[Any]:
    """The artifact stores: the local directory, and S3-compatible object storage."""
    return [pytest.param("local", id="local"), pytest.param("s3", id="s3")]


@contextmanager
def engine_for(url: str) -> Iterator[Engine]:
    """An engine without a connection pool, disposed of at the end."""
    engine = make_engine(url, pool=False)
    try:
        yield engine
    finally:
        engine.dispose()


def _autocommit(url: str, statement: str) -> None:
    """One statement outside a transaction (CREATE DATABASE and DROP DATABASE need that)."""
    with engine_for(url) as engine, engine.connect() as conn:
        conn.execution_options(isolation_level="AUTOCOMMIT").execute(text(statement))


class Databases:
    """Throw-away databases: a SQLite file each, or on PostgreSQL one schema each (in one
    database made for this test session, dropped at its end; the URL sets search_path)."""

    def __init__(self, tmp: Path, pg_url: str | None) -> None:
        self.tmp = tmp
        self.pg_url = pg_url
        self.pg_db: str | None = None

    def new(self, backend: str, tag: str = "db") -> str:
        if backend == "sqlite":
            d = self.tmp / f"{tag}-{uuid.uuid4().hex[:8]}"
            d.mkdir(parents=True)
            return f"sqlite:///{d / 'skillmatch.db'}"
        if not self.pg_url:
            pytest.skip("SKILLMATCH_TEST_PG_URL is not set")
        if self.pg_db is None:
            name = f"skillmatch_test_{uuid.uuid4().hex[:10]}"
            _autocommit(self.pg_url, f'CREATE DATABASE "{name}"')
            self.pg_db = name
        schema = f"{tag}_{uuid.uuid4().hex[:10]}".lower()
        db_url = make_url(self.pg_url).set(database=self.pg_db)
        with (
            engine_for(db_url.render_as_string(hide_password=False)) as engine,
            engine.begin() as c,
        ):
            c.execute(text(f'CREATE SCHEMA "{schema}"'))
        return db_url.update_query_dict({"options": f"-csearch_path={schema}"}).render_as_string(
            hide_password=False
        )

    def drop_all(self) -> None:
        if self.pg_url and self.pg_db is not None:
            _autocommit(self.pg_url, f'DROP DATABASE IF EXISTS "{self.pg_db}" WITH (FORCE)')


def migrated(url: str) -> str:
    with engine_for(url) as engine:
        migrate.upgrade(engine)
    return url


@dataclass
class LiveServer:
    """``skillmatch``'s app under uvicorn in a subprocess on 127.0.0.1 (random free port)."""

    data_dir: Path
    database_url: str
    env: dict[str, str] = field(default_factory=dict)
    process: devserver.Server | None = None

    @property
    def url(self) -> str:
        assert self.process is not None, "the server was not started"
        return self.process.url

    @property
    def proc(self) -> subprocess.Popen[bytes] | None:
        return self.process.proc if self.process else None

    @property
    def artifact_dir(self) -> Path:
        """The artifact store, or with ``artifact_url`` the server's cache of it."""
        return self.data_dir / "artifacts"

    @property
    def artifact_url(self) -> str | None:
        """``s3://bucket/prefix`` when the artifacts live in object storage."""
        return self.env.get("SKILLMATCH_ARTIFACT_URL")

    def start(self, timeout: float = 90.0, expect_ready: bool = True) -> LiveServer:
        """Start it (again: on a new port); unless ``expect_ready`` is False, wait for
        /healthz (``devserver.ServerNotReady``, with the server's log, if it never answers)."""
        settings = {
            "SKILLMATCH_DATABASE_URL": self.database_url,
            "PYTHONUNBUFFERED": "1",
            "OMP_NUM_THREADS": "1",
            **self.env,
        }
        self.data_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.data_dir / f"server-{int(time.time() * 1000)}.log"
        self.process = devserver.start_server(
            devserver.environment(self.data_dir, settings), log_path
        )
        if expect_ready:
            self.process.wait_ready(timeout=timeout)
        return self

    def log(self) -> str:
        return self.process.log() if self.process else ""

    def kill(self) -> None:
        """SIGKILL: no shutdown handlers, no flushing."""
        if self.process is not None:
            self.process.kill()

    def stop(self) -> None:
        if self.process is not None:
            self.process.stop(timeout=15)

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
        # No background context builds competing with the tests (tests/service/test_contexts.py).
        "SKILLMATCH_WARM_CONTEXTS": "false",
    }
    server = LiveServer(data_dir, database_url, {**base, **env}).start()
    try:
        yield server
    finally:
        server.stop()


@contextmanager
def fresh_live_server(
    tag: str,
    backend: str,
    databases: Databases,
    library_path: Path,
    tmp_path_factory: pytest.TempPathFactory,
    **env: str,
) -> Iterator[LiveServer]:
    """``live_server`` on a newly migrated ``backend`` database, with its data in a new
    temporary directory (both named after ``tag``)."""
    url = migrated(databases.new(backend, tag))
    with live_server(tmp_path_factory.mktemp(f"{tag}-{backend}"), url, library_path, **env) as s:
        yield s


def server_fixture(tag: str, library: str = "library_path", **env: str) -> Any:
    """A module-scoped fixture (assign it to the fixture's name): ``fresh_live_server`` on a
    fresh SQLite database with the settings ``env``, its default library the one of the
    fixture named ``library``."""

    @pytest.fixture(scope="module")
    def server(request: pytest.FixtureRequest) -> Iterator[LiveServer]:
        databases = request.getfixturevalue("databases")
        library_path = request.getfixturevalue(library)
        factory = request.getfixturevalue("tmp_path_factory")
        with fresh_live_server(tag, "sqlite", databases, library_path, factory, **env) as s:
            yield s

    return server


def assert_error(r: httpx.Response, status: int, code: str | None = None) -> Any:
    """``r`` is an error ``status`` (with ``code``) in the one JSON error shape: its "error"."""
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and {"code", "message", "detail"} <= set(body["error"]), body
    if code is not None:
        assert body["error"]["code"] == code, body
    return body["error"]


def library_variant(src: Path, dst: Path, **extra: Any) -> Path:
    """A copy of library ``src`` whose manifest has ``extra`` keys: valid, new digest."""
    dst.mkdir(parents=True)
    manifest = json.loads((src / "manifest.json").read_text())
    for name in manifest["files"]:
        shutil.copy2(src / name, dst / name)
    manifest.update(extra)
    (dst / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True))
    return dst


def library_tar(src: Path, *, gzip: bool = False, prefix: str = "") -> bytes:
    """The regular files of the directory ``src`` as a tar archive (what an upload sends);
    ``prefix`` puts them below one directory of that name."""
    import io
    import tarfile

    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz" if gzip else "w") as tar:
        for p in sorted(src.iterdir()):
            if p.is_file() and not p.is_symlink():
                tar.add(p, arcname=f"{prefix}/{p.name}" if prefix else p.name)
    return buf.getvalue()


def upload(
    client: httpx.Client, name: str, body: bytes, media: str = "application/x-tar", **query: Any
) -> httpx.Response:
    """``POST /libraries/{name}/versions`` with an archive body; ``query``: its metadata
    (``lineage`` as a JSON object, ``tags`` a list)."""
    params = {k: json.dumps(v) if k == "lineage" else v for k, v in query.items()}
    return client.post(
        f"/libraries/{name}/versions", content=body, params=params, headers={"content-type": media}
    )


# --- where a server's artifacts are: its directory, or object storage ---------------------------


def _remote(server: LiveServer) -> Any:
    from service.object_store import ObjectStore

    assert server.artifact_url is not None
    return ObjectStore.from_url(server.artifact_url)  # AWS_* from the s3 fixture


def published(server: LiveServer, digest: str) -> bool:
    """Whether version ``digest`` is in the server's store (with object storage: the bucket)."""
    if server.artifact_url is None:
        return (server.artifact_dir / digest / "manifest.json").is_file()
    return bool(_remote(server).is_published(digest))


def evict(server: LiveServer, digest: str) -> None:
    """Remove version ``digest`` from the server's directory: with object storage, its cache,
    so that its next read downloads it, as a host that never had it would."""
    shutil.rmtree(server.artifact_dir / digest)


def corrupt_artifact(server: LiveServer, digest: str) -> None:
    """Flip a byte in one file of version ``digest`` where it is stored; with object storage
    in the bucket, and the server's cached copy goes, so that it must download the bad bytes."""
    manifest = json.loads((server.artifact_dir / digest / "manifest.json").read_text())
    name = sorted(manifest["files"])[0]
    if server.artifact_url is None:
        victim = server.artifact_dir / digest / name
        data = bytearray(victim.read_bytes())
        data[len(data) // 2] ^= 0xFF
        victim.write_bytes(bytes(data))
        return
    remote = _remote(server)
    key = remote.key(digest, name)
    data = bytearray(remote.client.get_object(Bucket=remote.bucket, Key=key)["Body"].read())
    data[len(data) // 2] ^= 0xFF
    remote.client.put_object(Bucket=remote.bucket, Key=key, Body=bytes(data))
    evict(server, digest)
