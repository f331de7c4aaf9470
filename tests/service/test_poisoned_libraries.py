"""One bad library must not break the service for everyone (issue 37, items 1 and 4).

A library whose skill support is absurd, or whose tensors are not finite or far beyond what
training produces, is refused at the door with a 422 naming the file and the field or tensor,
and nothing is stored. A stored selection whose result cannot be read (as an older server wrote
for such a library: ``skill: [null, ...]``) degrades to its own row's ``error``: every list and
page still answers 200.
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from safetensors.torch import load_file, save_file
from sqlalchemy import text

from tests.service.support import (
    LiveServer,
    assert_error,
    backend_params,
    engine_for,
    fresh_live_server,
    library_tar,
    library_variant,
    upload,
)
from trainer.library.format import DISCRIMINATOR, POLICY, sha256_file

GOAL = {"goal": {"feature": "pos", "target": [40.0, -20.0]}}


@pytest.fixture(scope="module", params=backend_params())
def server(
    request: pytest.FixtureRequest,
    databases: Any,
    library_path: Path,
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[LiveServer]:
    with fresh_live_server("poison", request.param, databases, library_path, tmp_path_factory) as s:
        yield s


@pytest.fixture(scope="module")
def client(server: LiveServer) -> Iterator[httpx.Client]:
    with server.client() as c:
        yield c


def _with_tensor(src: Path, dst: Path, file: str, poison: float) -> Path:
    """A copy of library ``src`` whose ``file`` has one weight set to ``poison`` (checksum
    recomputed: only the value checks can refuse it)."""
    lib = library_variant(src, dst)
    tensors = load_file(str(lib / file))
    name = next(k for k, t in sorted(tensors.items()) if t.is_floating_point() and t.dim() == 2)
    tensors[name] = tensors[name].clone()
    tensors[name].view(-1)[0] = poison
    save_file(tensors, str(lib / file))
    manifest = json.loads((lib / "manifest.json").read_text())
    manifest["files"][file] = sha256_file(lib / file)
    (lib / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True))
    return lib


def _reads_all_answer(client: httpx.Client, selection_id: str | None = None) -> None:
    for path in ("/selections", "/libraries", "/ui/selections", "/ui/libraries"):
        r = client.get(path)
        assert r.status_code == 200, (path, r.text[:300])
    if selection_id is not None:
        for path in (f"/selections/{selection_id}", f"/ui/selections/{selection_id}"):
            r = client.get(path)
            assert r.status_code == 200, (path, r.text[:300])


@pytest.mark.parametrize(
    ("label", "make", "says"),
    [
        (
            "support-1e308",
            lambda src, dst: library_variant(
                src, dst, skill_support={"low": [-1e308] * 4, "high": [1e308] * 4}
            ),
            ("skill_support.low", "greater than or equal to -1000000"),
        ),
        (
            "nan-policy",
            lambda src, dst: _with_tensor(src, dst, POLICY, float("nan")),
            (POLICY, "not finite"),
        ),
        (
            "inf-discriminator",
            lambda src, dst: _with_tensor(src, dst, DISCRIMINATOR, float("inf")),
            (DISCRIMINATOR, "not finite"),
        ),
        (
            "1e38-discriminator",
            lambda src, dst: _with_tensor(src, dst, DISCRIMINATOR, 1e38),
            (DISCRIMINATOR, "no trained network"),
        ),
    ],
)
def test_a_poisoned_library_is_refused_at_the_door(
    client: httpx.Client,
    server: LiveServer,
    library_path: Path,
    tmp_path: Path,
    label: str,
    make: Any,
    says: tuple[str, ...],
) -> None:
    before = set(os.listdir(server.artifact_dir))
    lib = make(library_path, tmp_path / label)
    name = f"poison-{uuid.uuid4().hex[:8]}"
    err = assert_error(upload(client, name, library_tar(lib)), 422, "invalid_artifact")
    for word in says:
        assert word in err["message"], err
    assert set(os.listdir(server.artifact_dir)) == before  # nothing stored
    assert client.get(f"/libraries/{name}").status_code == 404
    _reads_all_answer(client)


def test_a_stored_result_that_cannot_be_read_is_that_rows_error(
    client: httpx.Client, server: LiveServer
) -> None:
    good = client.post("/select", json={"library": "planar-default", "task": GOAL, "seed": 3})
    assert good.status_code == 200, good.text
    bad = client.post("/select", json={"library": "planar-default", "task": GOAL, "seed": 4})
    bad_id = bad.json()["id"]
    # What an older server stored for a library with a 1e308 support: a skill of nulls.
    result = {**bad.json(), "skill": [None] * len(bad.json()["skill"])}
    with engine_for(server.database_url) as engine, engine.begin() as conn:
        conn.execute(
            text("UPDATE selections SET result = :r WHERE id = :id"),
            {"r": json.dumps(result), "id": bad_id},
        )
    _reads_all_answer(client, bad_id)
    page = client.get("/selections", params={"limit": 100}).json()["items"]
    by_id = {s["id"]: s for s in page}
    assert by_id[good.json()["id"]]["error"] is None and by_id[good.json()["id"]]["skill"]
    shown = by_id[bad_id]
    assert shown["error"] and "cannot be read" in shown["error"] and shown["skill"] is None
    assert shown["method"] == "cem" and shown["library"]["name"] == "planar-default"
    assert "cannot be read" in client.get(f"/ui/selections/{bad_id}").text
    for path in (f"/selections/{bad_id}/landscape.png", f"/ui/selections/{bad_id}/path.png"):
        r = client.get(path)
        assert r.status_code == 409, (path, r.status_code, r.text[:300])
        if not path.startswith("/ui/"):
            assert r.json()["error"]["code"] == "selection_unreadable"
        else:
            assert "cannot be read" in r.text


def test_a_non_finite_pick_is_that_requests_error() -> None:
    """The last guard, behind the library checks: a result with a non-finite skill is refused
    before it is recorded."""
    from service.errors import Conflict
    from service.selection import check_recordable
    from trainer.selection.result import SelectionResult, TaskSelection

    def selection(*skills: list[float]) -> TaskSelection:
        segments = [SelectionResult(list(z), 0.1, "cem", 10) for z in skills]
        return TaskSelection("cem", "epic", segments, [None] * len(skills), len(skills) > 1, 1.0)

    check_recordable(selection([0.0, 1.0], [0.5, 0.25]))
    for bad in ([float("nan"), 0.1], [float("inf"), 0.0], [-float("inf"), 0.0]):
        with pytest.raises(Conflict) as info:
            check_recordable(selection([0.2, 0.3], bad))
        assert info.value.code == "nonfinite_result"
