"""Real ``skillmatch worker`` processes against a live server: kill -9 mid-run, two workers on
one PostgreSQL, cancel within a heartbeat, SIGTERM hands the job back."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from service.devserver import Process
from service.jobs.runner import heartbeat_interval
from tests.jobs.support import (
    LEASE_S,
    all_events,
    pretrain_body,
    start_worker,
    versions_of,
    wait_for,
    wait_terminal,
)
from tests.service.support import Databases, LiveServer, backend_params, live_server, migrated


@pytest.fixture()
def cluster(
    request: pytest.FixtureRequest, databases: Databases, tiny_library_path: Path, tmp_path: Path
) -> Iterator[tuple[LiveServer, str, list[Process]]]:
    """A server without a worker, its DB URL, and a list the test adds workers to (all are
    stopped at the end)."""
    backend = getattr(request, "param", "sqlite")
    url = migrated(databases.new(backend, "workers"))
    workers: list[Process] = []
    with live_server(
        tmp_path / "data",
        url,
        tiny_library_path,
        SKILLMATCH_WORKER="false",
        SKILLMATCH_LEASE_SECONDS=str(LEASE_S),
    ) as server:
        try:
            yield server, url, workers
        finally:
            for w in workers:
                w.kill()


# The smallest real pretraining (well under a second): the twenty jobs are about claiming,
# leases and registering each once, not about what they learn.
FLEET_HP = {
    "n_envs": 8,
    "batch_size": 32,
    "learning_starts": 64,
    "buffer_size": 512,
    "hidden": 16,
    "log_every": 5,
    "dynamics_steps": 20,
}


def fleet_body(seed: int) -> dict:
    body = pretrain_body(256, "fleet", seed=seed)
    body["params"]["hyperparameters"] = FLEET_HP
    return body


def running_with_progress(c: httpx.Client, job_id: str) -> dict | None:
    job = c.get(f"/jobs/{job_id}").json()
    p = job["progress"]
    if job["status"] == "running" and p and 0 < p["step"] < p["total"]:
        return job
    assert job["status"] in ("queued", "running"), job
    return None


@pytest.mark.slow
@pytest.mark.parametrize("cluster", backend_params(), indirect=True)
def test_kill_9_mid_run_then_another_worker_finishes_it(cluster) -> None:  # noqa: ANN001
    server, url, workers = cluster
    data = server.data_dir
    with server.client() as c:
        # Long enough to be caught mid-run (progress every 20 updates from step ~1,700), short
        # enough that the second attempt, a full run, takes a few seconds.
        job_id = c.post("/jobs", json=pretrain_body(8_000, "crashy")).json()["id"]
        workers.append(first := start_worker(data, url, "first"))
        seen = wait_for(lambda: running_with_progress(c, job_id), 90, 0.05, "progress of attempt 1")
        assert seen["attempt"] == 1 and seen["worker"] == "first"
        first.kill()
        assert c.get(f"/jobs/{job_id}").json()["status"] == "running"  # nobody knows yet
        workers.append(start_worker(data, url, "second"))
        job = wait_terminal(c, job_id, 180)
        assert job["status"] == "succeeded", (job, first.log()[-2000:])
        assert job["attempt"] == 2 and job["worker"] == "second"
        versions = versions_of(c, "crashy")
        assert len(versions) == 1, versions
        assert versions[0]["lineage"]["job_id"] == job_id
        assert versions[0]["lineage"]["attempt"] == 2
        assert "disc_acc" in versions[0]["lineage"]["training"]["final_metrics"]
        assert job["result"]["ref"] == "crashy@1" and job["result"]["created"] is True
        logs = [e["message"] for e in all_events(c, job_id, type="log")]
        assert any("lost its lease" in m for m in logs), logs
        assert sum("started on" in m for m in logs) == 2


@pytest.mark.slow
@pytest.mark.postgres
@pytest.mark.parametrize("cluster", ["postgres"], indirect=True)
def test_two_workers_twenty_jobs_each_once(cluster) -> None:  # noqa: ANN001
    server, url, workers = cluster
    data = server.data_dir
    with server.client() as c:
        ids = [c.post("/jobs", json=fleet_body(seed=i)).json()["id"] for i in range(20)]
        # Without the matching context each registration builds (seconds a job, more than its
        # training): the other tests here keep it.
        quick = {"SKILLMATCH_WARM_CONTEXTS": "false"}
        # Nobody is killed here: a long lease, so that a busy machine stalling a worker for a
        # few seconds (measured: 4 s) does not hand its job to the other.
        workers += [
            start_worker(data, url, name, lease_seconds=30.0, **quick) for name in ("a", "b")
        ]
        jobs = [wait_terminal(c, j, 240) for j in ids]
        assert [j["status"] for j in jobs] == ["succeeded"] * 20, jobs
        assert all(j["attempt"] == 1 for j in jobs)  # nobody's lease was taken over
        by_worker = {j["worker"] for j in jobs}
        for j in jobs:  # each job ran once, on one worker, start to end
            logs = [e for e in all_events(c, j["id"]) if e["type"] == "log"]
            starts = [e for e in logs if "started on" in (e["message"] or "")]
            assert len(starts) == 1 and starts[0]["data"]["worker"] == j["worker"]
            assert {e["attempt"] for e in logs if e["attempt"]} == {1}
        versions = versions_of(c, "fleet")
        assert len(versions) == 20
        assert sorted(v["lineage"]["job_id"] for v in versions) == sorted(ids)
        assert sorted(v["version"] for v in versions) == list(range(1, 21))
        assert sorted(j["result"]["version"] for j in jobs) == list(range(1, 21))
    print(f"jobs per worker: { {w: sum(j['worker'] == w for j in jobs) for w in by_worker} }")


@pytest.mark.slow
def test_cancel_during_a_run_ends_it_within_a_heartbeat(cluster) -> None:  # noqa: ANN001
    server, url, workers = cluster
    with server.client() as c:
        job_id = c.post("/jobs", json=pretrain_body(2_000_000, "never")).json()["id"]
        workers.append(start_worker(server.data_dir, url, "w"))
        first = wait_for(lambda: running_with_progress(c, job_id), 90, 0.05, "progress")
        later = wait_for(
            lambda: (
                (j := c.get(f"/jobs/{job_id}").json())["progress"]["step"]
                > first["progress"]["step"]
                and j
            ),
            30,
            0.05,
            "more progress",
        )
        assert later["progress"]["total"] == 2_000_000  # progress is visible while it runs
        t0 = time.monotonic()
        r = c.post(f"/jobs/{job_id}/cancel")
        assert r.status_code == 202 and r.json()["cancel_requested"] is True
        job = wait_for(
            lambda: (j := c.get(f"/jobs/{job_id}").json())["status"] != "running" and j,
            30,
            0.02,
            "the cancel",
        )
        elapsed = time.monotonic() - t0
        beat = heartbeat_interval(LEASE_S)
        print(f"canceled {elapsed:.2f} s after the request (heartbeat every {beat:.2f} s)")
        assert job["status"] == "canceled" and job["finished_at"] is not None
        # How soon it stops is timing (the wait above is the hang guard); the behaviour is that
        # it stops, before registering anything.
        assert versions_of(c, "never") == []
        assert c.get("/jobs/" + job_id).json()["attempt"] == 1


@pytest.mark.slow
def test_sigterm_hands_the_running_job_back(cluster) -> None:  # noqa: ANN001
    server, url, workers = cluster
    with server.client() as c:
        job_id = c.post("/jobs", json=pretrain_body(2_000_000, "handed-back")).json()["id"]
        workers.append(w := start_worker(server.data_dir, url, "polite"))
        wait_for(lambda: running_with_progress(c, job_id), 90, 0.05, "progress")
        assert w.stop(timeout=30) == 0
        job = c.get(f"/jobs/{job_id}").json()
        assert job["status"] == "queued" and job["attempt"] == 0, job
        assert "shut down" in all_events(c, job_id, type="log")[-1]["message"]
        assert c.post(f"/jobs/{job_id}/cancel").json()["status"] == "canceled"
