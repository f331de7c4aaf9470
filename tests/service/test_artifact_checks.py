"""Artifacts are checked before they are stored, and a stored one never breaks /select (issue 16,
cases 4 and 6): a strict manifest schema, safetensors headers against the file, every tensor
against the manifest, one load; a version that cannot load is a cached 409; staging dirs of
dead writers are cleaned at start-up without an age threshold; verify is cached."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from safetensors.torch import load_file, save

from service import artifacts, library_loader
from service.artifacts import ArtifactStore
from service.errors import ArtifactCorrupted
from service.library_loader import LibraryLoader
from tests.service.support import (
    ROOT,
    Databases,
    LiveServer,
    assert_error,
    engine_for,
    fresh_live_server,
    library_tar,
    upload,
)
from trainer.library.format import DISCRIMINATOR, POLICY, REPLAY

Edit = Callable[[dict[str, Any]], None]


@pytest.fixture(scope="module")
def server(
    databases: Databases, library_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    with fresh_live_server("checks", "sqlite", databases, library_path, tmp_path_factory) as s:
        yield s


def unique(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def variant(
    src: Path,
    dst: Path,
    edit: Edit | None = None,
    files: dict[str, bytes] | None = None,
    raw: bytes | None = None,
) -> Path:
    """A copy of the library ``src``: ``files`` replace files (their sha256 updated in the
    manifest, so only the checks can refuse them), ``edit`` changes the manifest, ``raw``
    replaces its bytes outright."""
    dst.mkdir(parents=True)
    manifest = json.loads((src / "manifest.json").read_text())
    for name in manifest["files"]:
        shutil.copy2(src / name, dst / name)
    for name, data in (files or {}).items():
        (dst / name).write_bytes(data)
        manifest["files"][name] = sha(data)
    if edit is not None:
        edit(manifest)
    text = json.dumps(manifest, indent=2, sort_keys=True).encode() if raw is None else raw
    (dst / "manifest.json").write_bytes(text)
    return dst


def setter(path: str, value: Any) -> Edit:
    """Set (or delete) the manifest entry at ``path`` ("/"-separated: names hold dots)."""

    def edit(m: dict[str, Any]) -> None:
        *parents, last = path.split("/")
        node = m
        for p in parents:
            node = node[p]
        if value is DELETE:
            del node[last]
        else:
            node[last] = value

    return edit


DELETE = object()


def policy_bytes(library_path: Path) -> bytes:
    return (library_path / POLICY).read_bytes()


def as_f64(path: Path) -> bytes:
    return save({k: v.double() for k, v in load_file(str(path)).items()})


def bad_replay(path: Path) -> bytes:
    t = load_file(str(path))
    return save({**t, "z": t["z"][:, :2].contiguous()})


CASES: list[tuple[str, dict[str, Any], tuple[str, ...]]] = [
    ("non-utf8", {"raw": b'{"format_version": 2, "env": "\xff\xfe"}'}, ("UTF-8",)),
    ("deep", {"raw": b"[" * 100_000 + b"]" * 100_000}, ("nested deeper",)),
    ("nan", {"raw": b'{"format_version": 2, "skill_dim": NaN}'}, ("NaN",)),
    ("overflow", {"raw": b'{"format_version": 2, "skill_dim": 1e999}'}, ("overflows",)),
    ("skill_dim-abc", {"edit": setter("skill_dim", "abc")}, ("skill_dim",)),
    ("skill_dim-huge", {"edit": setter("skill_dim", 10**30)}, ("skill_dim",)),
    ("skill_dim-negative", {"edit": setter("skill_dim", -5)}, ("skill_dim",)),
    ("skill_dim-bool", {"edit": setter("skill_dim", True)}, ("skill_dim",)),
    ("no-env", {"edit": setter("env", DELETE)}, ("env", "required")),
    ("unknown-env", {"edit": setter("env", "moon")}, ("env", "unknown env")),
    ("unknown-algo", {"edit": setter("algo", "ppo")}, ("algo",)),
    ("format-3", {"edit": setter("format_version", 3)}, ("format_version",)),
    ("format-true", {"edit": setter("format_version", True)}, ("format_version",)),
    ("finetuned", {"edit": setter("kind", "finetuned_policy")}, ("kind", "not a skill library")),
    (
        "hidden-20000",
        {"edit": setter("networks/discriminator/hidden", 20000)},
        ("networks.discriminator.hidden",),
    ),
    (
        "hidden-mismatch",
        {"edit": setter("networks/discriminator/hidden", 128)},
        (DISCRIMINATOR, "shape"),
    ),
    ("obs-dim", {"edit": setter("networks/policy/obs_dim", 3)}, ("networks.policy.obs_dim",)),
    ("temperature", {"edit": setter("networks/discriminator/temperature", -1)}, ("temperature",)),
    ("support", {"edit": setter("skill_support/low", [0.0])}, ("skill_support.low",)),
    ("unknown-file", {"edit": setter("files/blob.bin", "0" * 64)}, ("files", "blob.bin")),
    ("no-discriminator", {"edit": setter(f"files/{DISCRIMINATOR}", DELETE)}, ("files",)),
    ("bad-sha", {"edit": setter(f"files/{POLICY}", "xyz")}, (f"files.{POLICY}",)),
    ("matching", {"edit": setter("matching/kind", "nope")}, ("matching",)),
    ("metric", {"edit": setter("selection/recommended_metric", "vibes")}, ("selection",)),
]


@pytest.mark.parametrize(("label", "how", "says"), CASES, ids=[c[0] for c in CASES])
def test_bad_manifests_are_refused_before_storing(
    client: httpx.Client,
    server: LiveServer,
    library_path: Path,
    tmp_path: Path,
    label: str,
    how: dict[str, Any],
    says: tuple[str, ...],
) -> None:
    before = set(os.listdir(server.artifact_dir))
    lib = variant(library_path, tmp_path / label, **how)
    err = assert_error(upload(client, unique("bad"), library_tar(lib)), 422, "invalid_artifact")
    for word in says:
        assert word in err["message"], err
    assert set(os.listdir(server.artifact_dir)) == before  # no orphan, no staging dir


def test_bad_tensor_files_are_refused_naming_the_file(
    client: httpx.Client, server: LiveServer, library_path: Path, tmp_path: Path
) -> None:
    policy = policy_bytes(library_path)
    header = json.loads(policy[8 : 8 + int.from_bytes(policy[:8], "little")])
    cases = {
        "truncated": ({POLICY: policy[: len(policy) // 2]}, POLICY, "truncated"),
        "header-2^62": ({POLICY: (2**62).to_bytes(8, "little") + policy[8:]}, POLICY, "header"),
        "header-garbage": ({POLICY: (64).to_bytes(8, "little") + b"\xff" * 64}, POLICY, "UTF-8"),
        "tiny": ({POLICY: b"\x01\x02"}, POLICY, "truncated"),
        "f64": ({POLICY: as_f64(library_path / POLICY)}, POLICY, "F64"),
        "replay-shape": ({REPLAY: bad_replay(library_path / REPLAY)}, REPLAY, "shape"),
        "offsets": ({POLICY: _shifted(policy, header)}, POLICY, "overlaps another or leaves a gap"),
    }
    before = set(os.listdir(server.artifact_dir))
    for label, (files, file, word) in cases.items():
        lib = variant(library_path, tmp_path / label, files=files)
        r = upload(client, unique("bad"), library_tar(lib))
        err = assert_error(r, 422, "invalid_artifact")
        assert err["detail"]["file"] == file and word in err["message"], (label, err)
    # a checksum that does not match is named as such, without the file's own hash
    broken = variant(library_path, tmp_path / "corrupt", edit=setter("note", "x"))
    (broken / POLICY).write_bytes(b"corrupted")
    err = assert_error(upload(client, unique("bad"), library_tar(broken)), 422, "invalid_artifact")
    assert "corrupted" in err["message"] and sha(b"corrupted")[:8] not in err["message"]
    assert set(os.listdir(server.artifact_dir)) == before


def _shifted(policy: bytes, header: dict[str, Any]) -> bytes:
    """The policy file with its first tensor's offsets moved by 4 bytes (same length)."""
    first = min((k for k in header if k != "__metadata__"), key=lambda k: header[k]["data_offsets"])
    b, e = header[first]["data_offsets"]
    header[first]["data_offsets"] = [b + 4, e + 4]
    text = json.dumps(header).encode()
    n = int.from_bytes(policy[:8], "little")
    text = text.ljust(n)[:n] if len(text) <= n else text
    return len(text).to_bytes(8, "little") + text + policy[8 + n :]


def test_format_1_and_2_libraries_are_accepted(
    client: httpx.Client, library_path: Path, tmp_path: Path
) -> None:
    from tests.trainer.conftest import format1_copy

    for path in (library_path, format1_copy(library_path, tmp_path / "old")):
        r = upload(client, unique("ok"), library_tar(path))
        assert r.status_code == 201, r.text


# --- a stored artifact that cannot load: a cached 409, never a 500 ----------------------------


def test_select_on_an_unloadable_stored_version_is_a_409(
    client: httpx.Client, server: LiveServer, library_path: Path, tmp_path: Path
) -> None:
    """As an artifact registered before these checks existed: valid checksums, bad tensors."""
    from service import registration
    from service.db.engine import make_sessionmaker

    policy = policy_bytes(library_path)
    lib = variant(library_path, tmp_path / "v", files={POLICY: policy[: len(policy) // 2]})
    digest = sha((lib / "manifest.json").read_bytes())
    shutil.copytree(lib, server.artifact_dir / digest)
    stored = artifacts.StoredArtifact(
        digest, server.artifact_dir / digest, json.loads((lib / "manifest.json").read_text()), 1
    )
    name = unique("legacy")
    with engine_for(server.database_url) as engine, make_sessionmaker(engine)() as session:
        registration.record_version(session, name, stored)
    task = {"library": name, "task": {"reward": "-dist(pos, [5, 5])"}, "method": "grid"}
    for _ in range(3):
        err = assert_error(client.post("/select", json=task), 409, "artifact_corrupted")
        assert POLICY in err["message"] and str(server.data_dir) not in err["message"]
    # the rest of the server is unaffected
    assert client.post("/select", json={**task, "library": "planar-default"}).status_code == 200


def test_a_failed_load_is_cached_until_the_files_change(library_path: Path, tmp_path: Path) -> None:
    st = ArtifactStore(tmp_path / "store")
    policy = policy_bytes(library_path)
    lib = variant(library_path, tmp_path / "v", files={POLICY: policy[:100]})
    digest = sha((lib / "manifest.json").read_bytes())
    shutil.copytree(lib, st.path(digest))
    calls: list[Path] = []
    real = library_loader.check_servable

    def counting(path: Any) -> Any:
        calls.append(Path(path))
        return real(path)

    loader = LibraryLoader(st, 4)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(library_loader, "check_servable", counting)
        for _ in range(3):
            with pytest.raises(ArtifactCorrupted, match="truncated"):
                loader.get(digest)
        assert len(calls) == 1
        (st.path(digest) / POLICY).write_bytes(policy)  # healed (the checksum now fails)
        with pytest.raises(ArtifactCorrupted, match="corrupted"):
            loader.get(digest)
        assert len(calls) == 2


# --- verify, cached by file identity ----------------------------------------------------------


def test_verify_hashes_again_only_when_a_file_changed(library_path: Path, tmp_path: Path) -> None:
    st = ArtifactStore(tmp_path / "store")
    digest = st.put(library_path).digest
    calls: list[Path] = []
    real = artifacts.verify_library

    def counting(path: Any) -> Any:
        calls.append(Path(path))
        return real(path)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(artifacts, "verify_library", counting)
        for _ in range(3):
            assert st.verify(digest)["env"] == "planar"
        assert len(calls) == 1
        victim = st.path(digest) / POLICY
        data = bytearray(victim.read_bytes())
        data[-1] ^= 0xFF
        victim.write_bytes(bytes(data))  # same size; mtime and ctime move
        for _ in range(2):
            with pytest.raises(ArtifactCorrupted):
                st.verify(digest)
        assert len(calls) == 2


# --- staging directories and start-up clean-up ------------------------------------------------

HOLDER = """
import sys, time
from pathlib import Path
from service.artifacts import ArtifactStore
st = ArtifactStore(Path(sys.argv[1])).open_staging()
(st.path / "policy.safetensors").write_bytes(b"half written")
print(st.path, flush=True)
time.sleep(600)
"""


def test_cleanup_removes_staging_of_dead_writers_only(tmp_path: Path) -> None:
    root = tmp_path / "store"
    st = ArtifactStore(root)
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(root)], stdout=subprocess.PIPE, text=True, cwd=ROOT
    )
    try:
        assert proc.stdout is not None
        held = Path(proc.stdout.readline().strip())
        assert held.name.startswith(".tmp-") and held.is_dir()
        legacy = root / ".tmp-legacy"  # no lock (an older version's): waits for its age
        legacy.mkdir()
        assert st.cleanup() == 0 and held.exists() and legacy.exists()  # its writer is alive
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        assert st.cleanup() == 1 and not held.exists()  # at once: no age threshold
        assert legacy.exists()
        old = time.time() - artifacts.STALE_TMP_S - 10
        os.utime(legacy, (old, old))
        assert st.cleanup() == 1 and not legacy.exists()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)


def test_staging_is_gone_after_a_refused_put(library_path: Path, tmp_path: Path) -> None:
    st = ArtifactStore(tmp_path / "store")
    bad = variant(library_path, tmp_path / "bad", edit=setter("skill_dim", 10**30))
    with pytest.raises(artifacts.Invalid, match="skill_dim"):
        st.put(bad, check=artifacts.check_stored_library)
    assert os.listdir(st.root) == []
    ok = st.put(library_path, check=artifacts.check_stored_library)
    assert os.listdir(st.root) == [ok.digest]
