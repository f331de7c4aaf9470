"""Libraries arrive by upload (issue 16, case 2): a tar (or tar.gz) body streamed under a cap and
extracted safely, registered atomically; a server path only below the operator's import root,
without symlinks. A refusal stores nothing, leaves no staging directory, and no response shows
a server path or a hash of a file outside the archive. The registrations that succeed also run
with the artifacts in S3-compatible object storage (``registry_client``)."""

from __future__ import annotations

import hashlib
import io
import json
import os
import tarfile
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.s3_support import S3Server
from tests.service.support import (
    Databases,
    LiveServer,
    assert_error,
    fresh_live_server,
    library_tar,
    library_variant,
    published,
    upload,
)

UPLOAD_CAP = 2 << 20  # the planar library is ~1.4 MB
ARTIFACT_CAP = 4 << 20


@pytest.fixture(scope="module")
def import_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("import-root")


def intake_env(import_root: Path) -> dict[str, str]:
    return {
        "SKILLMATCH_IMPORT_ROOT": str(import_root),
        "SKILLMATCH_MAX_UPLOAD_BYTES": str(UPLOAD_CAP),
        "SKILLMATCH_MAX_ARTIFACT_BYTES": str(ARTIFACT_CAP),
    }


@pytest.fixture(scope="module")
def server(
    databases: Databases,
    library_path: Path,
    import_root: Path,
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[LiveServer]:
    env = intake_env(import_root)
    with fresh_live_server(
        "intake", "sqlite", databases, library_path, tmp_path_factory, **env
    ) as s:
        yield s


@pytest.fixture(scope="module")
def s3_intake_server(
    databases: Databases,
    library_path: Path,
    import_root: Path,
    s3: S3Server,
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[LiveServer]:
    env = {**intake_env(import_root), "SKILLMATCH_ARTIFACT_URL": s3.new_url("intake")}
    with fresh_live_server(
        "intake-s3", "sqlite", databases, library_path, tmp_path_factory, **env
    ) as s:
        yield s


@pytest.fixture(scope="module")
def registry_server(store_backend: str, request: pytest.FixtureRequest) -> LiveServer:
    """This module's ``server``, or the same with its artifacts in object storage."""
    name = "server" if store_backend == "local" else "s3_intake_server"
    return request.getfixturevalue(name)  # type: ignore[no-any-return]


def unique(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


def store(server: LiveServer) -> set[str]:
    return {p.name for p in server.artifact_dir.iterdir()}


def refused(
    server: LiveServer, r: httpx.Response, before: set[str], status: int, code: str
) -> dict:
    """``r`` is the error ``status``/``code``, nothing was stored, no staging dir is left, and
    the answer names no server path."""
    err = assert_error(r, status, code)
    assert store(server) == before, "a refused registration left something in the store"
    for secret in (str(server.data_dir), str(server.artifact_dir), "/tmp/"):
        assert secret not in r.text, r.text
    return err


def tar_with(*members: tuple[tarfile.TarInfo, bytes | None], gzip: bool = False) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz" if gzip else "w") as tar:
        for info, data in members:
            if data is not None:
                info.size = len(data)
            tar.addfile(info, io.BytesIO(data) if data is not None else None)
    return buf.getvalue()


def library_members(path: Path) -> list[tuple[tarfile.TarInfo, bytes | None]]:
    return [(tarfile.TarInfo(p.name), p.read_bytes()) for p in sorted(path.iterdir())]


def special(name: str, kind: bytes, target: str = "") -> tuple[tarfile.TarInfo, None]:
    info = tarfile.TarInfo(name)
    info.type, info.linkname = kind, target
    return info, None


# --- uploads that register ------------------------------------------------------------------


def test_upload_registers_with_its_metadata(
    registry_client: httpx.Client, registry_server: LiveServer, library_path: Path, tmp_path: Path
) -> None:
    client = registry_client
    name = unique("up")
    lib = library_variant(library_path, tmp_path / "up", note="uploaded")  # new to the store
    meta = {"tags": ["a", "b"], "alias": "prod", "lineage": {"run": 7}, "description": "first"}
    r = upload(client, name, library_tar(lib), **meta)
    assert r.status_code == 201, r.text
    v = r.json()
    assert published(registry_server, v["digest"])
    assert (v["version"], v["created"], v["tags"], v["aliases"]) == (1, True, ["a", "b"], ["prod"])
    assert v["lineage"] == {"run": 7} and v["description"] == "first"
    # gzip, and the files below one directory: the same content, so the same version
    again = upload(client, name, library_tar(lib, gzip=True, prefix="lib"), "application/gzip")
    assert again.status_code == 200 and again.json()["version"] == 1
    assert again.json()["created"] is False
    sel = client.post(
        "/select",
        json={
            "library": f"{name}:prod",
            "task": {"reward": "-dist(pos, [9, 9])"},
            "method": "grid",
        },
    )
    assert sel.status_code == 200, sel.text


def test_metadata_is_checked_before_the_body(client: httpx.Client, server: LiveServer) -> None:
    before = store(server)
    body = b"not even read"
    refused(server, upload(client, "Bad_Name", body), before, 422, "invalid_name")
    refused(server, upload(client, "ok", body, lineage=[1]), before, 422, "invalid_lineage")
    r = upload(client, "ok", body, alias="Nope!")
    refused(server, r, before, 422, "validation_error")
    r = upload(client, "ok", body, "text/plain")
    refused(server, r, before, 415, "unsupported_media_type")


# --- archives refused -----------------------------------------------------------------------


def test_symlinks_and_links_are_refused_and_leak_no_hash(
    client: httpx.Client, server: LiveServer, library_path: Path, tmp_path: Path
) -> None:
    secret = tmp_path / "secret"
    secret.write_bytes(b"root:$6$hash:19000:0:99999:7:::\n")
    digest = hashlib.sha256(secret.read_bytes()).hexdigest()
    lib = library_members(library_path)
    before = store(server)
    for kind, what in (
        (tarfile.SYMTYPE, "symlink"),
        (tarfile.LNKTYPE, "hard link"),
        (tarfile.CHRTYPE, "device"),
        (tarfile.BLKTYPE, "device"),
        (tarfile.FIFOTYPE, "fifo"),
    ):
        body = tar_with(*lib, special("shadow.bin", kind, str(secret)))
        err = refused(server, upload(client, unique("evil"), body), before, 422, "invalid_archive")
        assert what in err["message"] and err["detail"]["member"] == "shadow.bin"
        assert digest[:8] not in json.dumps(err)
    # a symlinked manifest, with the real files beside it
    files = [m for m in lib if m[0].name != "manifest.json"]
    body = tar_with(
        *files, special("manifest.json", tarfile.SYMTYPE, str(library_path / "manifest.json"))
    )
    err = refused(server, upload(client, unique("evil"), body), before, 422, "invalid_archive")
    assert "symlink" in err["message"]


@pytest.mark.parametrize(
    ("member", "says"),
    [
        ("/etc/cron.d/evil", "absolute"),
        ("../evil.bin", ".."),
        ("lib/../../evil.bin", ".."),
        ("a/b/policy.safetensors", "subdirectories"),
        (".lock", "not starting with a dot"),
        (".upload", "not starting with a dot"),
    ],
)
def test_names_that_leave_the_archive_are_refused(
    client: httpx.Client, server: LiveServer, library_path: Path, member: str, says: str
) -> None:
    before = store(server)
    body = tar_with(*library_members(library_path), (tarfile.TarInfo(member), b"x"))
    err = refused(server, upload(client, unique("evil"), body), before, 422, "invalid_archive")
    assert says in err["message"]


def test_layouts_and_duplicates_and_extras(
    client: httpx.Client, server: LiveServer, library_path: Path
) -> None:
    lib = library_members(library_path)
    before = store(server)
    mixed = [(tarfile.TarInfo(f"lib/{i.name}"), d) for i, d in lib[1:]] + lib[:1]
    err = refused(
        server, upload(client, unique("x"), tar_with(*mixed)), before, 422, "invalid_archive"
    )
    assert "one directory" in err["message"] or "top level" in err["message"]
    twice = tar_with(*lib, (tarfile.TarInfo(lib[0][0].name), b"again"))
    err = refused(server, upload(client, unique("x"), twice), before, 422, "invalid_archive")
    assert "twice" in err["message"]
    extra = tar_with(*lib, (tarfile.TarInfo("notes.txt"), b"hello"))
    err = refused(server, upload(client, unique("x"), extra), before, 422, "invalid_artifact")
    assert err["detail"]["file"] == "notes.txt"
    many = tar_with(*lib, *((tarfile.TarInfo(f"f{i}.bin"), b"x") for i in range(20)))
    err = refused(server, upload(client, unique("x"), many), before, 422, "invalid_archive")
    assert "more than 16 files" in err["message"]


def test_not_a_tar_or_truncated(
    client: httpx.Client, server: LiveServer, library_path: Path
) -> None:
    before = store(server)
    for body in (
        os.urandom(4096),
        library_tar(library_path)[:700_000],
        b"\x1f\x8b" + os.urandom(100),
    ):
        err = refused(server, upload(client, unique("x"), body), before, 422, "invalid_archive")
        assert "not a valid tar archive" in err["message"]
    refused(server, upload(client, unique("x"), b""), before, 422, "invalid_archive")


def test_size_caps(client: httpx.Client, server: LiveServer, library_path: Path) -> None:
    before = store(server)
    big = os.urandom(UPLOAD_CAP + 4096)
    err = refused(server, upload(client, unique("big"), big), before, 413, "payload_too_large")
    assert err["detail"]["max_bytes"] == UPLOAD_CAP

    def chunks() -> Iterator[bytes]:  # no Content-Length: counted as it streams
        for _ in range(48):
            yield b"\0" * 65_536

    r = client.post(
        f"/libraries/{unique('big')}/versions",
        content=chunks(),
        headers={"content-type": "application/x-tar"},
    )
    refused(server, r, before, 413, "payload_too_large")
    # a gzip bomb: a small body that expands past the files' cap
    bomb = tar_with(
        *library_members(library_path),
        (tarfile.TarInfo("zeros.bin"), b"\0" * (ARTIFACT_CAP + 1)),
        gzip=True,
    )
    assert len(bomb) < UPLOAD_CAP
    err = refused(
        server,
        upload(client, unique("bomb"), bomb, "application/gzip"),
        before,
        413,
        "payload_too_large",
    )
    assert err["detail"]["max_bytes"] == ARTIFACT_CAP


def test_a_failed_registration_sweeps_abandoned_staging(
    client: httpx.Client, server: LiveServer
) -> None:
    # What a writer killed mid-copy leaves: a staging dir whose lock nobody holds.
    left = server.artifact_dir / f".tmp-{uuid.uuid4().hex}"
    left.mkdir()
    (left / ".lock").write_bytes(b"")
    (left / "policy.safetensors").write_bytes(b"half")
    assert_error(upload(client, unique("x"), b"junk"), 422, "invalid_archive")
    assert not left.exists()


# --- a directory on the server: the import root ---------------------------------------------


def copy_library(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True)
    for p in src.iterdir():
        (dst / p.name).write_bytes(p.read_bytes())
    return dst


def register_path(client: httpx.Client, name: str, path: str | Path) -> httpx.Response:
    return client.post(f"/libraries/{name}/versions", json={"artifact_path": str(path)})


def test_import_root_registers_below_it(
    registry_client: httpx.Client,
    registry_server: LiveServer,
    import_root: Path,
    library_path: Path,
) -> None:
    client = registry_client
    lib = library_variant(library_path, import_root / unique("lib"), note="imported")
    name = unique("imp")
    r = register_path(client, name, lib)
    assert r.status_code == 201, r.text
    assert published(registry_server, r.json()["digest"])
    assert register_path(client, name, lib.name).json()["created"] is False  # relative to the root
    up = upload(client, name, library_tar(lib))
    assert up.status_code == 200 and up.json()["digest"] == r.json()["digest"]


def test_paths_outside_the_root_all_get_one_answer(
    client: httpx.Client, server: LiveServer, import_root: Path, library_path: Path, tmp_path: Path
) -> None:
    before = store(server)
    (import_root / "linked").symlink_to(library_path, target_is_directory=True)
    (import_root / "plain-file").write_text("x")
    messages = set()
    for path in (
        library_path,  # a real library, outside the root
        "/etc",
        "/no/such/dir",
        import_root / "no-such-dir",
        import_root / "plain-file",
        import_root / "linked",  # a symlink to a library
        "linked",
        "../" + library_path.name,
        f"{import_root}/../{import_root.name}/linked",
    ):
        err = refused(
            server, register_path(client, unique("p"), path), before, 422, "invalid_artifact_path"
        )
        messages.add(err["message"])
        assert str(path) not in err["message"]
    assert len(messages) == 1, messages  # no existence oracle


def test_symlinks_and_hard_links_inside_the_root_are_refused(
    client: httpx.Client, server: LiveServer, import_root: Path, library_path: Path, tmp_path: Path
) -> None:
    secret = tmp_path / "shadow"
    secret.write_bytes(b"root:$6$salt$hash\n")
    digest = hashlib.sha256(secret.read_bytes()).hexdigest()
    before = store(server)
    for how in ("symlink", "hardlink", "manifest-symlink", "fifo"):
        lib = copy_library(library_path, import_root / unique(how))
        manifest = json.loads((lib / "manifest.json").read_text())
        if how == "manifest-symlink":
            (lib / "manifest.json").unlink()
            (lib / "manifest.json").symlink_to(library_path / "manifest.json")
        else:
            target = lib / "shadow.bin"
            if how == "symlink":
                target.symlink_to(secret)
            elif how == "hardlink":
                os.link(secret, target)
            else:
                os.mkfifo(target)  # must be refused, not read (which would hang)
            manifest["files"]["shadow.bin"] = digest  # even with the right hash
            (lib / "manifest.json").write_text(json.dumps(manifest))
        err = refused(
            server, register_path(client, unique("p"), lib), before, 422, "invalid_artifact"
        )
        assert digest[:8] not in json.dumps(err), err
        word = {"hardlink": "hard link", "fifo": "not a regular file"}.get(how, "symlink")
        assert word in err["message"], err


def test_a_json_registration_is_strict(client: httpx.Client, import_root: Path) -> None:
    url = f"/libraries/{unique('j')}/versions"
    raw = b'{"artifact_path": "x", "lineage": {"a": NaN}}'
    r = client.post(url, content=raw, headers={"content-type": "application/json"})
    assert assert_error(r, 422, "validation_error")["detail"][0]["loc"] == ["body", "lineage", "a"]
    r = client.post(url, json={"artifact_path": "x"}, params={"tags": ["t"]})
    assert "in the body" in assert_error(r, 422, "invalid_request")["message"]
    assert_error(client.post(url, json={"artifact_path": 5}), 422, "validation_error")
