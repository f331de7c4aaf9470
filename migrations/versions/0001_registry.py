"""Registry and selections: libraries, library_versions, aliases, alias_events, selections.

Revision ID: 0001
Revises:
Create Date: 2026-12-12
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")
TS = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "libraries",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(64), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("updated_at", TS, nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_libraries")),
        sa.UniqueConstraint("name", name=op.f("uq_libraries_name")),
    )
    op.create_table(
        "library_versions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("library_id", sa.Integer(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("digest", sa.String(64), nullable=False),
        sa.Column("env", sa.String(64), nullable=False),
        sa.Column("algo", sa.String(64), nullable=False),
        sa.Column("skill_dim", sa.Integer(), nullable=False),
        sa.Column("size_bytes", sa.BigInteger(), nullable=False),
        sa.Column("manifest", JSON, nullable=False),
        sa.Column("lineage", JSON, nullable=True),
        sa.Column("tags", JSON, nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.ForeignKeyConstraint(["library_id"], ["libraries.id"], ondelete="CASCADE",
                                name=op.f("fk_library_versions_library_id_libraries")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_library_versions")),
        sa.UniqueConstraint("library_id", "version", name=op.f("uq_library_versions_library_id_version")),
        sa.UniqueConstraint("library_id", "digest", name=op.f("uq_library_versions_library_id_digest")),
    )
    op.create_index(op.f("ix_library_versions_digest"), "library_versions", ["digest"])
    op.create_table(
        "aliases",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("library_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(32), nullable=False),
        sa.Column("version_id", sa.Integer(), nullable=False),
        sa.Column("updated_at", TS, nullable=False),
        sa.ForeignKeyConstraint(["library_id"], ["libraries.id"], ondelete="CASCADE",
                                name=op.f("fk_aliases_library_id_libraries")),
        sa.ForeignKeyConstraint(["version_id"], ["library_versions.id"], ondelete="CASCADE",
                                name=op.f("fk_aliases_version_id_library_versions")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_aliases")),
        sa.UniqueConstraint("library_id", "name", name=op.f("uq_aliases_library_id_name")),
    )
    op.create_table(
        "alias_events",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("library_id", sa.Integer(), nullable=False),
        sa.Column("alias", sa.String(32), nullable=False),
        sa.Column("from_version", sa.Integer(), nullable=True),
        sa.Column("to_version", sa.Integer(), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.ForeignKeyConstraint(["library_id"], ["libraries.id"], ondelete="CASCADE",
                                name=op.f("fk_alias_events_library_id_libraries")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_alias_events")),
    )
    op.create_index("ix_alias_events_library_alias", "alias_events", ["library_id", "alias", "id"])
    op.create_table(
        "selections",
        sa.Column("id", sa.String(32), nullable=False),
        sa.Column("version_id", sa.Integer(), nullable=False),
        sa.Column("method", sa.String(16), nullable=False),
        sa.Column("metric", sa.String(16), nullable=False),
        sa.Column("variant", sa.String(16), nullable=True),
        sa.Column("seed", sa.BigInteger(), nullable=False),
        sa.Column("spec_hash", sa.String(64), nullable=False),
        sa.Column("task", JSON, nullable=False),
        sa.Column("sampling", JSON, nullable=False),
        sa.Column("budget", JSON, nullable=False),
        sa.Column("result", JSON, nullable=False),
        sa.Column("epic_loss", sa.Float(), nullable=True),
        sa.Column("elapsed_ms", sa.Float(), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.ForeignKeyConstraint(["version_id"], ["library_versions.id"], ondelete="CASCADE",
                                name=op.f("fk_selections_version_id_library_versions")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_selections")),
    )
    op.create_index(op.f("ix_selections_version_id"), "selections", ["version_id"])
    op.create_index(op.f("ix_selections_created_at"), "selections", ["created_at"])


def downgrade() -> None:
    op.drop_table("selections")
    op.drop_table("alias_events")
    op.drop_table("aliases")
    op.drop_table("library_versions")
    op.drop_table("libraries")
