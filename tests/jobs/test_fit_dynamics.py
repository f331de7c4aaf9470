"""fit_dynamics jobs over HTTP: the submit-time checks (404, 409, 422), and jobs run by
``serve``'s in-process worker that register a new version whose lineage names its parent."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.jobs.support import all_events, wait_terminal
from tests.service.support import LiveServer, assert_error, library_tar, server_fixture, upload
from trainer.library.format import DYNAMICS

LIB = "planar-default"  # the tiny CIC library (format 2, with transitions and a model)
STEPS = 40  # per ensemble member: about a second


server = server_fixture(
    "fit-dynamics", "tiny_library_path", SKILLMATCH_WORKER="true", SKILLMATCH_LEASE_SECONDS="3"
)


@pytest.fixture(scope="module")
def c(server: LiveServer) -> Iterator[httpx.Client]:
    with server.client() as client:
        yield client


def fit_body(**params: object) -> dict:
    return {"kind": "fit_dynamics", "params": {"library": f"{LIB}@1", "steps": STEPS, **params}}


def register(c: httpx.Client, name: str, path: Path) -> None:
    r = upload(c, name, library_tar(path))
    assert r.status_code == 201, r.text


def test_submit_refuses_what_cannot_be_fitted(
    c: httpx.Client, tiny_library_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    from tests.trainer.conftest import format1_copy

    tmp = tmp_path_factory.mktemp("fit-refused")
    register(c, "tiny-old", format1_copy(tiny_library_path, tmp / "old"))
    for body, status, code, needle in (
        (fit_body(library="nope"), 404, "library_not_found", "nope"),
        (fit_body(library="tiny-old@1"), 409, "transitions_missing", "pretrain it again"),
        (fit_body(steps=10**6), 422, "validation_error", "50000"),
        (fit_body(steps=0), 422, "validation_error", "steps"),
        (fit_body(name="Not A Name"), 422, "validation_error", "name"),
        (fit_body(library=LIB, alias="x"), 422, "validation_error", "alias"),
    ):
        err = assert_error(c.post("/jobs", json=body), status, code)
        assert needle in err["message"] or needle in str(err["detail"]), err
    assert c.get("/jobs", params={"kind": "fit_dynamics"}).json()["items"] == []


def test_job_registers_a_new_version_with_its_parent(c: httpx.Client) -> None:
    v1 = c.get(f"/libraries/{LIB}/versions/1").json()
    r = c.post("/jobs", json=fit_body(seed=5))
    assert r.status_code == 202, r.text
    queued = r.json()
    assert queued["params"]["library_version"]["digest"] == v1["digest"]  # pinned
    assert queued["params"]["name"] == LIB  # the new version's library: the parent's
    job = wait_terminal(c, queued["id"])
    assert job["status"] == "succeeded", job
    res = job["result"]
    assert res["ref"] == f"{LIB}@2" and res["created"] is True
    assert res["parent"]["ref"] == f"{LIB}@1" and res["config"]["steps"] == STEPS
    assert res["config"]["seed"] == 5 and res["held_out"]["n_holdout"] > 0
    total = 5 * STEPS  # members x steps
    assert job["progress"] == {"step": total, "total": total}

    v2 = c.get(f"/libraries/{LIB}/versions/2").json()
    assert v2["digest"] == res["digest"] != v1["digest"]
    lineage = v2["lineage"]
    assert lineage["job_id"] == job["id"] and lineage["kind"] == "fit_dynamics"
    assert lineage["parent"] == queued["params"]["library_version"]
    assert lineage["dynamics"] == v2["manifest"]["dynamics"]
    m = v2["manifest"]
    assert m["parent"]["digest"] == v1["digest"] and m["parent"]["fit"] == "dynamics"
    assert DYNAMICS in m["files"] and m["selection"] == res["selection"]
    for name, sha in v1["manifest"]["files"].items():  # the same skills, a new model
        assert (m["files"][name] == sha) == (name != DYNAMICS), name
    assert c.get(f"/libraries/{LIB}/versions/2/verify").json()["ok"] is True

    metrics = all_events(c, job["id"], type="metric")
    assert [e["data"]["r2"] for e in metrics] == [res["held_out"]["r2"]]
    logs = [e["message"] for e in all_events(c, job["id"], type="log")]
    assert any(msg.startswith(f"registered {LIB}@2") for msg in logs), logs


def test_job_registers_under_another_name(c: httpx.Client) -> None:
    job = wait_terminal(c, c.post("/jobs", json=fit_body(name="refitted")).json()["id"])
    assert job["status"] == "succeeded", job
    assert job["result"]["ref"] == "refitted@1"
    v = c.get("/libraries/refitted/versions/1").json()
    assert v["lineage"]["parent"]["ref"] == f"{LIB}@1"
    # default seed: the library's own, recorded in the fit's config
    assert v["manifest"]["dynamics"]["config"]["seed"] == v["manifest"]["seed"]
