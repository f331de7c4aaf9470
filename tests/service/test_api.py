"""The HTTP API against a live uvicorn server, on SQLite and on PostgreSQL. The registry's tests
(``registry_client``) also run with the artifacts in S3-compatible object storage."""

from __future__ import annotations

import json
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

from tests.service.support import (
    LiveServer,
    assert_error,
    corrupt_artifact,
    evict,
    library_tar,
    library_variant,
    published,
    upload,
)

TASK = {"reward": "-dist(pos, [50, -30])"}
WAYPOINTS = {
    "waypoints": [
        {"reward": "-dist(pos, [50, 0])", "steps": 50},
        {"goal": {"feature": "pos", "target": [50, 50]}, "steps": 50},
    ]
}
PNG = b"\x89PNG\r\n\x1a\n"


def unique(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


def select(
    client: httpx.Client, library: str = "planar-default", task: dict = TASK, **fields: object
) -> httpx.Response:
    return client.post("/select", json={"library": library, "task": task, **fields})


def register(client: httpx.Client, name: str, path: Path, **extra: object) -> httpx.Response:
    """Upload the library directory ``path`` as a tar archive (``extra``: its metadata)."""
    return upload(client, name, library_tar(path), **extra)


# --- health, default library ---------------------------------------------------------------


def test_health_ready_metrics(client: httpx.Client) -> None:
    assert client.get("/healthz").json()["status"] == "ok"
    r = client.get("/readyz")
    assert r.status_code == 200 and r.json() == {
        "status": "ready",
        "checks": {"database": "ok", "migrations": "ok"},
    }
    m = client.get("/metrics")
    assert m.status_code == 200 and "skillmatch_http_requests_total" in m.text


def test_default_library_registered(
    registry_client: httpx.Client, registry_server: LiveServer
) -> None:
    client = registry_client
    lib = client.get("/libraries/planar-default").json()
    assert lib["latest_version"] == 1 and lib["aliases"] == {"stable": 1}
    v = client.get("/libraries/planar-default/versions/1").json()
    assert v["ref"] == "planar-default@1" and v["env"] == "planar" and v["aliases"] == ["stable"]
    assert len(v["digest"]) == 64 and v["manifest"]["format_version"] == 2
    assert published(registry_server, v["digest"])
    assert client.get("/libraries/planar-default/versions/1/verify").json()["ok"] is True
    page = client.get("/").text
    assert "planar-default" in page and "<table>" in page


# --- selection -----------------------------------------------------------------------------


def test_select_resolves_every_ref_form(client: httpx.Client) -> None:
    digests = set()
    skill_dim = client.get("/libraries/planar-default/versions/1").json()["skill_dim"]
    for ref in [
        "planar-default",
        "planar-default@1",
        "planar-default:stable",
        "planar-default:latest",
    ]:
        r = select(client, ref, seed=1)
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["library"]["name"] == "planar-default" and body["library"]["version"] == 1
        digests.add(body["library"]["digest"])
        assert body["method"] == "cem" and body["env_samples"] == 0
        # the shipped library's recommended metric, with CEM's model budget (4 x 40)
        assert body["metric"] == "imagined" and body["candidates_scored"] == 160
        assert len(body["skill"]) == skill_dim and all(0.0 <= x <= 1.0 for x in body["skill"])
        assert 0.0 <= body["epic_loss"] <= 1.0 and body["elapsed_ms"] > 0
        assert len(body["spec_hash"]) == 64 and body["skills"] is None
    assert len(digests) == 1


def test_selection_is_stored_and_deterministic(client: httpx.Client) -> None:
    a = select(client, seed=7).json()
    b = select(client, seed=7).json()
    assert a["id"] != b["id"] and a["skill"] == b["skill"] and a["epic_loss"] == b["epic_loss"]
    assert b["cache"] == {"context": True, "task": True}
    got = client.get(f"/selections/{a['id']}").json()
    for key in ("id", "skill", "epic_loss", "library", "task", "spec_hash", "sampling", "method"):
        assert got[key] == a[key]
    listed = client.get("/selections", params={"limit": 1}).json()
    assert len(listed["items"]) == 1 and listed["next_cursor"]
    nxt = client.get("/selections", params={"limit": 1, "cursor": listed["next_cursor"]}).json()
    assert nxt["items"][0]["id"] != listed["items"][0]["id"]


@pytest.mark.parametrize(
    ("method", "budget", "scored"),
    [
        ("random", {"n_candidates": 300}, 300),
        ("grid", {"n_points": 7}, 7),
        ("gd", {"steps": 20, "lr": 0.01}, 21),
        ("cem", {"iterations": 2, "samples": 200, "elites": 20}, 400),
    ],
)
def test_methods_and_budgets(client: httpx.Client, method: str, budget: dict, scored: int) -> None:
    r = select(client, method=method, budget=budget)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["method"] == method and body["candidates_scored"] == scored
    assert body["budget"] == budget


def test_waypoints_and_landscape(client: httpx.Client) -> None:
    r = select(
        client, "planar-default:stable", WAYPOINTS, method="random", budget={"n_candidates": 500}
    )
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["skill"] is None and [s["steps"] for s in body["skills"]] == [50, 50]
    assert body["variant"] == "offline" and body["env_samples"] == 0
    img = client.get(body["landscape_url"], params={"segment": 1, "resolution": 16})
    assert img.status_code == 200 and img.headers["content-type"] == "image/png"
    assert img.content.startswith(PNG)
    assert_error(client.get(body["landscape_url"], params={"segment": 2}), 422, "invalid_segment")
    single = select(client).json()
    img = client.get(f"/selections/{single['id']}/landscape.png")
    assert img.status_code == 200 and img.content.startswith(PNG)
    assert_error(client.get("/selections/nope/landscape.png"), 404, "selection_not_found")


def test_sampling_override_gets_its_own_context(client: httpx.Client) -> None:
    workspace = {"kind": "workspace", "n_pearson": 256, "n_canonical": 128}
    first = select(client, method="grid", sampling=workspace).json()
    second = select(client, method="grid", sampling=workspace).json()
    assert first["sampling"]["kind"] == "workspace" and first["sampling"]["n_pearson"] == 256
    assert first["cache"]["context"] is False and second["cache"]["context"] is True
    assert first["sampling"]["offsets"] == "cube"  # the recommended offsets went with "local"
    # The planar library's own recommendation: local pairs on its stored transitions' offsets.
    plain = select(client).json()
    assert plain["sampling"]["kind"] == "local" and plain["sampling"]["offsets"] == "transitions"
    assert plain["sampling"]["skill_reward"] == "logit"
    # The sharpened vmf reward on request; too many canonical pairs for it is a clear 422.
    vmf = select(client, sampling={"skill_reward": "vmf", "n_canonical": 16, "n_pearson": 256})
    assert vmf.status_code == 200, vmf.text
    assert vmf.json()["sampling"]["skill_reward"] == "vmf" and 0 <= vmf.json()["epic_loss"] <= 1
    bad = select(client, sampling={"skill_reward": "vmf"})
    assert_error(bad, 422, "invalid_sampling")
    assert "fewer canonical samples" in bad.json()["error"]["message"]
    metrics = client.get("/metrics").text
    assert 'skillmatch_cache_hits_total{cache="context"}' in metrics
    assert 'skillmatch_selections_total{method="grid"}' in metrics


def test_spec_errors_point_at_the_span(client: httpx.Client) -> None:
    err = assert_error(select(client, task={"reward": "-dist(poss, [1, 2])"}), 422, "spec_error")
    assert err["detail"]["span"] == [6, 10] and err["detail"]["location"] == "reward"
    assert "did you mean 'pos'" in err["message"]
    waypoints = {"waypoints": [{"reward": "pos.x", "steps": 5}, {"reward": "1 +", "steps": 5}]}
    err = assert_error(select(client, task=waypoints), 422, "spec_error")
    assert err["detail"]["location"] == "waypoints[1].reward" and err["detail"]["span"]


@pytest.mark.parametrize(
    ("library", "fields", "status", "code"),
    [
        ("planar-default", {"task": {"x": 1}}, 422, "spec_error"),
        ("no-such-lib", {}, 404, "library_not_found"),
        ("planar-default@99", {}, 404, "version_not_found"),
        ("planar-default:nope", {}, 404, "alias_not_found"),
        ("Bad Ref!", {}, 422, "invalid_reference"),
        ("planar-default", {"method": "cem", "budget": {"n_points": 3}}, 422, "invalid_budget"),
        ("planar-default", {"budget": {"samples": 10, "elites": 20}}, 422, "invalid_budget"),
        ("planar-default", {"method": "annealing"}, 422, "validation_error"),
    ],
)
def test_select_errors(
    client: httpx.Client, library: str, fields: dict, status: int, code: str
) -> None:
    assert_error(select(client, library, **fields), status, code)


def test_select_body_must_be_json(client: httpx.Client) -> None:
    r = client.post("/select", content=b"{not json", headers={"content-type": "application/json"})
    assert_error(r, 422, "validation_error")


def test_error_shape_for_unknown_routes_and_methods(client: httpx.Client) -> None:
    assert_error(client.get("/no/such/route"), 404, "not_found")
    assert_error(client.delete("/libraries"), 405, "method_not_allowed")
    assert_error(client.get("/libraries", params={"limit": 0}), 422, "validation_error")
    assert_error(client.get("/libraries", params={"cursor": "garbage!"}), 422, "invalid_cursor")


def test_body_limit(client: httpx.Client) -> None:
    big = b'{"library": "planar-default", "task": {"reward": "' + b"1+" * 600_000 + b'1"}}'
    assert_error(
        client.post("/select", content=big, headers={"content-type": "application/json"}),
        413,
        "payload_too_large",
    )

    def chunks():  # no Content-Length: the server must count the streamed bytes
        for _ in range(40):
            yield b"x" * 32_768

    r = client.post("/select", content=chunks(), headers={"content-type": "application/json"})
    assert "content-length" not in {k.lower() for k in r.request.headers}
    assert_error(r, 413, "payload_too_large")


# --- auth ----------------------------------------------------------------------------------


def test_write_endpoints_need_the_token(server: LiveServer, library_path: Path) -> None:
    with server.client(token=None) as anon, server.client(token="wrong") as wrong:
        for c in (anon, wrong):
            assert_error(
                c.put("/libraries/planar-default/aliases/x", json={"version": 1}),
                401,
                "unauthorized",
            )
            assert_error(c.patch("/libraries/planar-default", json={"description": "x"}), 401)
            assert_error(c.patch("/libraries/planar-default/versions/1", json={"tags": []}), 401)
            assert_error(
                c.post("/libraries/x/versions", json={"artifact_path": str(library_path)}), 401
            )
        r = anon.put("/libraries/planar-default/aliases/x", json={"version": 1})
        assert r.headers.get("www-authenticate") == "Bearer"
        # reads and /select stay open
        assert anon.get("/libraries").status_code == 200
        assert select(anon, method="grid").status_code == 200


# --- registry ------------------------------------------------------------------------------


def test_register_versions_idempotently(
    registry_client: httpx.Client, registry_server: LiveServer, library_path: Path, tmp_path: Path
) -> None:
    client = registry_client
    name = unique("reg")
    v1 = register(client, name, library_path, tags=["first"], lineage={"job": "j1"})
    assert v1.status_code == 201, v1.text
    assert v1.json()["version"] == 1 and v1.json()["created"] is True
    assert v1.json()["lineage"] == {"job": "j1"} and v1.json()["tags"] == ["first"]
    again = register(client, name, library_path)
    assert again.status_code == 200 and again.json()["version"] == 1
    assert again.json()["created"] is False
    other = library_variant(library_path, tmp_path / "v2", note="second")
    v2 = register(client, name, other, alias="beta")
    assert v2.status_code == 201 and v2.json()["version"] == 2 and v2.json()["aliases"] == ["beta"]
    assert v2.json()["digest"] != v1.json()["digest"]
    assert published(registry_server, v1.json()["digest"])
    assert published(registry_server, v2.json()["digest"])
    # the artifact lives in the store under its digest; the source can go away
    lib = client.get(f"/libraries/{name}").json()
    assert (
        lib["latest_version"] == 2 and lib["version_count"] == 2 and lib["aliases"] == {"beta": 2}
    )
    r = select(client, name, method="grid").json()
    assert r["library"]["version"] == 2
    # pagination: newest first, one per page
    p1 = client.get(f"/libraries/{name}/versions", params={"limit": 1}).json()
    assert [v["version"] for v in p1["items"]] == [2] and p1["next_cursor"]
    p2 = client.get(
        f"/libraries/{name}/versions", params={"limit": 1, "cursor": p1["next_cursor"]}
    ).json()
    assert [v["version"] for v in p2["items"]] == [1] and p2["next_cursor"] is None


def test_concurrent_registration_of_the_same_content(
    registry_client: httpx.Client, library_path: Path, tmp_path: Path
) -> None:
    client = registry_client
    name = unique("race")
    src = library_variant(library_path, tmp_path / "race", note="raced")  # new to the store
    with ThreadPoolExecutor(6) as pool:
        rs = list(pool.map(lambda _: register(client, name, src), range(6)))
    assert all(r.status_code in (200, 201) for r in rs), [r.text for r in rs]
    assert {r.json()["version"] for r in rs} == {1}
    assert sum(r.json()["created"] for r in rs) == 1
    assert client.get(f"/libraries/{name}").json()["version_count"] == 1


def test_register_rejects_bad_input(
    client: httpx.Client, tmp_path: Path, library_path: Path
) -> None:
    # a directory on the server is not read without an import root; an empty one is no library
    r = client.post("/libraries/ok-name/versions", json={"artifact_path": str(library_path)})
    assert_error(r, 403, "path_import_disabled")
    (tmp_path / "empty").mkdir()
    assert_error(register(client, "ok-name", tmp_path / "empty"), 422, "invalid_archive")
    (tmp_path / "empty" / "notes.txt").write_text("no manifest")
    assert_error(register(client, "ok-name", tmp_path / "empty"), 422, "invalid_artifact")
    broken = library_variant(library_path, tmp_path / "broken", note="x")
    manifest = json.loads((broken / "manifest.json").read_text())
    first = next(iter(manifest["files"]))
    (broken / first).write_bytes(b"corrupted")
    err = assert_error(register(client, "ok-name", broken), 422, "invalid_artifact")
    assert "corrupted" in err["message"]
    assert_error(register(client, "Bad_Name", library_path), 422, "invalid_name")
    assert client.get("/libraries/ok-name").status_code == 404


def test_tags_and_descriptions(client: httpx.Client, library_path: Path) -> None:
    name = unique("tags")
    register(client, name, library_path, tags=["a"])
    r = client.patch(
        f"/libraries/{name}/versions/1", json={"add_tags": ["b", "c"], "remove_tags": ["a"]}
    )
    assert r.status_code == 200 and r.json()["tags"] == ["b", "c"]
    r = client.patch(f"/libraries/{name}/versions/1", json={"tags": ["z"], "description": "d"})
    assert r.json()["tags"] == ["z"] and r.json()["description"] == "d"
    digest = r.json()["digest"]
    assert client.get(f"/libraries/{name}/versions/1").json()["digest"] == digest
    r = client.patch(f"/libraries/{name}", json={"description": "about it"})
    assert r.status_code == 200 and r.json()["description"] == "about it"
    assert_error(client.patch(f"/libraries/{name}/versions/1", json={"tags": ["bad tag"]}), 422)
    assert_error(client.patch(f"/libraries/{name}/versions/1", json={"digest": "x"}), 422)
    assert_error(
        client.patch(f"/libraries/{name}/versions/9", json={"tags": []}), 404, "version_not_found"
    )


def test_aliases_and_history(client: httpx.Client, library_path: Path, tmp_path: Path) -> None:
    name = unique("alias")
    register(client, name, library_path)
    register(client, name, library_variant(library_path, tmp_path / "b", note="b"))
    r = client.put(f"/libraries/{name}/aliases/prod", json={"version": 1})
    assert r.status_code == 200 and r.json()["ref"] == f"{name}:prod" and r.json()["version"] == 1
    assert select(client, f"{name}:prod", method="grid").json()["library"]["version"] == 1
    client.put(f"/libraries/{name}/aliases/prod", json={"version": 2})
    client.put(f"/libraries/{name}/aliases/prod", json={"version": 2})  # no move: no event
    client.put(f"/libraries/{name}/aliases/canary", json={"version": 2})
    assert client.get(f"/libraries/{name}/aliases/prod").json()["version"] == 2
    hist = client.get(f"/libraries/{name}/aliases/prod/history").json()["items"]
    assert [(e["from_version"], e["to_version"]) for e in hist] == [(1, 2), (None, 1)]
    allh = client.get(f"/libraries/{name}/alias-history", params={"limit": 2}).json()
    assert len(allh["items"]) == 2 and allh["next_cursor"]
    rest = client.get(
        f"/libraries/{name}/alias-history", params={"limit": 2, "cursor": allh["next_cursor"]}
    ).json()
    assert len(rest["items"]) == 1 and rest["next_cursor"] is None
    aliases = client.get(f"/libraries/{name}/aliases").json()["items"]
    assert [(a["alias"], a["version"]) for a in aliases] == [("canary", 2), ("prod", 2)]
    assert_error(
        client.put(f"/libraries/{name}/aliases/latest", json={"version": 1}), 422, "invalid_alias"
    )
    assert_error(
        client.put(f"/libraries/{name}/aliases/Bad!", json={"version": 1}), 422, "invalid_alias"
    )
    assert_error(
        client.put(f"/libraries/{name}/aliases/x", json={"version": 5}), 404, "version_not_found"
    )
    assert_error(client.get(f"/libraries/{name}/aliases/nope"), 404, "alias_not_found")


def test_list_libraries_paginates(client: httpx.Client, library_path: Path) -> None:
    prefix = unique("page")
    for i in range(3):
        register(client, f"{prefix}-{i}", library_path)
    names: list[str] = []
    cursor = None
    while True:
        params = {"limit": 2, **({"cursor": cursor} if cursor else {})}
        page = client.get("/libraries", params=params).json()
        names += [x["name"] for x in page["items"]]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert names == sorted(names) and len(names) == len(set(names))
    assert [n for n in names if n.startswith(prefix)] == [f"{prefix}-{i}" for i in range(3)]


def test_corrupted_artifact_is_reported_for_that_version_only(
    registry_client: httpx.Client, registry_server: LiveServer, library_path: Path, tmp_path: Path
) -> None:
    client = registry_client
    name = unique("corrupt")
    src = library_variant(library_path, tmp_path / "c", note="to be corrupted")
    digest = register(client, name, src).json()["digest"]
    ok = select(client, name, method="grid")
    assert ok.status_code == 200
    # in the directory, or in the bucket (then read by a server whose cache lacks it)
    corrupt_artifact(registry_server, digest)
    err = assert_error(select(client, name), 409, "artifact_corrupted")
    assert err["detail"]["digest"] == digest
    assert_error(client.get(f"/libraries/{name}/versions/1/verify"), 409, "artifact_corrupted")
    assert_error(
        client.get(f"/selections/{ok.json()['id']}/landscape.png"), 409, "artifact_corrupted"
    )
    # metadata and other libraries keep working
    assert client.get(f"/libraries/{name}/versions/1").status_code == 200
    assert select(client, method="grid").status_code == 200
    # registering the good bytes again heals the stored copy
    assert register(client, name, src).json()["version"] == 1
    assert select(client, name, method="grid").status_code == 200
    assert client.get(f"/libraries/{name}/versions/1/verify").json()["ok"] is True


def test_a_version_missing_from_the_directory(
    registry_client: httpx.Client, registry_server: LiveServer, library_path: Path, tmp_path: Path
) -> None:
    """With object storage the directory is a cache: a server without the version (a second
    host) downloads it, checked, and serves it. Without, the directory is the store: a 409."""
    client = registry_client
    name = unique("cache")
    src = library_variant(library_path, tmp_path / "c", note="evicted")
    digest = register(client, name, src).json()["digest"]
    evict(registry_server, digest)
    sel = select(client, name, method="grid")
    verify = client.get(f"/libraries/{name}/versions/1/verify")
    if registry_server.artifact_url is None:
        assert_error(sel, 409, "artifact_corrupted")
        assert_error(verify, 409, "artifact_corrupted")
        return
    assert sel.status_code == 200, sel.text
    assert verify.json() == {
        "ok": True,
        "digest": digest,
        "files": len(json.loads((src / "manifest.json").read_text())["files"]) + 1,
    }
    assert (registry_server.artifact_dir / digest / "manifest.json").read_bytes() == (
        src / "manifest.json"
    ).read_bytes()


# --- other algorithms and envs through the same API ------------------------------------------


@pytest.fixture(scope="module")
def planar_dads_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny planar DADS library with a dynamics ensemble, trained once for both backends (its
    model is fitted briefly: it still recommends the imagined metric, as a longer fit does)."""
    from trainer.pipelines.train_library import make_config, train_library

    cfg = make_config(
        "dads",
        "planar",
        steps=2048,
        learning_starts=512,
        n_envs=16,
        batch_size=64,
        hidden=32,
        dynamics_steps=100,
    )
    return train_library(cfg, tmp_path_factory.mktemp("dads") / "planar-dads")[0]


def test_dads_and_fetch_libraries_select_through_the_same_api(
    client: httpx.Client, planar_dads_path: Path
) -> None:
    from trainer.assets import default_library_path

    dads = planar_dads_path
    for name, path, task in (
        (unique("dads"), dads, TASK),
        (
            unique("reach"),
            default_library_path("fetch_reach"),
            {"goal": {"feature": "grip", "target": [1.5, 0.6, 0.7]}},
        ),
    ):
        assert register(client, name, path).status_code == 201
        r = select(client, name, task, method="cem")
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["env_samples"] == 0 and 0.0 <= body["epic_loss"] <= 1.0
        lib = client.get(f"/libraries/{name}/versions/1").json()
        assert len(body["skill"]) == lib["skill_dim"]
    bad = select(client, name)  # pos is not a Fetch feature
    assert bad.status_code == 422 and "grip" in bad.text


# --- the imagined metric ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def imagined_paths(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A tiny CIC library with a model and its format-1 copy, made once for both backends."""
    from tests.trainer.conftest import TINY, format1_copy
    from trainer.pipelines.train_library import make_config, train_library

    cfg = make_config("cic", "planar", **{**TINY, "steps": 2048})
    tmp = tmp_path_factory.mktemp("imagined")
    path, _ = train_library(cfg, tmp / "lib")
    return path, format1_copy(path, tmp / "old")


def test_imagined_metric_needs_a_model_and_chains_waypoints(
    client: httpx.Client, imagined_paths: tuple[Path, Path]
) -> None:
    from trainer.library.format import read_manifest
    from trainer.selection.default_metric import resolve_metric
    from trainer.selection.metrics import MODEL_METRICS

    path, old_path = imagined_paths
    old_name, name = unique("format1"), unique("imagined")
    assert register(client, old_name, old_path).status_code == 201
    assert register(client, name, path).status_code == 201

    # A library of format 1 serves EPIC only: the model metrics are a 409 naming the fix.
    for metric in MODEL_METRICS:
        old = select(client, old_name, metric=metric)
        assert old.status_code == 409 and old.json()["error"]["code"] == "model_missing"
        assert "pretrain it again" in old.json()["error"]["message"]
    job = client.post(
        "/jobs",
        json={
            "kind": "evaluate",
            "params": {"library": old_name, "task": TASK, "methods": ["imagined"], "seeds": 1},
        },
    )
    assert job.status_code == 409 and job.json()["error"]["code"] == "model_missing", job.text
    plain = select(client, old_name).json()
    assert (plain["metric"], plain["metric_source"]) == ("epic", "library")
    assert plain["imagined_return"] is None

    r = select(client, name, metric="imagined", method="random", budget={"n_candidates": 64})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["metric"] == "imagined" and body["env_samples"] == 0
    assert body["metric_source"] == "request"
    # Both views of the pick, whatever the metric, and the ensemble's spread.
    assert 0.0 <= body["epic_loss"] <= 1.0 and body["imagined_return"] == pytest.approx(
        -body["loss"], rel=1e-5
    )
    assert body["imagined_std"] >= 0.0
    epic = select(client, name, metric="epic", method="random", budget={"n_candidates": 64})
    assert epic.json()["loss"] == epic.json()["epic_loss"]
    assert epic.json()["imagined_return"] is not None
    # No metric: the library's recommendation (or EPIC, where its model is not trusted).
    want = resolve_metric(read_manifest(path)[0])
    default = select(client, name, method="random", budget={"n_candidates": 16}).json()
    assert (default["metric"], default["metric_source"]) == (want.metric, want.source)
    assert default["metric_note"] == want.note
    short = select(
        client, name, metric="epic+imagined", method="random", budget={"n_candidates": 32}
    )
    assert short.status_code == 200 and short.json()["imagined_return"] == pytest.approx(
        -short.json()["loss"], rel=1e-5
    )
    # Where the members disagree, the worst member's return is below their mean (which the
    # answer reports as imagined_return): the loss is not the mean's.
    worst = select(client, name, metric="imagined_min", method="random", budget={"n_candidates": 8})
    assert worst.status_code == 200, worst.text
    body = worst.json()
    assert body["metric"] == "imagined_min" and body["imagined_std"] > 0
    assert -body["loss"] < body["imagined_return"] - 1e-6
    waypoints = {
        "waypoints": [
            {"goal": {"feature": "pos", "target": [40, 0]}, "steps": 20},
            {"goal": {"feature": "pos", "target": [40, 40]}, "steps": 20},
        ]
    }
    seq = select(
        client, name, waypoints, metric="imagined", method="random", budget={"n_candidates": 32}
    )
    assert seq.status_code == 200, seq.text
    assert len(seq.json()["skills"]) == 2 and seq.json()["env_samples"] == 0
    assert all(s["imagined_std"] is not None for s in seq.json()["skills"])
    png = client.get(f"/selections/{seq.json()['id']}/landscape.png", params={"segment": 1})
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
    png = client.get(f"/selections/{short.json()['id']}/landscape.png")
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
    gd = select(client, name, metric="imagined", method="gd")
    assert gd.status_code == 422 and "cannot score metric" in gd.text
    # gd cannot score the recommended metric: without one it gets EPIC and says so.
    gd = select(client, name, method="gd", budget={"steps": 3}).json()
    assert gd["metric"] == "epic"
