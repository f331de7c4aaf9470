"""``client.libraries.upload`` (sync and async) over a mock transport: the library directory
packed as a tar archive (manifest and the files it lists, regular files at the top level), the
metadata in the query, an explicit Content-Length, the same bytes sent again by a retry; and
against the live server, with the CLI's ``libraries upload``."""

from __future__ import annotations

import asyncio
import io
import json
import shlex
import tarfile
import uuid
from pathlib import Path

import httpx
import pytest
import skillmatch_client as sm

from service import cli as service_cli
from tests.clients.test_transport import MOCK, Recorder, amake, err, make
from tests.service.support import TOKEN, LiveServer

VERSION = {
    "library": "lib",
    "version": 1,
    "ref": "lib@1",
    "digest": "d" * 64,
    "env": "planar",
    "algo": "cic",
    "skill_dim": 4,
    "created": True,
}


def members(request: httpx.Request) -> dict[str, bytes]:
    with tarfile.open(fileobj=io.BytesIO(request.content), mode="r:*") as tar:
        out = {}
        for m in tar:
            assert m.isreg() and "/" not in m.name and m.uid == 0 and not m.uname
            f = tar.extractfile(m)
            assert f is not None
            out[m.name] = f.read()
    return out


def small_library(tmp_path: Path) -> Path:
    """A directory shaped like a library (the mock server does not check the tensors), with a
    file the manifest does not list and a symlink that it does."""
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "policy.safetensors").write_bytes(b"p" * 1000)
    (tmp_path / "elsewhere.bin").write_bytes(b"d" * 10)
    (lib / "discriminator.safetensors").symlink_to(tmp_path / "elsewhere.bin")
    (lib / "notes.txt").write_text("not part of the library")
    files = {"policy.safetensors": "0" * 64, "discriminator.safetensors": "1" * 64}
    (lib / "manifest.json").write_text(json.dumps({"format_version": 2, "files": files}))
    return lib


def test_upload_packs_the_listed_files_and_sends_the_metadata_in_the_query(tmp_path: Path) -> None:
    lib = small_library(tmp_path)
    rec = Recorder(err(503, "not_ready"), httpx.Response(201, json=VERSION))
    c, sleeps = make(rec)
    v = c.libraries.upload(
        "lib", lib, tags=["a", "b"], alias="prod", lineage={"run": 7}, description="d"
    )
    assert v.version == 1 and v.created is True and len(rec.requests) == 2 and len(sleeps) == 1
    first, retry = rec.requests
    assert first.method == "POST" and first.url.path == "/libraries/lib/versions"
    assert first.headers["content-type"] == "application/x-tar"
    assert int(first.headers["content-length"]) == len(first.content)
    assert "transfer-encoding" not in first.headers
    q = first.url.params
    assert q.get_list("tags") == ["a", "b"] and q["alias"] == "prod" and q["description"] == "d"
    assert json.loads(q["lineage"]) == {"run": 7}
    got = members(first)
    assert list(got) == ["manifest.json", "policy.safetensors", "discriminator.safetensors"]
    assert got["discriminator.safetensors"] == b"d" * 10  # the symlink's target, as a file
    assert retry.content == first.content  # a retry sends the same archive again


def test_upload_gzip_and_async(tmp_path: Path) -> None:
    lib = small_library(tmp_path)
    rec = Recorder(
        err(429, "busy", headers={"Retry-After": "0"}), httpx.Response(200, json=VERSION)
    )

    async def main() -> sm.LibraryVersion:
        c, _ = amake(rec)
        async with c:
            return await c.libraries.upload("lib", lib, compress=True)

    v = asyncio.run(main())
    assert v.digest == "d" * 64 and len(rec.requests) == 2
    assert rec.requests[0].headers["content-type"] == "application/gzip"
    assert rec.requests[0].content[:2] == b"\x1f\x8b"
    assert rec.requests[1].content == rec.requests[0].content
    assert "manifest.json" in members(rec.requests[0])
    assert "tags" not in rec.requests[0].url.params  # nothing given, nothing sent


def test_a_directory_that_is_no_library_is_refused_before_sending(tmp_path: Path) -> None:
    rec = Recorder(httpx.Response(201, json=VERSION))
    c = sm.Client(**MOCK, http_client=httpx.Client(transport=httpx.MockTransport(rec)))
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        c.libraries.upload("lib", tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"files": {"gone.safetensors": "0"}}))
    with pytest.raises(FileNotFoundError, match="gone.safetensors"):
        c.libraries.upload("lib", tmp_path)
    assert rec.requests == []


# --- against the live server -----------------------------------------------------------------


def unique(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


def test_upload_to_the_server(server: LiveServer, library_path: Path) -> None:
    name = unique("sdk-up")
    with sm.Client(server.url, token=TOKEN, timeout=60.0) as c:
        v = c.libraries.upload(name, library_path, tags=["sdk"], alias="prod")
        assert (v.version, v.created, v.tags, v.aliases) == (1, True, ["sdk"], ["prod"])
        assert c.select(library=f"{name}:prod", task={"reward": "-dist(pos, [5, 5])"}).skill
        with pytest.raises(sm.PermissionDeniedError):  # no import root on this server
            c.libraries.register(name, str(library_path))

    async def again() -> sm.LibraryVersion:
        async with sm.AsyncClient(server.url, token=TOKEN, timeout=60.0) as a:
            return await a.libraries.upload(name, library_path, compress=True)

    v2 = asyncio.run(again())
    assert (v2.version, v2.created) == (1, False)


def run(capsys: pytest.CaptureFixture[str], command: str, *args: str) -> tuple[int, str, str]:
    code = service_cli.main([*shlex.split(command), *args])
    out, errors = capsys.readouterr()
    return code, out, errors


def test_cli_libraries_upload(
    server: LiveServer, library_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    name = unique("cli-up")
    auth = ["--url", server.url, "--token", TOKEN]
    cmd = f"libraries upload {name} --tag cli --alias beta --gzip --json"
    code, out, _ = run(capsys, cmd, str(library_path), "--lineage", '{"from": "cli"}', *auth)
    assert code == 0, out
    v = json.loads(out)
    assert v["ref"] == f"{name}@1" and v["aliases"] == ["beta"] and v["lineage"] == {"from": "cli"}
    code, _, errors = run(capsys, f"libraries upload {name}", str(tmp_path), *auth)
    assert code == 1 and "manifest.json" in errors and "Traceback" not in errors
    bad = tmp_path / "bad"
    bad.mkdir()
    files = {"policy.safetensors": "0" * 64}
    (bad / "policy.safetensors").write_bytes(b"x")
    (bad / "manifest.json").write_text(json.dumps({"format_version": 2, "files": files}))
    code, _, errors = run(capsys, f"libraries upload {name}", str(bad), *auth)
    assert code == 1 and "422" in errors and "manifest.json" in errors
