"""The Ray executor against a real local Ray cluster (``ray start --head`` on loopback, 2 CPUs)
and a real ``skillmatch worker`` with ``SKILLMATCH_EXECUTOR=ray``: a 3-seed sweep runs as three
Ray tasks and registers three versions; killing one Ray worker process mid-run re-runs that
seed only, nothing registered twice; a cancel stops the running Ray task; finetune, evaluate
and fit_dynamics jobs run as Ray tasks on a copy of their library."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.devserver import Process
from service.raycluster import LocalRayCluster, start_local_cluster
from tests.jobs.support import (
    FAST_FT,
    GOAL,
    all_events,
    pretrain_body,
    start_worker,
    versions_of,
    wait_for,
    wait_terminal,
)
from tests.jobs.test_workers import FLEET_HP
from tests.service.support import Databases, LiveServer, live_server, migrated

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def ray_cluster() -> Iterator[LocalRayCluster]:
    cluster = start_local_cluster(num_cpus=2)
    try:
        yield cluster
    finally:
        cluster.stop()


@pytest.fixture(scope="module")
def deployment(
    ray_cluster: LocalRayCluster,
    databases: Databases,
    tiny_library_path: Path,
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[tuple[LiveServer, Process]]:
    """A server without a worker, and one ``skillmatch worker`` that runs jobs on Ray; shared
    by the tests (each uses its own libraries and waits for its jobs to end)."""
    url = migrated(databases.new("sqlite", "ray"))
    data = tmp_path_factory.mktemp("ray") / "data"
    with live_server(data, url, tiny_library_path, SKILLMATCH_WORKER="false") as server:
        worker = start_worker(
            server.data_dir,
            url,
            "ray",
            lease_seconds=10.0,
            SKILLMATCH_EXECUTOR="ray",
            SKILLMATCH_WARM_CONTEXTS="false",
            **ray_cluster.env,
        )
        try:
            yield server, worker
        finally:
            worker.kill()


def sweep_body(library: str, steps: int, seeds: list[int], hp: dict[str, Any]) -> dict[str, Any]:
    body = pretrain_body(steps, library)
    del body["params"]["seed"]
    body["params"].update(seeds=seeds, hyperparameters=hp, resources={"num_cpus": 1})
    return body


def started_runs(c: httpx.Client, job_id: str, attempt: int | None = None) -> dict[int, Any]:
    """The Ray tasks the job's events say started: member index -> node (pid, node id)."""
    runs = {}
    for e in all_events(c, job_id, type="log"):
        node = e["data"].get("node") if e.get("data") else None
        if node and node.get("executor") == "ray" and (attempt in (None, e["attempt"])):
            runs[e["data"]["member"]] = node
    return runs


def trained_some(c: httpx.Client, job_id: str, member: int) -> bool:
    """A metric point of run ``member`` past its first updates reached the job."""
    points = all_events(c, job_id, type="metric")
    return any(p["data"].get("member") == member and p["data"]["step"] > 0 for p in points)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_a_sweep_runs_as_ray_tasks_and_a_killed_ray_worker_reruns_that_seed_only(
    deployment: tuple[LiveServer, Process],
) -> None:
    server, worker = deployment
    hp = {**FLEET_HP, "log_every": 2}
    with server.client() as c:
        job_id = c.post("/jobs", json=sweep_body("raykill", 2_000, [0, 1, 2], hp)).json()["id"]
        runs = wait_for(lambda: started_runs(c, job_id, attempt=1), 120, 0.1, "a Ray task")
        victim_index, victim = min(runs.items())
        wait_for(lambda: trained_some(c, job_id, victim_index), 120, 0.1, "its progress")
        os.kill(victim["pid"], 9)  # the Ray worker process running that seed, mid-run
        done = wait_terminal(c, job_id, 300)
        assert done["status"] == "succeeded", (done, worker.log()[-3000:])
        assert done["attempt"] == 2
        # Three Ray tasks in attempt 1, each registering its own version, not on this worker.
        assert len(started_runs(c, job_id, attempt=1)) == 3
        members = done["result"]["members"]
        assert done["result"]["executor"] == "ray"
        assert [m["member"]["seed"] for m in members] == [0, 1, 2]
        assert all(m["node"]["executor"] == "ray" and m["node"]["node_id"] for m in members)
        assert worker.proc.pid not in {m["node"]["pid"] for m in members}
        assert done["result"]["versions"] == [m["ref"] for m in members]
        versions = versions_of(c, "raykill")
        assert sorted(v["lineage"]["sweep"]["index"] for v in versions) == [0, 1, 2]  # once each
        by_index = {v["lineage"]["sweep"]["index"]: v for v in versions}
        assert by_index[victim_index]["lineage"]["attempt"] == 2  # re-run
        assert all(v["lineage"]["attempt"] == 1 for i, v in by_index.items() if i != victim_index)
        assert set(started_runs(c, job_id, attempt=2)) == {victim_index}  # only it ran again
        logs = [e["message"] for e in all_events(c, job_id, type="log")]
        assert any("the Ray task was lost" in m for m in logs), logs


def test_cancel_stops_the_running_ray_task(deployment: tuple[LiveServer, Process]) -> None:
    server, worker = deployment
    hp = {**FLEET_HP, "log_every": 2}
    with server.client() as c:
        body = sweep_body("raycancel", 200_000, [0], hp)
        job_id = c.post("/jobs", json=body).json()["id"]
        (node,) = wait_for(lambda: started_runs(c, job_id).values(), 120, 0.1, "the Ray task")
        assert alive(node["pid"])
        r = c.post(f"/jobs/{job_id}/cancel")
        assert r.status_code == 202, r.text
        done = wait_terminal(c, job_id, 120)
        assert done["status"] == "canceled", (done, worker.log()[-3000:])
        wait_for(lambda: not alive(node["pid"]), 60, 0.2, "the Ray worker process to stop")
        assert versions_of(c, "raycancel") == []


def test_finetune_evaluate_and_fit_dynamics_run_as_ray_tasks(
    deployment: tuple[LiveServer, Process],
) -> None:
    server, worker = deployment
    lib = "planar-default"
    bodies = {
        "evaluate": {
            "library": lib,
            "task": GOAL,
            "methods": ["irm_random", "random"],
            "seeds": 1,
            "budget": {"oracle_skills": 50, "spearman_skills": 20},
        },
        "finetune": {
            "library": lib,
            "task": GOAL,
            "skill": [0.1, 0.2, 0.3, 0.0],
            "steps": 1500,
            "hyperparameters": FAST_FT,
        },
        "fit_dynamics": {"library": lib, "steps": 30, "name": "ray-fit"},
    }
    with server.client() as c:
        answers = {k: c.post("/jobs", json={"kind": k, "params": p}) for k, p in bodies.items()}
        refused = [(r.status_code, r.text[-400:]) for r in answers.values() if not r.is_success]
        assert not refused, refused
        ids = {k: r.json()["id"] for k, r in answers.items()}
        jobs = {k: wait_terminal(c, i, 240) for k, i in ids.items()}
        for kind, job in jobs.items():
            assert job["status"] == "succeeded", (kind, job, worker.log()[-3000:])
            assert any(
                "started on Ray node" in e["message"] for e in all_events(c, ids[kind], type="log")
            )
        assert jobs["evaluate"]["result"]["node"]["executor"] == "ray"
        assert set(jobs["evaluate"]["result"]["methods"]) == {"irm_random", "random"}
        ft = jobs["finetune"]["result"]
        assert ft["node"]["executor"] == "ray" and ft["skill"] == [0.1, 0.2, 0.3, 0.0]
        assert ft["artifact"]["kind"] and len(ft["curve"]) >= 2
        assert all_events(c, ids["finetune"], type="metric")  # the curve reached the job
        assert versions_of(c, "ray-fit")[0]["lineage"]["job_id"] == ids["fit_dynamics"]
