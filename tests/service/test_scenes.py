"""Waypoint tasks in an obstacle scene through the service: a fetch_push library, the Fetch
Barrier task (30 pushes per waypoint, above the pretraining horizon of 10), the model metric
imagining from the scene's block start; refused scenes are 422s naming the problem."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.conftest import built_once, train_tiny_mujoco
from tests.jobs.support import wait_terminal
from tests.service.support import LiveServer, live_server, migrated
from trainer.envs import SCENES, scene_start
from trainer.pipelines.train_library import make_config

TINY_PUSH = dict(
    n_envs=4, batch_size=32, buffer_size=2_000, hidden=32, log_every=10, dynamics_steps=20
)


@pytest.fixture(scope="module")
def push_library(tmp_path_factory: pytest.TempPathFactory) -> Path:
    def build(out: Path) -> Path:
        cfg = make_config(
            "cic", "fetch_push", steps=24, learning_starts=8, updates_per_iter=2.0, **TINY_PUSH
        )
        return train_tiny_mujoco(cfg, out / "push")

    return built_once(tmp_path_factory, "tiny-push-cic", build)


@pytest.fixture(scope="module")
def client(push_library: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[httpx.Client]:
    data = tmp_path_factory.mktemp("scenes")
    url = migrated(f"sqlite:///{data / 'db.sqlite'}")
    server: LiveServer
    with (
        live_server(data / "data", url, push_library, SKILLMATCH_WORKER="true") as server,
        server.client() as c,
    ):
        yield c


def _library(c: httpx.Client) -> str:
    return str(c.get("/libraries").json()["items"][0]["name"])


def _select(c: httpx.Client, **extra: object) -> httpx.Response:
    body = {
        "library": _library(c),
        "task": SCENES["barrier"].task("hard"),
        "method": "random",
        "metric": "imagined",
        "budget": {"n_candidates": 16},
        **extra,
    }
    return c.post("/select", json=body)


def test_a_barrier_task_selects_a_sequence_from_the_scene_start(client: httpx.Client) -> None:
    r = _select(client, scene="barrier")
    assert r.status_code == 200, r.text
    sel = r.json()
    assert sel["scene"] == "barrier" and len(sel["skills"]) == 3
    assert [s["steps"] for s in sel["skills"]] == [30, 30, 30]
    assert all(s["imagined_return"] is not None for s in sel["skills"])
    plain = _select(client)  # without the scene: 30 pushes are above the horizon
    assert plain.status_code == 422 and plain.json()["error"]["code"] == "invalid_steps"
    again = client.get(f"/selections/{sel['id']}").json()
    assert again["scene"] == "barrier"
    png = client.get(sel["landscape_url"], params={"segment": 1, "resolution": 8})
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"


def test_refused_scenes_name_the_problem(client: httpx.Client) -> None:
    r = _select(client, scene="maze")
    assert r.status_code == 422 and "scene" in r.text
    with pytest.raises(ValueError, match="layout of fetch_push, not of planar"):
        scene_start("planar", "barrier")


SHORT_BARRIER = {
    "waypoints": [
        {"goal": {"feature": "block_xy", "target": [1.31, 0.6]}, "steps": 4},
        {"goal": {"feature": "block_xy", "target": [1.31, 0.9]}, "steps": 4},
    ]
}


def test_an_evaluate_job_runs_a_waypoint_task_in_the_scene(client: httpx.Client) -> None:
    params = {
        "library": _library(client),
        "task": SHORT_BARRIER,
        "scene": "barrier",
        "methods": ["irm_seq", "env_seq", "random"],
        "seeds": 1,
        "budget": {"random_sequences": 2, "oracle_per_segment": 2},
    }
    r = client.post("/jobs", json={"kind": "evaluate", "params": params})
    assert r.status_code == 202, r.text
    job = wait_terminal(client, r.json()["id"], 180)
    assert job["status"] == "succeeded", job
    res = job["result"]
    assert res["scene"] == "barrier" and res["segments"] == 2
    assert set(res["methods"]) == {"irm_seq", "env_seq", "random"}
    assert res["methods"]["env_seq"]["env_steps"] == 2 * 5 * 4  # N = 10 / 2 per segment
    assert res["methods"]["irm_seq"]["env_steps"] == 0


@pytest.mark.parametrize(
    ("change", "code"),
    [
        ({"methods": ["irm_cem"]}, "invalid_methods"),
        ({"task": {"goal": {"feature": "block_xy", "target": [1.3, 0.6]}}}, "invalid_scene"),
        (
            {
                "task": {"goal": {"feature": "block_xy", "target": [1.3, 0.6]}},
                "scene": None,
                "methods": ["env_seq"],
            },
            "invalid_methods",
        ),
    ],
)
def test_evaluate_jobs_refuse_mismatched_methods_and_scenes(
    client: httpx.Client, change: dict[str, object], code: str
) -> None:
    params = {"library": _library(client), "task": SHORT_BARRIER, "scene": "barrier", **change}
    r = client.post("/jobs", json={"kind": "evaluate", "params": params})
    assert r.status_code == 422 and r.json()["error"]["code"] == code, r.text
