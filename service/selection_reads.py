"""The stored selections, read: one record, or a page newest first.

Nothing stored can break a read: a row whose stored result does not make a ``SelectionRead``
(written by an older version, or by a library whose skills were not finite) is answered with
its identifying columns and ``error`` saying why, so one bad row never fails a list or a page.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from service.db.base import to_read
from service.db.models import LibraryVersion, Selection
from service.errors import NotFound
from service.pagination import Keyset, aware_datetime, paginate
from service.schemas import LibraryRef, Page, SegmentSkill, SelectionRead

log = logging.getLogger(__name__)

UNREADABLE = "this selection's stored result cannot be read (it holds values that are not finite, or fields this server does not know): it is shown without its result"


def finite_skill(skill: Any) -> bool:
    """Whether ``skill`` is a list of finite numbers (what a result may record)."""
    return isinstance(skill, list) and all(
        isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in skill
    )


def selection_read(row: Selection, library_name: str, version: LibraryVersion) -> SelectionRead:
    """The read model of a stored selection; a row that cannot make one is answered with
    ``error`` (``UNREADABLE``) and no result."""
    ref = LibraryRef(
        name=library_name,
        version=version.version,
        digest=version.digest,
        ref=f"{library_name}@{version.version}",
    )
    try:
        return _full_read(row, ref)
    except (ValidationError, TypeError, KeyError, ValueError, AttributeError) as e:
        log.warning("selection %s cannot be read: %s", row.id, type(e).__name__)
        return _degraded_read(row, ref)


def _full_read(row: Selection, ref: LibraryRef) -> SelectionRead:
    res = row.result
    skills = None
    if "skills" in res:
        skills = [
            SegmentSkill(
                skill=s["skill"],
                epic_loss=s.get("epic_loss"),
                imagined_return=s.get("imagined_return"),
                imagined_std=s.get("imagined_std"),
                loss=s.get("loss"),
                steps=s.get("steps"),
            )
            for s in res["skills"]
        ]
    if not all(finite_skill(s.skill) for s in skills or []) or (
        res.get("skill") is not None and not finite_skill(res["skill"])
    ):
        raise ValueError("a skill that is not finite")
    return to_read(
        SelectionRead,
        row,
        library=ref,
        skill=res.get("skill"),
        skills=skills,
        imagined_return=res.get("imagined_return"),
        imagined_std=res.get("imagined_std"),
        metric_source=res.get("metric_source", "request"),
        metric_note=res.get("metric_note", ""),
        loss=res.get("loss"),
        candidates_scored=int(res.get("candidates_scored", 0)),
        env_samples=int(res.get("env_samples", 0)),
        timings_ms=res.get("timings_ms", {}),
        cache=res.get("cache", {}),
        warnings=[str(w) for w in res.get("warnings", [])],
        scene=res.get("scene"),
        landscape_url=f"/selections/{row.id}/landscape.png",
    )


def _degraded_read(row: Selection, ref: LibraryRef) -> SelectionRead:
    def mapping(value: Any) -> dict[str, Any]:
        return value if isinstance(value, dict) else {}

    elapsed = (
        row.elapsed_ms
        if isinstance(row.elapsed_ms, float) and math.isfinite(row.elapsed_ms)
        else 0.0
    )
    return SelectionRead(
        id=row.id,
        created_at=row.created_at,
        library=ref,
        task=mapping(row.task),
        spec_hash=row.spec_hash,
        method=row.method,
        metric=row.metric,
        variant=row.variant,
        seed=row.seed,
        sampling=mapping(row.sampling),
        budget=mapping(row.budget),
        skill=None,
        skills=None,
        epic_loss=None,
        candidates_scored=0,
        env_samples=0,
        elapsed_ms=elapsed,
        landscape_url=f"/selections/{row.id}/landscape.png",
        error=UNREADABLE,
    )


def get_row(session: Session, selection_id: str) -> Selection:
    row = session.get(Selection, selection_id) if len(selection_id) <= 32 else None
    if row is None:
        raise NotFound(f"selection {selection_id!r} does not exist", code="selection_not_found")
    return row


def read_selection(session: Session, selection_id: str) -> SelectionRead:
    row = get_row(session, selection_id)
    return selection_read(row, row.version.library.name, row.version)


# Newest first; a cursor holds [created_at (ISO 8601), id] of a page's last selection.
SELECTIONS_NEWEST_FIRST = Keyset(
    (Selection.created_at, Selection.id),
    descending=True,
    kind=list,
    dump=lambda key: [key[0].isoformat(), key[1]],
    load=lambda value: (aware_datetime(value[0]), str(value[1])),
)


def list_selections(session: Session, limit: int, cursor: str | None) -> Page[SelectionRead]:
    """Selections, newest first."""
    rows, nxt = paginate(session, select(Selection), SELECTIONS_NEWEST_FIRST, cursor, limit)
    return Page(
        items=[selection_read(r, r.version.library.name, r.version) for r in rows], next_cursor=nxt
    )
