"""Programmatic Alembic: ``skillmatch migrate`` and the start-up check that the DB is current.

The migration scripts live in ``migrations/`` at the repository root, next to the ``service``
package (``<root>/service`` and ``<root>/migrations``), so an installed checkout
(``pip install -e .``) finds them without ``alembic.ini``. An installation that has
``service`` in site-packages (``pip install .``, the Docker image) points
``SKILLMATCH_MIGRATIONS_DIR`` at a copy of the folder.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine

import service

log = logging.getLogger(__name__)
logging.getLogger("alembic.runtime.plugins").setLevel(logging.WARNING)
_MIGRATION_LOG = logging.getLogger("alembic.runtime.migration")


class MigrationsNotFound(RuntimeError):
    pass


def migrations_dir() -> Path:
    candidates = []
    env = os.environ.get("SKILLMATCH_MIGRATIONS_DIR")
    if env:
        candidates.append(Path(env))
    candidates.append(Path(service.__file__).resolve().parent.parent / "migrations")
    candidates.append(Path.cwd() / "migrations")
    for c in candidates:
        if (c / "env.py").is_file():
            return c
    raise MigrationsNotFound(
        "cannot find the Alembic migrations (looked in "
        + ", ".join(str(c) for c in candidates)
        + "); set SKILLMATCH_MIGRATIONS_DIR to the repository's migrations/ folder"
    )


def alembic_config(url: str | None = None) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    if url:
        # ConfigParser interpolation: a literal '%' must be doubled.
        cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade(engine: Engine, revision: str = "head") -> None:
    """``alembic upgrade head`` on ``engine``'s database."""
    cfg = alembic_config(engine.url.render_as_string(hide_password=False))
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)


def head_revisions() -> set[str]:
    return set(ScriptDirectory.from_config(alembic_config()).get_heads())


def current_revisions(engine: Engine) -> set[str]:
    level = _MIGRATION_LOG.level
    _MIGRATION_LOG.setLevel(logging.WARNING)  # no "Context impl ..." line per check
    try:
        with engine.connect() as conn:
            return set(MigrationContext.configure(conn).get_current_heads())
    finally:
        _MIGRATION_LOG.setLevel(level)


@dataclass(frozen=True)
class MigrationState:
    current: set[str]
    heads: set[str]

    @property
    def is_current(self) -> bool:
        return self.current == self.heads

    def describe(self) -> str:
        cur = ", ".join(sorted(self.current)) or "none (empty database)"
        return f"database revision {cur}; code expects {', '.join(sorted(self.heads))}"


def migration_state(engine: Engine) -> MigrationState:
    return MigrationState(current_revisions(engine), head_revisions())


class DatabaseNotMigrated(RuntimeError):
    pass


def require_current(engine: Engine) -> None:
    state = migration_state(engine)
    if not state.is_current:
        url = engine.url.render_as_string(hide_password=True)
        raise DatabaseNotMigrated(
            f"the database {url} is not migrated to the current schema ({state.describe()}). "
            "Run `skillmatch migrate` (or start with `skillmatch serve --migrate`)."
        )
