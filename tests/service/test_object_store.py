"""The artifact store over S3-compatible object storage (service.object_store), against moto's
standalone server in its own process: publishing, a second host's read-through cache,
sha256 checked on every download, immutability, clean-up, and a writer killed mid-upload."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import pytest
from sqlalchemy import func, select

from service import object_store, registration
from service.artifacts import ArtifactStore
from service.db.engine import make_engine, make_sessionmaker
from service.db.models import LibraryVersion
from service.errors import ArtifactCorrupted
from service.library_loader import LibraryLoader
from service.object_store import ArtifactStoreUnavailable, ObjectStore, remote_store
from service.staging import STALE_TMP_S
from tests.s3_support import S3Server, kill_after_first_upload
from tests.service.support import library_variant, migrated
from trainer.library.format import MANIFEST, read_manifest
from trainer.library.sampling import sampling_config
from trainer.selection.matching import Matching, select_for_task
from trainer.spec import compile_task, parse_task


def host(tmp: Path, name: str, url: str) -> ArtifactStore:
    """One machine's store: its own (empty) cache directory, the shared bucket."""
    return ArtifactStore(tmp / name, ObjectStore.from_url(url))


def files_of(path: Path) -> list[str]:
    return sorted([MANIFEST, *read_manifest(path)[0]["files"]])


def flip_a_byte(s3: S3Server, url: str, key: str) -> None:
    data = bytearray(s3.read(url, key))
    data[len(data) // 2] ^= 0xFF
    s3.write(url, key, bytes(data))


def test_urls() -> None:
    store = ObjectStore.from_url("s3://bucket/a/b/")
    assert (store.bucket, store.prefix, store.url) == ("bucket", "a/b/", "s3://bucket/a/b/")
    assert ObjectStore.from_url("s3://bucket").prefix == ""
    assert remote_store(None) is None
    for bad in ("bucket/prefix", "file:///tmp/x", "s3:///prefix", "s3://b/p?x=1"):
        with pytest.raises(ValueError, match="s3://bucket/prefix"):
            ObjectStore.from_url(bad)


def test_publish_then_a_second_host_downloads_and_selects(
    s3: S3Server, library_path: Path, tmp_path: Path
) -> None:
    url = s3.new_url("two-hosts")
    a = host(tmp_path, "a", url)
    stored = a.put(library_path)
    digest = stored.digest
    # Published under its digest with the local names; no temporary key is left behind.
    assert s3.keys(url) == [f"{digest}/{n}" for n in files_of(library_path)]
    assert a.remote is not None and a.remote.is_published(digest)
    assert not a.remote.is_published("0" * 64)

    b = host(tmp_path, "b", url)
    assert not (b.root / digest).exists()
    assert b.verify(digest)["files"] == stored.manifest["files"]  # fetched, then verified
    assert sorted(p.name for p in (b.root / digest).iterdir()) == files_of(library_path)
    assert [p.name for p in b.root.iterdir()] == [digest]  # no staging directory left
    lib = LibraryLoader(b, 2).get(digest)
    matching = Matching.build(lib, sampling_config(lib, {"n_pearson": 256, "n_canonical": 64}))
    task = compile_task(
        parse_task({"goal": {"feature": "pos", "target": [50, -30]}}), lib.env.matching_schema
    )
    sel = select_for_task(matching, task, "random", seed=0, metric="epic", n_candidates=32)
    assert len(sel.segments[0].skill) == lib.skill_dim
    # A third host reaches the files through path() alone (what jobs and the UI use).
    c = host(tmp_path, "c", url)
    assert (c.path(digest) / MANIFEST).read_bytes() == (library_path / MANIFEST).read_bytes()


def test_a_corrupted_object_is_a_409_for_that_version_only(
    s3: S3Server, library_path: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    url = s3.new_url("corrupt")
    a = host(tmp_path, "a", url)
    bad = a.put(library_variant(library_path, tmp_path / "bad", note="bad")).digest
    good = a.put(library_variant(library_path, tmp_path / "good", note="good")).digest
    victim = sorted(read_manifest(tmp_path / "bad")[0]["files"])[0]
    flip_a_byte(s3, url, f"{bad}/{victim}")

    b = host(tmp_path, "b", url)
    with pytest.raises(ArtifactCorrupted) as e:
        b.verify(bad)
    assert e.value.status_code == 409 and e.value.detail == {"digest": bad}
    assert f"{victim} is corrupted" in e.value.message
    with pytest.raises(ArtifactCorrupted):
        LibraryLoader(b, 2).get(bad)
    assert not (b.root / bad).exists(), "a bad download must never enter the cache"
    assert not [p for p in b.root.iterdir() if p.name.startswith(".")]
    assert b.verify(good)["note"] == "good"  # the other version is fine
    assert LibraryLoader(b, 2).get(good).digest == good
    # The reader reported it, so publishing the good bytes again replaces the bad object.
    assert f"{bad}/.corrupt" in s3.keys(url)
    caplog.set_level(logging.WARNING, "service.object_store")
    a.put(tmp_path / "bad")
    assert "corrupted" in caplog.text and f"{bad}/.corrupt" not in s3.keys(url)
    assert host(tmp_path, "c", url).verify(bad)["note"] == "bad"

    # A manifest replaced by another valid one: its digest no longer matches.
    other = json.loads((tmp_path / "good" / MANIFEST).read_text())
    s3.write(url, f"{bad}/{MANIFEST}", json.dumps(other).encode())
    with pytest.raises(ArtifactCorrupted, match="replaced"):
        host(tmp_path, "d", url).verify(bad)
    # Not published at all: a 409 naming where it was looked for.
    with pytest.raises(ArtifactCorrupted, match="missing from s3://"):
        host(tmp_path, "e", url).verify("1" * 64)


def test_published_versions_are_immutable(
    s3: S3Server,
    library_path: Path,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    url = s3.new_url("immutable")
    remote = ObjectStore.from_url(url)
    manifest, digest = read_manifest(library_path)
    assert remote.publish(digest, library_path, manifest) is True
    uploads: list[str] = []
    real_upload = ObjectStore._upload

    def counted(self: ObjectStore, key: str, path: Path) -> None:
        uploads.append(key)
        real_upload(self, key, path)

    monkeypatch.setattr(ObjectStore, "_upload", counted)
    copies: list[str] = []
    real_copy = remote.client.copy_object
    monkeypatch.setattr(
        remote.client, "copy_object", lambda **kw: (copies.append(kw["Key"]), real_copy(**kw))[1]
    )
    # Published intact: nothing is written, from this host or from another one.
    assert remote.publish(digest, library_path, manifest) is False
    assert host(tmp_path, "other", url).put(library_path).digest == digest
    assert uploads == [] and copies == []
    # A corrupted manifest or a missing file is logged and replaced.
    caplog.set_level(logging.WARNING, "service.object_store")
    s3.write(url, f"{digest}/{MANIFEST}", b"{}")
    assert remote.publish(digest, library_path, manifest) is True
    assert "manifest.json does not hash to the digest" in caplog.text
    assert s3.read(url, f"{digest}/{MANIFEST}") == (library_path / MANIFEST).read_bytes()
    copies.clear()
    name = sorted(manifest["files"])[0]
    s3.delete(url, f"{digest}/{name}")
    assert remote.publish(digest, library_path, manifest) is True
    assert f"{name} is missing" in caplog.text
    assert len(copies) == len(files_of(library_path))
    assert copies[-1] == remote.key(digest, MANIFEST)  # the manifest last: it makes it visible
    assert s3.keys(url) == [f"{digest}/{n}" for n in files_of(library_path)]


def test_cleanup_removes_abandoned_temporary_keys(
    s3: S3Server, library_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    url = s3.new_url("cleanup")
    store = host(tmp_path, "a", url)
    digest = store.put(library_path).digest
    s3.write(url, ".tmp/dead/policy.safetensors", b"half")
    s3.write(url, ".tmp/dead/manifest.json", b"{}")
    assert store.cleanup() == 0  # younger than the threshold: maybe still being written
    assert len(s3.keys(url, ".tmp/")) == 2
    later = time.time() + STALE_TMP_S + 1
    monkeypatch.setattr(object_store.time, "time", lambda: later)
    assert store.cleanup() == 1
    assert s3.keys(url, ".tmp/") == []
    assert s3.keys(url) == [f"{digest}/{n}" for n in files_of(library_path)]  # untouched


def test_an_unreachable_store_is_a_503(library_path: Path, tmp_path: Path) -> None:
    import boto3
    from botocore.config import Config

    from service.devserver import free_port

    client = boto3.client(
        "s3",
        endpoint_url=f"http://127.0.0.1:{free_port()}",
        config=Config(retries={"max_attempts": 1}, connect_timeout=2),
    )
    store = ArtifactStore(tmp_path / "a", ObjectStore("bucket", "p", client=client))
    with pytest.raises(ArtifactStoreUnavailable) as e:
        store.put(library_path)
    assert e.value.status_code == 503
    assert store.cleanup() == 0  # logged, not raised: start-up goes on


# --- a writer killed mid-upload --------------------------------------------------------------

CHILD = """
import sys
from pathlib import Path

from service import registration
from service.db.engine import make_engine, make_sessionmaker

db_url, name, src = sys.argv[1:]
with make_sessionmaker(make_engine(db_url))() as session:
    registration.register_version(session, name, Path(src))  # the store of SKILLMATCH_* settings
print("registered", flush=True)
"""


def versions(db_url: str, digest: str) -> int:
    engine = make_engine(db_url)
    try:
        with make_sessionmaker(engine)() as session:
            n = session.scalar(
                select(func.count())
                .select_from(LibraryVersion)
                .where(LibraryVersion.digest == digest)
            )
            return int(n or 0)
    finally:
        engine.dispose()


def test_a_kill_mid_upload_leaves_no_version_and_the_retry_registers_once(
    s3: S3Server, library_path: Path, tmp_path: Path
) -> None:
    url = s3.new_url("kill")
    db_url = migrated(f"sqlite:///{tmp_path / 'skillmatch.db'}")
    src = library_variant(library_path, tmp_path / "src", note="killed")
    digest = read_manifest(src)[1]
    env = {"SKILLMATCH_DATA_DIR": str(tmp_path / "host1"), "SKILLMATCH_ARTIFACT_URL": url}
    kill_after_first_upload(CHILD, db_url, "killed", str(src), env=env)
    # One object under a temporary key, nothing under the digest, no row in the registry.
    assert len(s3.keys(url, ".tmp/")) == 1
    assert s3.keys(url, f"{digest}/") == []
    assert versions(db_url, digest) == 0
    with pytest.raises(ArtifactCorrupted, match="missing"):
        host(tmp_path, "empty", url).verify(digest)
    # The killed writer's local copy is complete; the retry must publish, not stop at it.
    assert (tmp_path / "host1" / "artifacts" / digest / MANIFEST).is_file()
    retry = host(tmp_path / "host1", "artifacts", url)
    engine = make_engine(db_url)
    try:
        with make_sessionmaker(engine)() as session:
            reg = registration.register_version(session, "killed", src, store=retry)
            again = registration.register_version(session, "killed", src, store=retry)
    finally:
        engine.dispose()
    assert (reg.version, reg.created, again.version, again.created) == (1, True, 1, False)
    assert versions(db_url, digest) == 1
    assert s3.keys(url, f"{digest}/") == [f"{digest}/{n}" for n in files_of(src)]
    fresh = host(tmp_path, "fresh", url)
    assert fresh.verify(digest)["note"] == "killed"
    assert LibraryLoader(fresh, 1).get(digest).digest == digest
    # Only the killed writer's temporary key is left, for the clean-up's age threshold.
    assert len(s3.keys(url, ".tmp/")) == 1
