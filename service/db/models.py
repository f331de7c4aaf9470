"""ORM models. The schema itself is made only by the Alembic migrations in ``migrations/``;
``tests/service/test_migrations.py`` checks that these models and the migrations agree.

A later migration adds the jobs table: define it here as another model on ``Base`` and add
``migrations/versions/0002_jobs.py`` (``alembic revision --autogenerate`` gives a draft).
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import BigInteger, Float, ForeignKey, Index, Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column, relationship

from service.db.base import Base, JSONType, UTCDateTime, utcnow

NAME_LEN = 64
ALIAS_LEN = 32
DIGEST_LEN = 64


class Library(Base):
    __tablename__ = "libraries"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(NAME_LEN), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)

    versions: Mapped[list[LibraryVersion]] = relationship(
        back_populates="library", order_by="LibraryVersion.version", viewonly=True
    )


class LibraryVersion(Base):
    """One immutable artifact (content-addressed by ``digest``) under a library name."""

    __tablename__ = "library_versions"
    __table_args__ = (
        UniqueConstraint("library_id", "version"),
        UniqueConstraint("library_id", "digest"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    library_id: Mapped[int] = mapped_column(ForeignKey("libraries.id", ondelete="CASCADE"))
    version: Mapped[int] = mapped_column(Integer)
    digest: Mapped[str] = mapped_column(String(DIGEST_LEN), index=True)
    env: Mapped[str] = mapped_column(String(NAME_LEN))
    algo: Mapped[str] = mapped_column(String(NAME_LEN))
    skill_dim: Mapped[int] = mapped_column(Integer)
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    manifest: Mapped[dict[str, Any]] = mapped_column(JSONType)
    lineage: Mapped[dict[str, Any] | None] = mapped_column(JSONType, nullable=True)
    tags: Mapped[list[str]] = mapped_column(JSONType, default=list)
    description: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)

    library: Mapped[Library] = relationship(back_populates="versions")


class Alias(Base):
    """``name:alias`` -> one version of the same library. Moves are logged in ``alias_events``."""

    __tablename__ = "aliases"
    __table_args__ = (UniqueConstraint("library_id", "name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    library_id: Mapped[int] = mapped_column(ForeignKey("libraries.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(ALIAS_LEN))
    version_id: Mapped[int] = mapped_column(ForeignKey("library_versions.id", ondelete="CASCADE"))
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)

    version: Mapped[LibraryVersion] = relationship()


class AliasEvent(Base):
    """History: alias ``alias`` of a library moved from ``from_version`` to ``to_version``."""

    __tablename__ = "alias_events"
    __table_args__ = (Index("ix_alias_events_library_alias", "library_id", "alias", "id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    library_id: Mapped[int] = mapped_column(ForeignKey("libraries.id", ondelete="CASCADE"))
    alias: Mapped[str] = mapped_column(String(ALIAS_LEN))
    from_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    to_version: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)


class Selection(Base):
    """One answered ``POST /select``: the request, the library version it ran on, the result."""

    __tablename__ = "selections"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    version_id: Mapped[int] = mapped_column(
        ForeignKey("library_versions.id", ondelete="CASCADE"), index=True
    )
    method: Mapped[str] = mapped_column(String(16))
    metric: Mapped[str] = mapped_column(String(16))
    variant: Mapped[str | None] = mapped_column(String(16), nullable=True)
    seed: Mapped[int] = mapped_column(BigInteger)
    spec_hash: Mapped[str] = mapped_column(String(DIGEST_LEN))
    task: Mapped[dict[str, Any]] = mapped_column(JSONType)
    sampling: Mapped[dict[str, Any]] = mapped_column(JSONType)
    budget: Mapped[dict[str, Any]] = mapped_column(JSONType)
    result: Mapped[dict[str, Any]] = mapped_column(JSONType)
    epic_loss: Mapped[float | None] = mapped_column(Float, nullable=True)  # None: undefined
    elapsed_ms: Mapped[float] = mapped_column(Float)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)

    version: Mapped[LibraryVersion] = relationship()


# The job queue's tables live with it (service/jobs/models.py); importing them here puts every
# table on Base.metadata for Alembic and the migration tests.
from service.jobs import models as _job_models  # noqa: E402, F401
