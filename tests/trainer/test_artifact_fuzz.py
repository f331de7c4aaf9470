"""A short fuzz of the artifact validator (the long run is bench/robustness/fuzz_artifacts.py):
a real library with one manifest value replaced or removed, or one safetensors header mangled
(its checksum made to match), is accepted or refused with a LibraryError, never anything else."""

from __future__ import annotations

import hashlib
import json
import shutil
import struct
import tempfile
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.robustness.fuzz_artifacts import json_paths, replace_at
from trainer.assets import default_library_path
from trainer.library.check import check_library
from trainer.library.format import LibraryError

BASE = default_library_path("planar")
MANIFEST = json.loads((BASE / "manifest.json").read_text())
JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20),
    lambda kids: (
        st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=5), kids, max_size=3)
    ),
    max_leaves=8,
)


PATHS = json_paths(MANIFEST)


def _check(files: dict[str, bytes]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "lib"
        shutil.copytree(BASE, root)
        for name, data in files.items():
            (root / name).write_bytes(data)
        try:
            check_library(root)
        except LibraryError as e:
            assert str(e)  # a message that names the problem


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(PATHS), JSON_VALUES, st.booleans())
def test_a_mutated_manifest_is_accepted_or_refused(
    path: tuple[Any, ...], value: Any, delete: bool
) -> None:
    doc = json.loads(json.dumps(MANIFEST))
    replace_at(doc, path, value, delete)
    _check({"manifest.json": json.dumps(doc).encode()})


@settings(max_examples=40, deadline=None)
@given(
    st.sampled_from(sorted(MANIFEST["files"])),
    st.lists(st.tuples(st.integers(0, 511), st.integers(0, 255)), max_size=8),
    st.one_of(st.none(), st.integers(0, 2**64 - 1)),
    st.one_of(st.none(), st.integers(0, 4096)),
)
def test_a_mangled_tensor_header_is_accepted_or_refused(
    name: str, flips: list[tuple[int, int]], length: int | None, cut: int | None
) -> None:
    data = bytearray((BASE / name).read_bytes())
    for at, byte in flips:
        data[at] = byte
    if length is not None:
        data[:8] = struct.pack("<Q", length)
    if cut is not None:
        data = data[:cut]
    doc = json.loads(json.dumps(MANIFEST))
    doc["files"][name] = hashlib.sha256(bytes(data)).hexdigest()
    _check({name: bytes(data), "manifest.json": json.dumps(doc).encode()})
