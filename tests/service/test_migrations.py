"""Migrations are the only way the schema is made; models and migrations must agree."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect
from sqlalchemy.engine import Engine

from service.db import migrate
from service.db.base import Base
from tests.service.support import (
    ROOT,
    Databases,
    LiveServer,
    backend_params,
    engine_for,
    live_server,
    migrated,
)

TABLES = {"libraries", "library_versions", "aliases", "alias_events", "selections"}


def downgrade_to_base(engine: Engine) -> None:
    cfg = migrate.alembic_config()
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.downgrade(cfg, "base")


@pytest.mark.parametrize("backend", backend_params())
def test_upgrade_head_on_empty_db_matches_models(backend: str, databases: Databases) -> None:
    with engine_for(databases.new(backend, "mig")) as engine:
        assert not migrate.migration_state(engine).is_current
        migrate.upgrade(engine)
        assert migrate.migration_state(engine).is_current
        assert set(inspect(engine).get_table_names()) >= TABLES
        with engine.connect() as conn:
            ctx = MigrationContext.configure(conn, opts={"compare_type": True})
            diff = compare_metadata(ctx, Base.metadata)
        assert diff == [], f"models and migrations disagree: {diff}"
        migrate.upgrade(engine)  # idempotent


@pytest.mark.parametrize("backend", backend_params())
def test_downgrade_to_base_and_back(backend: str, databases: Databases) -> None:
    with engine_for(migrated(databases.new(backend, "down"))) as engine:
        downgrade_to_base(engine)
        assert not (TABLES & set(inspect(engine).get_table_names()))
        migrate.upgrade(engine)
        assert migrate.migration_state(engine).is_current


def _env(tmp_path: Path, url: str) -> dict[str, str]:
    return {
        **os.environ,
        "SKILLMATCH_DATA_DIR": str(tmp_path / "data"),
        "SKILLMATCH_DATABASE_URL": url,
    }


def test_cli_migrate_and_serve_refuses_unmigrated_db(tmp_path: Path, databases: Databases) -> None:
    url = databases.new("sqlite", "cli")
    env = _env(tmp_path, url)
    cmd = [sys.executable, "-m", "service.cli"]
    r = subprocess.run(
        [*cmd, "serve", "--port", "1"],
        env=env,
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert r.returncode == 2 and "not migrated" in r.stderr and "skillmatch migrate" in r.stderr
    # the app itself refuses too (any ASGI server): uvicorn exits during start-up
    server = LiveServer(tmp_path / "data", url).start(expect_ready=False)
    assert server.proc is not None and server.proc.wait(timeout=120) != 0
    assert "not migrated" in server.log()
    r = subprocess.run(
        [*cmd, "migrate"], env=env, capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert f"-> {', '.join(sorted(migrate.head_revisions()))}" in r.stderr
    with engine_for(url) as engine:
        assert migrate.migration_state(engine).is_current


def test_migrations_dir_is_found_next_to_the_package() -> None:
    assert migrate.migrations_dir() == ROOT / "migrations"


def test_readyz_reports_a_schema_that_is_not_current(
    tmp_path: Path, databases: Databases, library_path: Path
) -> None:
    url = migrated(databases.new("sqlite", "ready"))
    with (
        live_server(
            tmp_path / "data", url, library_path, SKILLMATCH_REGISTER_DEFAULT="false"
        ) as server,
        server.client() as c,
    ):
        assert c.get("/readyz").status_code == 200
        with engine_for(url) as engine:
            downgrade_to_base(engine)
        r = c.get("/readyz")
        assert r.status_code == 503
        body = r.json()
        assert body["status"] == "not_ready" and body["checks"]["database"] == "ok"
        assert body["checks"]["migrations"].startswith("not current")
        assert c.get("/healthz").status_code == 200
