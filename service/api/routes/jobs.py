"""Jobs over REST: submit (idempotent), list, read, events, cancel."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Header, Path, Query, Response

from service.api.deps import SessionDep
from service.api.routes import WRITE, errors, writes
from service.jobs import events, queue, reads
from service.jobs.schemas import (
    JOB_KINDS,
    IdempotencyKey,
    JobCreate,
    JobEventPage,
    JobKind,
    JobRead,
    JobStatus,
)
from service.jobs.submit import idempotency_scope, submit_job
from service.pagination import DEFAULT_LIMIT, MAX_LIMIT
from service.schemas import MAX_INT, Page

router = APIRouter(prefix="/jobs", tags=["jobs"], responses=errors(400, 404, 413, 422))

JobId = Annotated[str, Path(max_length=64, description="Job id.")]
MAX_EVENTS = 1000

# One example request per kind (JOB_KINDS): its summary and its params model's example.
_EXAMPLES = {
    k.name: {"summary": k.summary, "value": {"kind": k.name, "params": k.example}}
    for k in JOB_KINDS.values()
}
_KINDS = [*JOB_KINDS]


@router.post(
    "",
    summary=f"Submit a {', '.join(_KINDS[:-1])} or {_KINDS[-1]} job (queued; 202)",
    response_model=JobRead,
    status_code=202,
    dependencies=WRITE,
    responses=writes(409),
)
def submit(
    session: SessionDep,
    response: Response,
    body: Annotated[JobCreate, Body(openapi_examples=_EXAMPLES)],
    idempotency_key: Annotated[
        IdempotencyKey | None,
        Header(
            alias="Idempotency-Key",
            description="Same key + same body: the same job. Same key + another body: "
            "422. Scoped per bearer token.",
        ),
    ] = None,
    authorization: Annotated[str | None, Header(include_in_schema=False)] = None,
) -> JobRead:
    job, created = submit_job(session, body, idempotency_key, idempotency_scope(authorization))
    if not created:
        response.headers["Idempotent-Replayed"] = "true"
    response.headers["Location"] = f"/jobs/{job.id}"
    return job


@router.get("", response_model=Page[JobRead], summary="Jobs, newest first")
def list_jobs(
    session: SessionDep,
    limit: Annotated[int, Query(ge=1, le=MAX_LIMIT)] = DEFAULT_LIMIT,
    cursor: Annotated[str | None, Query(max_length=512)] = None,
    kind: JobKind | None = None,
    status: JobStatus | None = None,
) -> Page[JobRead]:
    return reads.list_jobs(session, limit, cursor, kind, status)


@router.get("/{job_id}", response_model=JobRead, summary="One job: status, progress, result")
def get_job(session: SessionDep, job_id: JobId) -> JobRead:
    return reads.job_read(reads.get_job(session, job_id))


@router.get(
    "/{job_id}/events",
    response_model=JobEventPage,
    summary="A job's log lines and metric points, oldest first (incremental)",
)
def job_events(
    session: SessionDep,
    job_id: JobId,
    after: Annotated[
        int | None, Query(ge=0, le=MAX_INT, description="Only events with id > after")
    ] = None,
    limit: Annotated[int, Query(ge=1, le=MAX_EVENTS)] = 200,
    type: Annotated[str | None, Query(pattern="^(log|metric)$")] = None,
    attempt: Annotated[int | None, Query(ge=0, le=MAX_INT)] = None,
) -> JobEventPage:
    return events.list_events(session, job_id, after, limit, type, attempt)


@router.post(
    "/{job_id}/cancel",
    summary="Cancel a job (queued: now; running: at the worker's next heartbeat)",
    response_model=JobRead,
    status_code=202,
    dependencies=WRITE,
    responses=writes(409),
)
def cancel(session: SessionDep, job_id: JobId) -> JobRead:
    return reads.job_read(queue.request_cancel(session, job_id))
