"""Jobs over REST: submit (idempotent), list, read, events, cancel."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Header, Path, Query, Response

from service.api.deps import SessionDep, WriteAuth
from service.api.routes import errors
from service.jobs import queue
from service.jobs.schemas import (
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

_EXAMPLES = {
    "pretrain": {"summary": "Pretrain a CIC library and register it",
                 "value": {"kind": "pretrain", "params": {
                     "env": "planar", "skill_dim": 4, "steps": 200_000, "seed": 0,
                     "library": "my-planar"}}},
    "finetune": {"summary": "Finetune the IRM-selected skill on a goal",
                 "value": {"kind": "finetune", "params": {
                     "library": "planar-default:stable",
                     "task": {"goal": {"feature": "pos", "target": [60, 60]}},
                     "method": "cem", "steps": 20_000, "seed": 0}}},
    "evaluate": {"summary": "The zero-shot comparison table",
                 "value": {"kind": "evaluate", "params": {
                     "library": "planar-default", "task": {"reward": "-dist(pos, [50, -30])"},
                     "methods": ["irm_cem", "irm_random", "grid", "random"], "seeds": 3}}},
}


@router.post("", response_model=JobRead, status_code=202, dependencies=[WriteAuth],
             responses=errors(401, 409),
             summary="Submit a pretrain, finetune or evaluate job (queued; 202)")
def submit(session: SessionDep, response: Response,
           body: Annotated[JobCreate, Body(openapi_examples=_EXAMPLES)],
           idempotency_key: Annotated[IdempotencyKey | None, Header(
               alias="Idempotency-Key",
               description="Same key + same body: the same job. Same key + another body: "
                           "422. Scoped per bearer token.")] = None,
           authorization: Annotated[str | None, Header(include_in_schema=False)] = None,
           ) -> JobRead:
    job, created = submit_job(session, body, idempotency_key,
                              idempotency_scope(authorization))
    if not created:
        response.headers["Idempotent-Replayed"] = "true"
    response.headers["Location"] = f"/jobs/{job.id}"
    return job


@router.get("", response_model=Page[JobRead], summary="Jobs, newest first")
def list_jobs(session: SessionDep,
              limit: Annotated[int, Query(ge=1, le=MAX_LIMIT)] = DEFAULT_LIMIT,
              cursor: Annotated[str | None, Query(max_length=512)] = None,
              kind: JobKind | None = None, status: JobStatus | None = None) -> Page[JobRead]:
    return queue.list_jobs(session, limit, cursor, kind, status)


@router.get("/{job_id}", response_model=JobRead, summary="One job: status, progress, result")
def get_job(session: SessionDep, job_id: JobId) -> JobRead:
    return queue.job_read(queue.get_job(session, job_id))


@router.get("/{job_id}/events", response_model=JobEventPage,
            summary="A job's log lines and metric points, oldest first (incremental)")
def job_events(session: SessionDep, job_id: JobId,
               after: Annotated[int | None, Query(ge=0, le=MAX_INT,
                                                  description="Only events with id > after")]
               = None,
               limit: Annotated[int, Query(ge=1, le=MAX_EVENTS)] = 200,
               type: Annotated[str | None, Query(pattern="^(log|metric)$")] = None,
               attempt: Annotated[int | None, Query(ge=0, le=MAX_INT)] = None,
               ) -> JobEventPage:
    return queue.list_events(session, job_id, after, limit, type, attempt)


@router.post("/{job_id}/cancel", response_model=JobRead, status_code=202,
             dependencies=[WriteAuth], responses=errors(401, 409),
             summary="Cancel a job (queued: now; running: at the worker's next heartbeat)")
def cancel(session: SessionDep, job_id: JobId) -> JobRead:
    return queue.job_read(queue.request_cancel(session, job_id))
