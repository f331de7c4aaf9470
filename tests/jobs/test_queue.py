"""The queue's state machine against a real database (SQLite and PostgreSQL), in process:
claiming, fencing, reaping, cancel, retries, and exactly-once registration."""

from __future__ import annotations

import datetime as dt
import threading
from typing import Any

import pytest
from sqlalchemy import func, select, update

from service.db.models import LibraryVersion
from service.jobs import kinds, pretrain_job, queue, reads, reaper
from service.jobs.models import CANCELED, FAILED, QUEUED, RUNNING, SUCCEEDED, Job, JobEvent
from service.jobs.queue import LeaseLost
from service.jobs.runner import LEASE_LOST, JobContext, JobStopped, run_job
from service.jobs.schemas import JobError
from service.jobs.worker import Worker
from service.state import ServiceState
from tests.jobs.support import TINY_HP

LEASE = 2.0  # the state fixture's (tests/jobs/conftest.py)


def add(
    state: ServiceState,
    kind: str = "pretrain",
    params: dict[str, Any] | None = None,
    max_attempts: int = 3,
    key: str | None = None,
) -> str:
    body = params or {
        "steps": 2048,
        "library": "q",
        "env": "planar",
        "skill_dim": 4,
        "seed": 0,
        "hyperparameters": TINY_HP,
    }
    with state.sessions() as s:
        job, _ = queue.submit(
            s,
            kind=kind,
            params=body,
            max_attempts=max_attempts,
            body_hash=queue.request_hash(body),
            scope="t",
            key=key,
        )
        return job.id


def row(state: ServiceState, job_id: str) -> Job:
    with state.sessions() as s:
        return reads.get_job(s, job_id)


def expire(state: ServiceState, job_id: str) -> None:
    past = dt.datetime.now(dt.UTC) - dt.timedelta(seconds=10 * LEASE)
    with state.sessions() as s:
        s.execute(update(Job).where(Job.id == job_id).values(heartbeat_at=past))
        s.commit()


def test_claim_is_fifo_and_leases(state: ServiceState) -> None:
    a, b = add(state), add(state)
    c1 = queue.claim(state.sessions, "w1")
    c2 = queue.claim(state.sessions, "w2")
    assert c1 is not None and c2 is not None
    assert (c1.id, c2.id) == (a, b) and c1.lease_token != c2.lease_token
    assert queue.claim(state.sessions, "w3") is None
    r = row(state, a)
    assert r.status == RUNNING and r.attempt == 1 and r.worker_id == "w1"
    assert r.lease_token == c1.lease_token and r.started_at is not None


def test_concurrent_claims_never_share_a_job(state: ServiceState) -> None:
    ids = {add(state) for _ in range(12)}
    got: list[str] = []
    lock = threading.Lock()
    errors: list[BaseException] = []

    def claimer(name: str) -> None:
        try:
            while True:
                c = queue.claim(state.sessions, name)
                if c is None:
                    return
                with lock:
                    got.append(c.id)
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=claimer, args=(f"w{i}",)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert sorted(got) == sorted(ids)  # each job exactly once


def test_fencing_a_zombie_cannot_write_after_its_lease_is_reaped(state: ServiceState) -> None:
    job_id = add(state)
    zombie = queue.claim(state.sessions, "zombie")
    assert zombie is not None
    assert queue.heartbeat(state.sessions, zombie, (10, 100)) is False
    expire(state, job_id)
    assert reaper.reap(state.sessions, LEASE) == [(job_id, QUEUED)]
    successor = queue.claim(state.sessions, "successor")
    assert successor is not None and successor.attempt == 2
    for write in (
        lambda: queue.heartbeat(state.sessions, zombie, (20, 100)),
        lambda: queue.finish(state.sessions, zombie, SUCCEEDED, result={"x": 1}),
        lambda: queue.release(state.sessions, zombie),
    ):
        with pytest.raises(LeaseLost):
            write()
    with state.sessions() as s, pytest.raises(LeaseLost):
        queue.fence(s, zombie)
    # the zombie's pretrain registration is refused: no version appears
    ctx = JobContext(zombie, state)
    art = state.store.root / "nothing"
    with pytest.raises(JobStopped):
        kinds.register_fenced(ctx, "zombie-lib", art, {"job_id": job_id}, "")
    assert ctx.stop_reason == LEASE_LOST
    r = row(state, job_id)
    assert r.status == RUNNING and r.lease_token == successor.lease_token and r.result is None
    assert r.progress_step is None  # reset by the claim; the zombie's beat was dropped
    queue.finish(state.sessions, successor, SUCCEEDED, result={"ok": True})
    assert row(state, job_id).status == SUCCEEDED


def test_reaper_fails_when_attempts_are_used_and_cancels_if_asked(state: ServiceState) -> None:
    one = add(state, max_attempts=1)
    c = queue.claim(state.sessions, "w")
    assert c is not None and c.id == one
    expire(state, one)
    assert reaper.reap(state.sessions, LEASE) == [(one, FAILED)]
    r = row(state, one)
    assert r.status == FAILED and r.error is not None and r.error["code"] == "lease_expired"
    assert r.finished_at is not None and r.lease_token is None

    two = add(state)
    c = queue.claim(state.sessions, "w")
    assert c is not None
    with state.sessions() as s:
        assert queue.request_cancel(s, two).cancel_requested
    assert queue.heartbeat(state.sessions, c) is True  # the worker sees it at its heartbeat
    expire(state, two)  # ... but dies before acting on it
    assert reaper.reap(state.sessions, LEASE) == [(two, CANCELED)]
    assert reaper.reap(state.sessions, LEASE) == []  # nothing stale any more


def test_cancel_queued_is_immediate_and_finished_is_a_conflict(state: ServiceState) -> None:
    from service.errors import Conflict

    job_id = add(state)
    with state.sessions() as s:
        assert queue.request_cancel(s, job_id).status == CANCELED
        assert queue.request_cancel(s, job_id).status == CANCELED  # idempotent
    assert queue.claim(state.sessions, "w") is None
    done = add(state)
    c = queue.claim(state.sessions, "w")
    assert c is not None
    queue.finish(state.sessions, c, SUCCEEDED, result={})
    with state.sessions() as s, pytest.raises(Conflict):
        queue.request_cancel(s, done)


def test_retry_then_fail_and_release_does_not_count(state: ServiceState) -> None:
    job_id = add(state, max_attempts=2)
    err = JobError(code="internal_error", message="boom")
    c = queue.claim(state.sessions, "w")
    assert c is not None
    queue.release(state.sessions, c)
    assert row(state, job_id).status == QUEUED and row(state, job_id).attempt == 0
    c = queue.claim(state.sessions, "w")
    assert c is not None and c.attempt == 1
    assert queue.retry_or_fail(state.sessions, c, err) == QUEUED
    c = queue.claim(state.sessions, "w")
    assert c is not None and c.attempt == 2
    assert queue.retry_or_fail(state.sessions, c, err) == FAILED
    r = row(state, job_id)
    assert r.status == FAILED and r.error == {"code": "internal_error", "message": "boom"}


def test_idempotent_submit(state: ServiceState) -> None:
    from service.errors import Invalid

    a = add(state, key="k")
    assert add(state, key="k") == a
    with pytest.raises(Invalid):
        add(state, key="k", params={"steps": 1})
    with state.sessions() as s:
        other, created = queue.submit(
            s,
            kind="pretrain",
            params={},
            max_attempts=3,
            body_hash=queue.request_hash({}),
            scope="another",
            key="k",
        )
        assert created and other.id != a  # keys are scoped


def _versions(state: ServiceState, job_id: str) -> int:
    with state.sessions() as s:
        return int(
            s.scalar(
                select(func.count())
                .select_from(LibraryVersion)
                .where(LibraryVersion.lineage["job_id"].as_string() == job_id)
            )
            or 0
        )


@pytest.mark.slow
def test_pretrain_registers_once_across_a_crash_after_registration(state: ServiceState) -> None:
    job_id = add(state)
    c = queue.claim(state.sessions, "w1")
    assert c is not None
    first = pretrain_job.run_pretrain(JobContext(c, state))  # registers ...
    assert first["created"] and _versions(state, job_id) == 1
    expire(state, job_id)  # ... and "dies" before it records success
    worker = Worker(state, "w2")
    assert worker.run_once() == SUCCEEDED
    r = row(state, job_id)
    assert r.status == SUCCEEDED and r.attempt == 2 and r.result is not None
    assert r.result["version"] == first["version"] and r.result["created"] is False
    assert _versions(state, job_id) == 1
    with state.sessions() as s:
        logs = list(s.scalars(select(JobEvent.message).where(JobEvent.job_id == job_id)))
    assert any("already registered by this job" in (m or "") for m in logs)


@pytest.mark.slow
def test_pretrain_resumes_from_a_trained_artifact(
    state: ServiceState, monkeypatch: pytest.MonkeyPatch
) -> None:
    job_id = add(state)
    real = kinds.register_fenced
    calls = {"n": 0}

    def crash_once(*a: Any, **kw: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("crash between training and registration")
        return real(*a, **kw)

    monkeypatch.setattr(kinds, "register_fenced", crash_once)
    worker = Worker(state, "w")
    assert worker.run_once() == QUEUED  # attempt 1 raised: re-queued
    assert worker.run_once() == SUCCEEDED
    r = row(state, job_id)
    assert r.attempt == 2 and r.result is not None and r.result["created"]
    assert _versions(state, job_id) == 1
    with state.sessions() as s:
        logs = [
            m or "" for m in s.scalars(select(JobEvent.message).where(JobEvent.job_id == job_id))
        ]
    assert any("resuming from the trained library" in m for m in logs)
    assert not any(m.startswith("pretraining CIC") and "attempt 2" in m for m in logs)
    assert sum(m.startswith("pretraining CIC") for m in logs) == 1  # trained once
    assert not (state.store.root / "jobs" / job_id).exists()  # scratch removed


def test_cancel_is_seen_by_the_runner(state: ServiceState) -> None:
    job_id = add(state, kind="pretrain")
    c = queue.claim(state.sessions, "w")
    assert c is not None
    seen = threading.Event()

    def body(ctx: JobContext) -> dict[str, Any]:
        for step in range(10_000):
            ctx.progress(step, 10_000)
            if ctx.should_stop():
                seen.set()
                raise InterruptedError
            threading.Event().wait(0.02)
        return {"finished": True}

    def cancel_soon() -> None:
        threading.Event().wait(0.3)
        with state.sessions() as s:
            queue.request_cancel(s, job_id)

    t = threading.Thread(target=cancel_soon)
    t.start()
    assert run_job(JobContext(c, state), {"pretrain": body}) == CANCELED
    t.join()
    r = row(state, job_id)
    assert seen.is_set() and r.status == CANCELED and r.progress_step is not None
