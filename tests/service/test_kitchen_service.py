"""A Franka Kitchen library through the service like any other: it registers, serves /select
for the paper's tasks (EPIC and the imagined metric), runs an evaluate job, and its pages draw
the skill atlas; a task over a feature the discriminator does not see is a 422 naming it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.jobs.support import wait_terminal
from tests.service.support import live_server, migrated
from trainer.envs.kitchen import KITCHEN_TASKS

PNG = b"\x89PNG"


@pytest.fixture(scope="module")
def client(
    tiny_kitchen_library: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[httpx.Client]:
    data = tmp_path_factory.mktemp("kitchen")
    url = migrated(f"sqlite:///{data / 'db.sqlite'}")
    with (
        live_server(data / "data", url, tiny_kitchen_library, SKILLMATCH_WORKER="true") as server,
        server.client() as c,
    ):
        yield c


def _library(c: httpx.Client) -> dict:
    items = c.get("/libraries").json()["items"]
    assert len(items) == 1
    return dict(items[0])


def _select(c: httpx.Client, task: dict, **extra: object) -> httpx.Response:
    body = {
        "library": _library(c)["name"],
        "task": task,
        "method": "random",
        "budget": {"n_candidates": 32},
        **extra,
    }
    return c.post("/select", json=body)


@pytest.mark.parametrize("metric", ["epic", "imagined"])
def test_the_paper_tasks_select_a_skill(client: httpx.Client, metric: str) -> None:
    version = client.get(f"/libraries/{_library(client)['name']}/versions/1").json()
    assert (version["env"], version["skill_dim"]) == ("franka_kitchen", 2)
    for name, task in KITCHEN_TASKS.items():
        r = _select(client, task, metric=metric)
        assert r.status_code == 200, (name, r.text)
        sel = r.json()
        assert sel["metric"] == metric and sel["env_samples"] == 0
        z = sel["skill"]
        assert len(z) == 2 and all(0.0 <= v <= 1.0 for v in z)
        if metric == "imagined":  # scored inside the library's model of the kitchen
            assert sel["imagined_return"] is not None


def test_a_feature_the_discriminator_does_not_see_is_a_422(client: httpx.Client) -> None:
    r = _select(client, {"goal": {"feature": "microwave", "target": [-0.75]}})
    assert r.status_code == 422, r.text
    assert "microwave" in r.text


def test_an_evaluate_job_compares_methods_on_a_kitchen_task(client: httpx.Client) -> None:
    params = {
        "library": _library(client)["name"],
        "task": KITCHEN_TASKS["light_switch"],
        "methods": ["irm_random", "env_rollout", "random"],
        "seeds": 1,
        "budget": {"oracle_skills": 10, "spearman_skills": 10, "env_rollout_skills": 2},
    }
    r = client.post("/jobs", json={"kind": "evaluate", "params": params})
    assert r.status_code == 202, r.text
    job = wait_terminal(client, r.json()["id"], 300)
    assert job["status"] == "succeeded", job
    methods = job["result"]["methods"]
    assert set(methods) == {"irm_random", "env_rollout", "random"}
    assert (
        methods["env_rollout"]["env_steps"] == 2 * 100 and methods["irm_random"]["env_steps"] == 0
    )


def test_the_version_page_draws_the_skill_atlas(client: httpx.Client) -> None:
    lib = _library(client)
    page = client.get(f"/ui/libraries/{lib['name']}/versions/1")
    assert page.status_code == 200 and "franka_kitchen" in page.text
    png = client.get(f"/ui/libraries/{lib['name']}/versions/1/atlas.png")
    assert png.status_code == 200 and png.content.startswith(PNG)
