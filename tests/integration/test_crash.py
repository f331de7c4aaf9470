"""SIGKILL the server mid-request, restart it: the registry is intact and a half-written
artifact never becomes a visible version. On SQLite and on PostgreSQL."""

from __future__ import annotations

import contextlib
import hashlib
import json
import threading
import time
from pathlib import Path

import httpx
import pytest
from sqlalchemy import text

from tests.service.support import (
    TOKEN,
    Databases,
    LiveServer,
    backend_params,
    engine_for,
    library_tar,
    library_variant,
    migrated,
    upload,
)
from trainer.library.format import REPLAY

TASK = {"reward": "-dist(pos, [40, 40])"}
BLOB_MB = 32


def big_variant(src: Path, dst: Path) -> Path:
    """A valid library with a 32 MiB replay sample, so storing it takes a while."""
    import torch
    from safetensors.torch import save_file

    lib = library_variant(src, dst, note="big")
    manifest = json.loads((lib / "manifest.json").read_text())
    d, k = manifest["networks"]["discriminator"]["state_dim"], manifest["skill_dim"]
    n = (BLOB_MB << 20) // (4 * (2 * d + k))
    g = torch.Generator().manual_seed(0)
    save_file(
        {
            "s": torch.rand(n, d, generator=g),
            "s_next": torch.rand(n, d, generator=g),
            "z": torch.rand(n, k, generator=g),
        },
        str(lib / REPLAY),
    )
    manifest["files"][REPLAY] = hashlib.sha256((lib / REPLAY).read_bytes()).hexdigest()
    (lib / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True))
    return lib


def snapshot(c: httpx.Client) -> dict:
    libs = c.get("/libraries").json()["items"]
    out = {}
    for lib in libs:
        versions = c.get(f"/libraries/{lib['name']}/versions").json()["items"]
        out[lib["name"]] = {
            "aliases": lib["aliases"],
            "versions": [(v["version"], v["digest"], v["tags"]) for v in versions],
        }
    return out


def fire(server: LiveServer, method: str, path: str, body: dict | bytes) -> threading.Thread:
    """Send a request in a thread (a JSON body, or bytes: a library archive)."""
    kw: dict = {"json": body} if isinstance(body, dict) else {"content": body}
    headers = {"Authorization": f"Bearer {TOKEN}"}
    if isinstance(body, bytes):
        headers["Content-Type"] = "application/x-tar"

    def go() -> None:
        with contextlib.suppress(httpx.HTTPError):  # the server is killed under it
            httpx.request(method, server.url + path, timeout=60, headers=headers, **kw)

    t = threading.Thread(target=go, daemon=True)
    t.start()
    return t


@pytest.mark.parametrize("backend", backend_params())
def test_sigkill_mid_request_keeps_the_registry_intact(
    backend: str, databases: Databases, library_path: Path, tmp_path: Path
) -> None:
    url = migrated(databases.new(backend, "crash"))
    env = {"SKILLMATCH_DEFAULT_LIBRARY_PATH": str(library_path), "SKILLMATCH_TOKENS": TOKEN}
    data = tmp_path / "data"
    server = LiveServer(data, url, env).start()
    try:
        with server.client() as c:
            r = upload(c, "crashy", library_tar(library_path), alias="prod")
            assert r.status_code == 201, r.text
            done = c.post("/select", json={"library": "crashy", "task": TASK}).json()
            before = snapshot(c)

        # 1. kill while selections are computing (cold context: a second or more each)
        threads = [
            fire(
                server,
                "POST",
                "/select",
                {
                    "library": "crashy:prod",
                    "task": TASK,
                    "seed": i,
                    "sampling": {"kind": "workspace", "n_pearson": 2048, "n_canonical": 1024},
                },
            )
            for i in range(6)
        ]
        time.sleep(0.7)
        server.kill()
        for t in threads:
            t.join(timeout=30)
        server.start()
        with server.client() as c:
            assert snapshot(c) == before
            assert c.get(f"/selections/{done['id']}").json()["skill"] == done["skill"]
            assert (
                c.post(
                    "/select", json={"library": "crashy:prod", "task": TASK, "method": "grid"}
                ).status_code
                == 200
            )

        # 2. kill while a registration is copying its artifact into the store
        big = big_variant(library_path, tmp_path / "big")
        digest = hashlib.sha256((big / "manifest.json").read_bytes()).hexdigest()
        store = server.artifact_dir
        archive = library_tar(big)
        thread = fire(server, "POST", "/libraries/crashy/versions", archive)
        deadline = time.monotonic() + 30
        saw_tmp = False
        while time.monotonic() < deadline and not saw_tmp:
            saw_tmp = any(p.name.startswith(".tmp-") for p in store.iterdir())
            if not saw_tmp:
                time.sleep(0.002)
        server.kill()
        thread.join(timeout=30)
        assert saw_tmp, "the registration finished before it could be interrupted"
        assert not (store / digest).exists(), "a half-copied artifact is in place"
        server.start()
        # the dead writer's staging dir is gone at start-up (its lock is free: no age wait)
        assert not [p for p in store.iterdir() if p.name.startswith(".tmp-")]
        with server.client() as c:
            assert snapshot(c) == before  # no version 2, nothing else changed
            assert c.get("/libraries/crashy/versions/2").status_code == 404
            # registering again works and gives the next version, complete and verified
            r = upload(c, "crashy", archive)
            assert r.status_code == 201 and r.json()["version"] == 2, r.text
            assert c.get("/libraries/crashy/versions/2/verify").json()["ok"] is True
            assert (
                c.post(
                    "/select", json={"library": "crashy@2", "task": TASK, "method": "grid"}
                ).status_code
                == 200
            )
    finally:
        server.stop()
    if backend == "sqlite":
        with engine_for(url) as engine, engine.connect() as conn:
            assert conn.execute(text("PRAGMA integrity_check")).scalar() == "ok"
