"""Pretrain sweeps on the in-process executor (SQLite and PostgreSQL): one version per run,
each with lineage to the job, exactly once across a retry that re-runs only the missing run;
the params' limits."""

from __future__ import annotations

from typing import Any

import pytest
from pydantic import ValidationError
from sqlalchemy import select

from service.db.models import LibraryVersion
from service.jobs import executors, queue
from service.jobs.models import QUEUED, SUCCEEDED, JobEvent
from service.jobs.pretrain_params import MAX_SWEEP, PretrainParams
from service.jobs.worker import Worker
from service.state import ServiceState
from tests.jobs.support import TINY_HP
from tests.jobs.test_queue import add, row

LEASE = 5.0  # the state fixture's (tests/jobs/conftest.py)
SWEEP = {
    "steps": 1024,
    "library": "sweep",
    "env": "planar",
    "skill_dim": 4,
    "seeds": [3, 4],
    "grid": {"temperature": [0.5, 1.0]},
    "hyperparameters": TINY_HP,
}


def _lineages(state: ServiceState, job_id: str) -> list[dict[str, Any]]:
    with state.sessions() as s:
        rows = s.scalars(
            select(LibraryVersion.lineage).where(
                LibraryVersion.lineage["job_id"].as_string() == job_id
            )
        )
        return [dict(r) for r in rows]


def test_sweep_members_are_seeds_times_grid() -> None:
    p = PretrainParams.model_validate(SWEEP)
    members = p.members()
    assert [(m.seed, m.overrides["temperature"]) for m in members] == [
        (3, 0.5),
        (3, 1.0),
        (4, 0.5),
        (4, 1.0),
    ]
    cfgs = [p.config(member=m) for m in members]
    assert [(c.seed, c.temperature) for c in cfgs] == [(3, 0.5), (3, 1.0), (4, 0.5), (4, 1.0)]


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"seed": 1}, "seed or seeds"),
        ({"seeds": [1, 1]}, "distinct"),
        ({"grid": {"nope": [1]}}, "not a hyperparameter"),
        ({"grid": {"lr": [0.5, 2.0]}}, "'lr' value 2.0"),
        (
            {"grid": {"temperature": [1.0]}, "hyperparameters": {**TINY_HP, "temperature": 1}},
            "also",
        ),
        ({"grid": {"lr": [0.1], "tau": [0.1], "gamma": [0.9]}}, "1 to 2"),
        ({"seeds": list(range(MAX_SWEEP)), "grid": {"lr": [0.1, 0.2]}}, "at most"),
        ({"algo": "dads", "grid": {"temperature": [1.0]}}, "CIC only"),
    ],
)
def test_sweep_params_refused(change: dict[str, Any], needle: str) -> None:
    with pytest.raises(ValidationError, match=needle):
        PretrainParams.model_validate({**SWEEP, **change})


@pytest.mark.slow
def test_sweep_registers_each_run_once_and_a_retry_reruns_only_the_missing_one(
    state: ServiceState, monkeypatch: pytest.MonkeyPatch
) -> None:
    job_id = add(state, params={**SWEEP, "grid": None, "seeds": [3, 4, 5]})
    real = executors.train_library
    trained: list[int] = []

    def lose_seed_4_once(cfg: Any, *a: Any, **kw: Any) -> Any:
        if cfg.seed == 4 and 4 not in trained:
            trained.append(4)
            raise RuntimeError("the run was lost")
        trained.append(cfg.seed)
        return real(cfg, *a, **kw)

    monkeypatch.setattr(executors, "train_library", lose_seed_4_once)
    worker = Worker(state, "w")
    assert worker.run_once() == QUEUED  # seed 3 registered, seed 4 lost: re-queued
    assert sorted(lin["sweep"]["seed"] for lin in _lineages(state, job_id)) == [3]
    assert worker.run_once() == SUCCEEDED
    assert trained == [3, 4, 4, 5]  # seed 3 not trained again
    r = row(state, job_id)
    assert r.result is not None and r.result["sweep"] and r.result["executor"] == "inprocess"
    members = r.result["members"]
    assert [m["member"]["seed"] for m in members] == [3, 4, 5]
    assert [m["created"] for m in members] == [False, True, True]  # 3 came from attempt 1
    assert len({m["digest"] for m in members}) == 3
    assert r.result["versions"] == [m["ref"] for m in members]
    lineages = _lineages(state, job_id)
    assert sorted(lin["sweep"]["index"] for lin in lineages) == [0, 1, 2]  # once each
    assert all(lin["node"]["executor"] == "inprocess" for lin in lineages)
    with state.sessions() as s:
        points = [
            e.data
            for e in s.scalars(select(JobEvent).where(JobEvent.job_id == job_id))
            if e.type == "metric"
        ]
    assert points and {p["member"] for p in points} >= {0, 1, 2}
    assert not (state.store.root / "jobs" / job_id).exists()
    job = queue.claim(state.sessions, "w")  # nothing left
    assert job is None


def test_single_run_result_keeps_its_shape(state: ServiceState) -> None:
    job_id = add(state, params={**SWEEP, "seeds": None, "grid": None, "seed": 0, "steps": 512})
    assert Worker(state, "w").run_once() == SUCCEEDED
    r = row(state, job_id)
    assert r.result is not None
    assert r.result["ref"] == "sweep@1" and r.result["created"] and "members" not in r.result
    assert r.result["node"]["executor"] == "inprocess"
    (lineage,) = _lineages(state, job_id)
    assert "sweep" not in lineage
