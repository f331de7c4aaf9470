"""Matching contexts prepared before the first /select: built in the background at start-up and
after a registration, stored beside the artifacts, and loaded (not rebuilt) after a restart."""

from __future__ import annotations

import time
from pathlib import Path

from tests.service.support import LiveServer, library_tar, library_variant, server_fixture, upload

HANG_GUARD_S = 120.0
GOAL = {"goal": {"feature": "pos", "target": [10.0, 20.0]}}


warm = server_fixture(
    "contexts",
    SKILLMATCH_WARM_CONTEXTS="true",
    SKILLMATCH_CONTEXT_DIR="",  # the default place
)


def _stored(server: LiveServer, digest: str) -> Path:
    """The context file of ``digest``, once the background build has written it."""
    end = time.monotonic() + HANG_GUARD_S
    folder = server.artifact_dir / "contexts" / digest
    while not (found := sorted(folder.glob("*.safetensors"))):
        assert time.monotonic() < end, f"no stored context for {digest[:12]}"
        time.sleep(0.2)
    return found[0]


def test_contexts_are_ready_before_the_first_select(
    warm: LiveServer, library_path: Path, tmp_path: Path
) -> None:
    with warm.client() as c:
        default = c.get("/libraries/planar-default/versions/1").json()["digest"]
        _stored(warm, default)
        first = c.post("/select", json={"library": "planar-default", "task": GOAL}).json()
        assert first["cache"]["context"] is True  # built at start-up, not by this request
        variant = library_variant(library_path, tmp_path / "v", note="a new digest")
        r = upload(c, "warm-lib", library_tar(variant))
        assert r.status_code == 201, r.text
        # The registration answers once the new version's context is stored: no waiting.
        folder = warm.artifact_dir / "contexts" / r.json()["digest"]
        assert sorted(folder.glob("*.safetensors")), "no stored context when the upload answered"
        sel = c.post("/select", json={"library": "warm-lib", "task": GOAL}).json()
        assert sel["cache"]["context"] is True


def test_a_restart_loads_the_stored_context(warm: LiveServer) -> None:
    with warm.client() as c:
        default = c.get("/libraries/planar-default/versions/1").json()["digest"]
    path = _stored(warm, default)
    stamp = path.stat().st_mtime_ns
    warm.stop()
    warm.start()
    with warm.client() as c:
        sel = c.post("/select", json={"library": "planar-default", "task": GOAL})
        assert sel.is_success, sel.text
    assert path.stat().st_mtime_ns == stamp  # loaded from disk, never rebuilt and rewritten
