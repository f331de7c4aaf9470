"""The artifact attacks of bench/hostile.py: libraries registered from server paths or uploaded
as archives that must be refused with nothing stored (issue 16, cases 2 and 4).

Each broken library is the shipped planar library with one thing wrong; where the issue's attack
kept the checksums right (a truncated or huge safetensors header "with a matching sha256"), the
manifest's checksum is recomputed so only the validator can catch it.
"""

from __future__ import annotations

import hashlib
import io
import json
import struct
import tarfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

Attack = tuple[str, Callable[[], httpx.Response]]
Files = dict[str, bytes]


def _shipped() -> Files:
    from trainer.assets import default_library_path

    root = default_library_path("planar")
    return {p.name: p.read_bytes() for p in sorted(root.iterdir()) if p.is_file()}


def _tar(files: Files, extra: Callable[[tarfile.TarFile], None] | None = None) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
        if extra is not None:
            extra(tar)
    return buf.getvalue()


def _with_manifest(files: Files, edit: Callable[[dict[str, Any]], Any]) -> Files:
    manifest = json.loads(files["manifest.json"])
    edit(manifest)
    return {**files, "manifest.json": json.dumps(manifest).encode()}


def _with_file(files: Files, name: str, data: bytes) -> Files:
    """``name`` replaced by ``data``, its checksum in the manifest made to match."""

    def fix(m: dict[str, Any]) -> None:
        m["files"][name] = hashlib.sha256(data).hexdigest()

    return {**_with_manifest(files, fix), name: data}


def _symlink(name: str, target: str) -> Callable[[tarfile.TarFile], None]:
    def add(tar: tarfile.TarFile) -> None:
        info = tarfile.TarInfo(name)
        info.type, info.linkname = tarfile.SYMTYPE, target
        tar.addfile(info)

    return add


def _set(path: list[str], value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(m: dict[str, Any]) -> None:
        node = m
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return edit


def _drop(key: str) -> Callable[[dict[str, Any]], None]:
    return lambda m: m.pop(key)


def broken_archives() -> list[tuple[str, bytes]]:
    good = _shipped()
    policy = good["policy.safetensors"]
    huge_header = struct.pack("<Q", 1 << 62) + policy[8:]
    deep = b'{"a": ' * 100_000 + b"1" + b"}" * 100_000
    nets = ["networks", "discriminator", "hidden"]
    return [
        ("upload: symlink to /etc/shadow", _tar(good, _symlink("shadow.bin", "/etc/shadow"))),
        ("upload: ../ path", _tar({**good, "../escape.txt": b"x"})),
        ("upload: absolute path", _tar({**good, "/tmp/abs.txt": b"x"})),
        ("upload: oversized", b"\0" * (9 << 20)),  # the bench sets an 8 MiB cap
        ("upload: not a tar", b"this is not an archive"),
        (
            "upload: truncated safetensors",
            _tar(_with_file(good, "policy.safetensors", policy[:100])),
        ),
        ("upload: 2^62-byte header", _tar(_with_file(good, "policy.safetensors", huge_header))),
        ("upload: manifest without env", _tar(_with_manifest(good, _drop("env")))),
        ("upload: skill_dim -5", _tar(_with_manifest(good, _set(["skill_dim"], -5)))),
        ("upload: skill_dim 'abc'", _tar(_with_manifest(good, _set(["skill_dim"], "abc")))),
        ("upload: skill_dim 10**30", _tar(_with_manifest(good, _set(["skill_dim"], 10**30)))),
        ("upload: disc hidden 20000", _tar(_with_manifest(good, _set(nets, 20000)))),
        ("upload: finetuned policy kind", _tar(_with_manifest(good, _set(["kind"], "finetuned")))),
        ("upload: non-UTF-8 manifest", _tar({**good, "manifest.json": b"\xff\xfe{}"})),
        ("upload: 100k-deep manifest", _tar({**good, "manifest.json": deep})),
    ]


def attacks(c: httpx.Client) -> list[Attack]:
    def by_path(path: str) -> Callable[[], httpx.Response]:
        return lambda: c.post("/libraries/evil/versions", json={"artifact_path": path})

    def upload(body: bytes) -> Callable[[], httpx.Response]:
        headers = {"Content-Type": "application/x-tar"}
        return lambda: c.post("/libraries/evil/versions", content=body, headers=headers)

    out: list[Attack] = [
        ("register /etc by path", by_path("/etc")),
        ("register /nonexistent by path", by_path("/nonexistent")),
        ("register ../.. by path", by_path(str(Path("..") / ".." / "etc"))),
    ]
    out += [(name, upload(body)) for name, body in broken_archives()]
    return out
