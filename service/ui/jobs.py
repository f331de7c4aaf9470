"""The job pages: the list (filtered by status and kind), one job (live: ``static/ui/job.js``
polls ``GET /jobs/{id}`` and its events, no reload), its learning curve, and cancel (a form
that needs a token when the server has tokens)."""

from __future__ import annotations

from typing import Annotated, Any

import anyio
from fastapi import APIRouter, Path, Query, Request, Response
from fastapi.responses import HTMLResponse, RedirectResponse
from sqlalchemy.orm import Session

from service.api.deps import SessionDep, StateDep
from service.errors import ServiceError
from service.jobs import queue, reads
from service.jobs.models import STATUSES, TERMINAL
from service.jobs.params import PIN
from service.jobs.schemas import JOB_KINDS
from service.pagination import MAX_LIMIT
from service.state import ServiceState
from service.ui import charts, queries
from service.ui.render import (
    PageRoute,
    check_form_token,
    figure,
    png_response,
    read_form,
    render,
    service_state,
)

router = APIRouter(prefix="/ui/jobs", route_class=PageRoute, include_in_schema=False)

JobId = Annotated[str, Path(max_length=64)]
PAGE_SIZE = 25


@router.get("", response_class=HTMLResponse)
def jobs(
    request: Request,
    session: SessionDep,
    status: Annotated[str | None, Query(max_length=16)] = None,
    kind: Annotated[str | None, Query(max_length=16)] = None,
    cursor: Annotated[str | None, Query(max_length=512)] = None,
    limit: Annotated[int, Query(ge=1, le=MAX_LIMIT)] = PAGE_SIZE,
) -> HTMLResponse:
    status = status if status in STATUSES else None
    kind = kind if kind in JOB_KINDS else None
    page = reads.list_jobs(session, limit, cursor, kind, status)
    return render(
        request,
        "jobs.html",
        jobs=page.items,
        next_cursor=page.next_cursor,
        status=status or "",
        kind=kind or "",
        statuses=STATUSES,
        kinds=list(JOB_KINDS),
        counts=queries.job_counts(session),
        first_page=cursor is None,
    )


def registered_versions(result: dict[str, Any] | None) -> list[tuple[str, int]]:
    """The (library, version) pairs a job's result names as registered by it: one, or a
    sweep's members'."""
    if not isinstance(result, dict):
        return []
    members = result.get("members")
    entries: list[Any] = members if isinstance(members, list) else [result]
    out = []
    for e in entries:
        lib, version = (e.get("library"), e.get("version")) if isinstance(e, dict) else (0, 0)
        if isinstance(lib, str) and isinstance(version, int):
            out.append((lib, version))
    return out


def used_version(session: Session, params: dict[str, Any]) -> tuple[str, int] | None:
    """The library version a job ran on (its pinned reference), when it names one."""
    pin = params.get(PIN)
    if not isinstance(pin, dict) or not isinstance(pin.get("digest"), str):
        return None
    return queries.version_by_digest(session, pin["digest"])


@router.get("/{job_id}", response_class=HTMLResponse)
def job(request: Request, session: SessionDep, job_id: JobId) -> HTMLResponse:
    row = reads.get_job(session, job_id)
    read = reads.job_read(row)
    last_id, n_metrics = queries.event_stats(session, job_id)
    return render(
        request,
        "job.html",
        job=read,
        logs=queries.log_events(session, job_id),
        last_event=last_id,
        n_metrics=n_metrics,
        registered=registered_versions(read.result),
        used=used_version(session, read.params),
        terminal=read.status in TERMINAL,
    )


def curve_figure(state: ServiceState, job_id: str, kind: str) -> bytes:
    with state.sessions() as session:
        points = queries.metric_points(session, job_id)
    xlabel = "step" if kind in ("evaluate", "fit_dynamics") else "step (env steps)"
    title = {"finetune": "Finetuning", "pretrain": "Pretraining"}.get(kind, kind)
    return charts.curves_png(charts.metric_series(points), f"{title} · job {job_id[:12]}", xlabel)


@router.get("/{job_id}/curve.png", response_class=Response)
def curve(request: Request, session: SessionDep, state: StateDep, job_id: JobId) -> Response:
    row = reads.get_job(session, job_id)
    last_id, _ = queries.event_stats(session, job_id)
    kind, done = row.kind, row.status in TERMINAL
    session.commit()
    png = figure(
        request, ("curve", job_id, last_id, done), lambda: curve_figure(state, job_id, kind)
    )
    # The URL names the last event it shows (?after=): cacheable for a while.
    return png_response(png, immutable=done)


def _cancel(state: ServiceState, job_id: str) -> None:
    with state.sessions() as session:
        queue.request_cancel(session, job_id)


@router.post("/{job_id}/cancel", response_class=Response)
async def cancel(request: Request, job_id: JobId) -> Response:
    """Cancel from the job page: the token from the form (or a bearer header)."""
    state = service_state(request)
    form = await read_form(request)
    check_form_token(request, form)
    try:
        await anyio.to_thread.run_sync(_cancel, state, job_id)
    except ServiceError as e:
        if e.status_code != 409:  # already finished: the page says so
            raise
    return RedirectResponse(f"/ui/jobs/{job_id}", status_code=303)
