"""/jobs over HTTP against a live server: validation, idempotency, lists, events, cancel;
and evaluate / finetune jobs run end to end by ``serve``'s in-process worker."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from functools import partial
from pathlib import Path

import httpx
import pytest
import torch

from tests.jobs.support import FAST_FT, GOAL, all_events, pretrain_body, wait_for, wait_terminal
from tests.service.support import TOKEN, Databases, LiveServer, assert_error, fresh_live_server
from trainer.agents.rollout import episode_returns, rollout_skills
from trainer.library.format import load_library
from trainer.spec import compile_task

OTHER_TOKEN = "another-token-9876543210"
LIB = "planar-default"
ServerFactory = Callable[..., AbstractContextManager[LiveServer]]


@pytest.fixture(scope="module")
def sqlite_server(
    databases: Databases, tiny_library_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> ServerFactory:
    """``with sqlite_server(tag, **settings) as s``: a live server with the tiny library on a
    fresh SQLite database."""
    return partial(
        fresh_live_server,
        backend="sqlite",
        databases=databases,
        library_path=tiny_library_path,
        tmp_path_factory=tmp_path_factory,
    )


@pytest.fixture(scope="module")
def idle_server(sqlite_server: ServerFactory) -> Iterator[LiveServer]:
    """No worker: submitted jobs stay queued."""
    with sqlite_server("jobs-idle", SKILLMATCH_TOKENS=f"{TOKEN},{OTHER_TOKEN}") as s:
        yield s


@pytest.fixture(scope="module")
def c(idle_server: LiveServer) -> Iterator[httpx.Client]:
    with idle_server.client() as client:
        yield client


def evaluate_body(**params: object) -> dict:
    return {
        "kind": "evaluate",
        "params": {
            "library": LIB,
            "task": GOAL,
            "methods": ["irm_cem", "random"],
            "seeds": 1,
            **params,
        },
    }


def test_submit_returns_202_and_a_queued_job(c: httpx.Client) -> None:
    r = c.post("/jobs", json=evaluate_body())
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["status"] == "queued" and job["attempt"] == 0 and job["kind"] == "evaluate"
    assert r.headers["location"] == f"/jobs/{job['id']}"
    assert job["params"]["library_version"]["ref"] == f"{LIB}@1"  # pinned
    assert job["progress"] is None and job["result"] is None and job["error"] is None
    assert c.get(f"/jobs/{job['id']}").json()["id"] == job["id"]
    ev = c.get(job["events_url"]).json()
    assert ev["items"][0]["message"] == "evaluate job queued" and not ev["has_more"]


def test_writes_need_a_token(idle_server: LiveServer) -> None:
    with idle_server.client(token=None) as anon:
        assert_error(anon.post("/jobs", json=evaluate_body()), 401)
        assert anon.get("/jobs").status_code == 200


@pytest.mark.parametrize(
    ("body", "status", "code", "needle"),
    [
        (
            pretrain_body(1000, "x") | {"params": {"env": "mars"}},
            422,
            "validation_error",
            "unknown env 'mars'",
        ),
        (
            {"kind": "pretrain", "params": {"steps": 10**12}},
            422,
            "validation_error",
            "less than or equal to 5000000",
        ),
        (
            {"kind": "finetune", "params": {"library": LIB, "task": GOAL, "steps": 2_000_000}},
            422,
            "validation_error",
            "1000000",
        ),
        (
            {"kind": "pretrain", "params": {"hyperparameters": {"threads": 64}}},
            422,
            "validation_error",
            "threads",
        ),
        ({"kind": "train"}, 422, "validation_error", "kind"),
        (evaluate_body(task={"reward": "-dist(pos, [1, 2]"}), 422, "spec_error", "ends too early"),
        (evaluate_body(task={"reward": "-dist(poss, [1, 2])"}), 422, "spec_error", "pos"),
        (
            {
                "kind": "finetune",
                "params": {
                    "library": LIB,
                    "task": {
                        "waypoints": [
                            {"reward": "-dist(pos, [50, 0])", "steps": 50},
                            {"reward": "-dist(pos, [0, 50])", "steps": 50},
                        ]
                    },
                },
            },
            422,
            "invalid_task",
            "waypoints",
        ),
        (
            {"kind": "finetune", "params": {"library": "nope", "task": GOAL}},
            404,
            "library_not_found",
            "nope",
        ),
        (
            {"kind": "finetune", "params": {"library": LIB, "task": GOAL, "skill": [0.5]}},
            422,
            "invalid_skill",
            "4",
        ),
        (
            {"kind": "finetune", "params": {"library": LIB, "task": GOAL, "skill": [2, 0, 0, 0]}},
            422,
            "invalid_skill",
            "support",
        ),
        (
            {
                "kind": "finetune",
                "params": {"library": LIB, "task": GOAL, "method": "cem", "skill": [0.5] * 4},
            },
            422,
            "validation_error",
            "either",
        ),
        (evaluate_body(methods=["magic"]), 422, "validation_error", "methods"),
        (evaluate_body(seeds=100), 422, "validation_error", "seeds"),
        (
            evaluate_body(sampling={"n_pearson": 4096, "n_canonical": 4096}),
            422,
            "invalid_sampling",
            "at most",
        ),
    ],
)
def test_invalid_bodies(c: httpx.Client, body: dict, status: int, code: str, needle: str) -> None:
    err = assert_error(c.post("/jobs", json=body), status, code)
    assert needle in err["message"] or needle in str(err["detail"]), err


def test_spec_error_has_the_span(c: httpx.Client) -> None:
    err = assert_error(
        c.post("/jobs", json=evaluate_body(task={"reward": "-dist(pos, [1, 2]"})), 422, "spec_error"
    )
    assert err["detail"]["span"] == [17, 17] and err["detail"]["location"] == "reward"
    assert "(at position 17)" in err["message"]


def test_idempotency_key(idle_server: LiveServer, c: httpx.Client) -> None:
    body = evaluate_body(seeds=2)
    h = {"Idempotency-Key": "evaluate-once-123"}
    first = c.post("/jobs", json=body, headers=h)
    again = c.post("/jobs", json=body, headers=h)
    assert first.status_code == again.status_code == 202
    assert again.json()["id"] == first.json()["id"]
    assert again.headers["idempotent-replayed"] == "true"
    assert "idempotent-replayed" not in first.headers
    # the same body spelled differently (defaults explicit) is the same request
    explicit = {**body, "max_attempts": 3}
    assert c.post("/jobs", json=explicit, headers=h).json()["id"] == first.json()["id"]
    err = assert_error(
        c.post("/jobs", json=evaluate_body(seeds=3), headers=h), 422, "idempotency_key_reused"
    )
    assert err["detail"]["job_id"] == first.json()["id"]
    with idle_server.client(token=OTHER_TOKEN) as other:  # keys are scoped per token
        r = other.post("/jobs", json=body, headers=h)
        assert r.status_code == 202 and r.json()["id"] != first.json()["id"]
    assert_error(c.post("/jobs", json=body, headers={"Idempotency-Key": "x" * 201}), 422)


def test_list_paginates_and_filters(c: httpx.Client) -> None:
    ids = [
        c.post("/jobs", json=pretrain_body(2048, "listed", seed=i)).json()["id"] for i in range(5)
    ]
    seen: list[str] = []
    cursor = None
    while True:
        page = c.get(
            "/jobs",
            params={"limit": 2, "kind": "pretrain", **({"cursor": cursor} if cursor else {})},
        ).json()
        assert len(page["items"]) <= 2
        seen += [j["id"] for j in page["items"]]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert [i for i in seen if i in ids] == ids[::-1]  # newest first, each once
    assert len(seen) == len(set(seen))
    assert all(j["kind"] == "pretrain" for j in c.get("/jobs?kind=pretrain").json()["items"])
    assert c.get("/jobs?status=succeeded").json()["items"] == []
    assert_error(c.get("/jobs?status=bogus"), 422)
    assert_error(c.get("/jobs?cursor=garbage"), 422, "invalid_cursor")


def test_cancel_a_queued_job_and_404s(c: httpx.Client) -> None:
    job = c.post("/jobs", json=pretrain_body(2048, "canceled")).json()
    r = c.post(f"/jobs/{job['id']}/cancel")
    assert r.status_code == 202 and r.json()["status"] == "canceled"
    assert r.json()["finished_at"] is not None
    assert c.post(f"/jobs/{job['id']}/cancel").json()["status"] == "canceled"
    assert_error(c.get("/jobs/nope"), 404, "job_not_found")
    assert_error(c.get("/jobs/nope/events"), 404, "job_not_found")
    assert_error(c.post("/jobs/nope/cancel"), 404, "job_not_found")


# --- the in-process worker of `serve` ---------------------------------------------------------


@pytest.fixture(scope="module")
def busy_server(sqlite_server: ServerFactory) -> Iterator[LiveServer]:
    """With ``serve``'s in-process worker."""
    with sqlite_server("jobs-busy", SKILLMATCH_WORKER="true", SKILLMATCH_LEASE_SECONDS="3") as s:
        yield s


def test_evaluate_job_stores_the_comparison_table(busy_server: LiveServer) -> None:
    with busy_server.client() as c:
        body = evaluate_body(
            methods=["irm_cem", "irm_random", "grid", "random"],
            budget={"oracle_skills": 200, "spearman_skills": 50},
        )
        job = wait_terminal(c, c.post("/jobs", json=body).json()["id"])
        assert job["status"] == "succeeded", job
        assert job["progress"] == {"step": 4, "total": 4} and job["attempt"] == 1
        table = job["result"]["methods"]
        assert set(table) == {"irm_cem", "irm_random", "grid", "random"}
        assert table["grid"]["env_steps"] == 2000 and table["irm_cem"]["env_steps"] == 0
        assert job["result"]["oracle"]["skills_swept"] == 200
        metrics = all_events(c, job["id"], type="metric")
        assert [m["data"]["method"] for m in metrics] == list(table)


def test_finetune_job_curve_rises_from_the_zero_shot_return(
    busy_server: LiveServer, tiny_library_path: Path
) -> None:
    lib = load_library(tiny_library_path)
    reward = compile_task(GOAL, lib.env.matching_schema).segments[0].reward
    z = torch.rand(64, lib.skill_dim, generator=torch.Generator().manual_seed(0))
    rets = episode_returns(rollout_skills(lib.actor, lib.env, z), [reward], [lib.env.horizon])
    poor = [float(x) for x in z[int(rets.argmin())]]
    zero_shot = float(rets.min())
    body = {
        "kind": "finetune",
        "params": {
            "library": LIB,
            "task": GOAL,
            "skill": poor,
            "steps": 6000,
            "seed": 0,
            "hyperparameters": FAST_FT,
        },
    }
    with busy_server.client() as c:
        job_id = c.post("/jobs", json=body).json()["id"]
        # the curve streams as events while it runs: read it incrementally
        points: list[dict] = []
        after = None

        def poll() -> bool:
            nonlocal after
            page = c.get(
                f"/jobs/{job_id}/events",
                params={"type": "metric", **({"after": after} if after else {})},
            ).json()
            points.extend(page["items"])
            after = page["next_after"]
            return c.get(f"/jobs/{job_id}").json()["status"] in ("succeeded", "failed")

        wait_for(poll, 120, 0.3, "the finetune job")
        poll()
        job = c.get(f"/jobs/{job_id}").json()
        assert job["status"] == "succeeded", job
        res = job["result"]
        assert res["selection"]["method"] == "explicit" and res["skill"] == pytest.approx(poor)
        assert res["zero_shot_return"] == pytest.approx(zero_shot, rel=1e-5)
        assert res["curve"][0] == {"step": 0, "eval_return": res["zero_shot_return"]}
        assert res["final_return"] > res["zero_shot_return"] + 0.1 * abs(zero_shot), res["curve"]
        assert [p["data"]["step"] for p in points] == [p["step"] for p in res["curve"]]
        assert [p["data"]["eval_return"] for p in points] == pytest.approx(
            [p["eval_return"] for p in res["curve"]]
        )
        assert len(res["artifact"]["digest"]) == 64
        # in the store under its digest; the server's paths are not in the result
        assert "path" not in res["artifact"]
        assert (busy_server.artifact_dir / res["artifact"]["digest"]).is_dir()
        logs = [e["message"] for e in all_events(c, job_id, type="log")]
        assert any(m.startswith("zero-shot return") for m in logs)


def test_finetune_job_selects_z_with_irm(busy_server: LiveServer) -> None:
    body = {
        "kind": "finetune",
        "params": {
            "library": LIB,
            "task": GOAL,
            "method": "random",
            "steps": 1000,
            "hyperparameters": FAST_FT,
        },
    }
    with busy_server.client() as c:
        job = wait_terminal(c, c.post("/jobs", json=body).json()["id"])
        assert job["status"] == "succeeded", job
        sel = job["result"]["selection"]
        assert sel["method"] == "random" and sel["epic_loss"] is not None
        assert sel["env_samples"] == 0 and job["result"]["skill"] == sel["skill"]
