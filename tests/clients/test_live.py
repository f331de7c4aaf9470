"""The SDK against a live server (uvicorn, real DB, real worker)."""

from __future__ import annotations

import asyncio
import time
import uuid

import pytest
import skillmatch_client as sm

from tests.service.support import LiveServer

TASK = {"reward": "-dist(pos, [50, -30])"}
#: a pretrain that finishes in a few seconds of CPU
TINY_PRETRAIN = {
    "env": "planar",
    "skill_dim": 2,
    "steps": 2048,
    "hyperparameters": {
        "learning_starts": 256,
        "dynamics_steps": 20,
        "batch_size": 64,
        "hidden": 32,
        "disc_hidden": 16,
        "embed": 8,
        "buffer_size": 4096,
    },
}


def unique(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


# --- selection -----------------------------------------------------------------------------


def test_select_single(client: sm.Client) -> None:
    version = client.libraries.get_version("planar-default", 1)
    sel = client.select(library="planar-default:stable", task=TASK, seed=1)
    assert isinstance(sel, sm.Selection) and not sel.is_sequenced
    assert sel.library.ref == "planar-default@1" and sel.library.digest == version.digest
    assert sel.skill is not None and len(sel.skill) == version.skill_dim
    assert all(0.0 <= x <= 1.0 for x in sel.skill)
    # No metric: the shipped library's recommendation, with the model budget (CEM 4 x 40).
    assert (sel.metric, sel.metric_source) == ("imagined", "library") and sel.metric_note
    assert sel.method == "cem" and sel.env_samples == 0 and sel.candidates_scored == 160
    assert sel.epic_loss is not None and 0.0 <= sel.epic_loss <= 1.0
    assert sel.imagined_return == pytest.approx(-(sel.loss or 0.0), rel=1e-5)
    assert sel.imagined_std is not None and sel.imagined_std >= 0.0
    # The paper's method on request: EPIC's own budget, and the imagined view beside it.
    epic = client.select(library="planar-default:stable", task=TASK, seed=1, metric="epic")
    assert (epic.metric, epic.metric_source, epic.candidates_scored) == ("epic", "request", 5000)
    assert epic.loss == epic.epic_loss and epic.imagined_return is not None
    # the builders give the same selection as the dict
    same = client.select(library="planar-default:stable", task=sm.Reward(TASK["reward"]), seed=1)
    assert same.skill == sel.skill and same.spec_hash == sel.spec_hash
    stored = client.selections.get(sel.id)
    assert stored.id == sel.id and stored.skill == sel.skill
    assert client.selections.landscape(sel.id, resolution=8).startswith(b"\x89PNG")
    assert sel.id in [s.id for s in client.selections.list(limit=5).items]


def test_select_sequenced(client: sm.Client) -> None:
    task = sm.Waypoints(
        [(sm.Goal(feature="pos", target=[50, 0]), 50), sm.Segment("-dist(pos, [50, 50])", steps=50)]
    )
    sel = client.select(
        library="planar-default@1", task=task, method="random", budget={"n_candidates": 500}, seed=2
    )
    assert sel.is_sequenced and sel.skill is None and sel.skills is not None
    assert [s.steps for s in sel.skills] == [50, 50]
    assert all(len(s.skill) == len(sel.skills[0].skill) for s in sel.skills)
    assert sel.method == "random" and sel.variant == "offline"
    assert sel.task["waypoints"][0]["goal"]["target"] == [50.0, 0.0]


def test_spec_error_has_message_and_span(client: sm.Client) -> None:
    expr = "-dist(poss, [50, -30])"
    with pytest.raises(sm.SpecError) as ei:
        client.select(library="planar-default", task={"reward": expr})
    e = ei.value
    assert e.status_code == 422 and e.code == "spec_error" and e.spec_code == "unknown_name"
    assert e.span is not None and expr[e.span[0] : e.span[1]] == "poss"
    assert "poss" in e.message and e.location == "reward"
    assert "^^^^" in e.render(expr)
    with pytest.raises(sm.SpecError) as ei:
        client.select(
            library="planar-default",
            task=sm.Waypoints([("-dist(pos, [1, 1])", 10), ("-dist(pos, [1, 1]", 10)]),
        )
    assert ei.value.location is not None and ei.value.location.startswith("waypoints[1]")


def test_status_errors_from_the_server(client: sm.Client, server: LiveServer) -> None:
    with pytest.raises(sm.NotFoundError) as nf:
        client.libraries.get("no-such-library")
    assert nf.value.status_code == 404 and nf.value.body["error"]["code"] == nf.value.code
    with pytest.raises(sm.UnprocessableEntityError) as ue:
        client.select(
            library="planar-default", task=TASK, method="cem", budget={"n_candidates": 5}
        )  # a budget field of another method
    assert not isinstance(ue.value, sm.SpecError)
    with sm.Client(server.url, token=None) as anon, pytest.raises(sm.AuthenticationError):
        anon.libraries.set_alias("planar-default", "nope", 1)
    with sm.Client(server.url, token="wrong") as bad, pytest.raises(sm.AuthenticationError):
        bad.jobs.create("pretrain", TINY_PRETRAIN)


# --- libraries -----------------------------------------------------------------------------


def test_browse_libraries_and_move_an_alias(client: sm.Client) -> None:
    libs = list(client.libraries.list(limit=1))  # one per page: iteration follows cursors
    names = [lib.name for lib in libs]
    assert "planar-default" in names and len(names) == len(set(names))
    lib = client.libraries.get("planar-default")
    assert lib.latest_version is not None and lib.aliases.get("stable") == 1
    versions = list(client.libraries.versions("planar-default"))
    assert versions[0].version == lib.latest_version and versions[0].env == "planar"
    v1 = client.libraries.get_version("planar-default", 1)
    assert v1.ref == "planar-default@1" and len(v1.digest) == 64 and v1.manifest
    assert client.libraries.verify("planar-default", 1).ok
    alias = unique("a").replace("-", "")
    moved = client.libraries.set_alias("planar-default", alias, 1)
    assert moved.ref == f"planar-default:{alias}" and moved.version == 1
    assert client.libraries.get("planar-default").aliases[alias] == 1
    assert client.select(library=f"planar-default:{alias}", task=TASK).library.version == 1
    history = list(client.libraries.alias_history("planar-default", alias))
    assert history[0].to_version == 1 and history[0].from_version is None
    assert alias in {a.alias for a in client.libraries.aliases("planar-default")}


# --- jobs ----------------------------------------------------------------------------------


def test_pretrain_job_wait(client: sm.Client) -> None:
    name = unique("sdk-lib")
    seen: list[str] = []
    job = client.jobs.create("pretrain", {**TINY_PRETRAIN, "library": name})
    assert job.kind == "pretrain" and job.status in {"queued", "running"}
    done = client.jobs.wait(
        job, timeout=240, poll_interval=0.25, progress=lambda j: seen.append(j.status)
    )
    assert done.status == "succeeded", done.error
    assert done.done and done.finished_at is not None and seen[-1] == "succeeded"
    assert done.progress is not None and done.progress.step >= done.progress.total  # type: ignore[operator]
    # the job registered its library version
    lib = client.libraries.get(name)
    assert lib.latest_version == 1
    sel = client.select(
        library=f"{name}@1", task=TASK, method="random", budget={"n_candidates": 50}
    )
    assert sel.skill is not None and len(sel.skill) == 2
    events = list(client.jobs.events(done))
    assert events and all(isinstance(e, sm.JobEvent) for e in events)
    assert [e.id for e in events] == sorted(e.id for e in events)
    assert done.id in [j.id for j in client.jobs.list(kind="pretrain", status="succeeded")]
    with pytest.raises(sm.ConflictError) as ei:  # a permanent 409: not retried
        client.with_options(max_retries=5).jobs.cancel(done)
    assert ei.value.code == "job_finished" and ei.value.detail == {"status": "succeeded"}


def test_idempotent_submission_against_the_server(client: sm.Client) -> None:
    key = unique("key")
    params = {**TINY_PRETRAIN, "steps": 3_000_000, "library": unique("idem")}
    first = client.jobs.create("pretrain", params, idempotency_key=key)
    again = client.jobs.create("pretrain", params, idempotency_key=key)
    assert again.id == first.id
    with pytest.raises(sm.UnprocessableEntityError) as ei:
        client.jobs.create("pretrain", {**params, "seed": 9}, idempotency_key=key)
    assert ei.value.code == "idempotency_key_reused"
    client.jobs.cancel(first)
    assert client.jobs.wait(first, timeout=120, poll_interval=0.25).status == "canceled"


def test_cancel_a_running_job(client: sm.Client) -> None:
    job = client.jobs.create("pretrain", {"steps": 4_000_000, "library": unique("long")})
    deadline = time.monotonic() + 120
    while client.jobs.get(job).status == "queued" and time.monotonic() < deadline:
        time.sleep(0.2)
    assert client.jobs.get(job).status == "running"
    requested = client.jobs.cancel(job)
    assert requested.id == job.id and (requested.cancel_requested or requested.status == "canceled")
    final = client.jobs.wait(job, timeout=120, poll_interval=0.25)
    assert final.status == "canceled" and final.done
    assert client.jobs.cancel(job).status == "canceled"  # canceling again is a no-op
    assert job.id in [j.id for j in client.jobs.list(status="canceled")]


def test_job_not_found(client: sm.Client) -> None:
    with pytest.raises(sm.NotFoundError):
        client.jobs.get("no-such-job")


# --- async ---------------------------------------------------------------------------------


def test_async_client_against_the_server(server: LiveServer) -> None:
    from tests.service.support import TOKEN

    async def main() -> None:
        async with sm.AsyncClient(server.url, token=TOKEN) as c:
            sels = await asyncio.gather(
                *[
                    c.select(
                        library="planar-default",
                        task=sm.Goal("pos", [x, 10]),
                        method="random",
                        budget={"n_candidates": 100},
                    )
                    for x in (-20, 20)
                ]
            )
            assert all(s.skill is not None for s in sels)
            assert (await c.selections.get(sels[0].id)).id == sels[0].id
            names = [lib.name async for lib in c.libraries.list(limit=1)]
            assert "planar-default" in names
            page = await c.libraries.versions("planar-default")
            assert page.items[0].library == "planar-default"
            with pytest.raises(sm.NotFoundError):
                await c.jobs.get("no-such-job")

    asyncio.run(main())
