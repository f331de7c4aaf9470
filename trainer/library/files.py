"""Reading an artifact's files without trusting them: bounded, strict JSON; safetensors headers
parsed here (not by the library that loads them) and checked against the file's size.

Errors are ``ArtifactInvalid``, naming the file at fault and never a path. Trainer-only.
"""

from __future__ import annotations

import json
import math
import os
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trainer.library.format import MANIFEST, LibraryError

MAX_MANIFEST_BYTES = 1 << 20
MAX_HEADER_BYTES = 1 << 24  # safetensors' own reader stops at 100 MB
MAX_JSON_DEPTH = 32
MAX_TENSOR_RANK = 8
# Bytes per element of each safetensors dtype.
DTYPE_SIZES = {
    "BOOL": 1,
    "U8": 1,
    "I8": 1,
    "F8_E5M2": 1,
    "F8_E4M3": 1,
    "I16": 2,
    "U16": 2,
    "F16": 2,
    "BF16": 2,
    "I32": 4,
    "U32": 4,
    "F32": 4,
    "I64": 8,
    "U64": 8,
    "F64": 8,
}


class ArtifactInvalid(LibraryError):
    """An artifact a check refused: ``file`` is the file at fault (None: the library as a
    whole), ``field`` the manifest field (dotted) when there is one."""

    def __init__(self, file: str | None, reason: str, field: str | None = None) -> None:
        self.file, self.field = file, field
        where = ": ".join(x for x in (file, field) if x)
        super().__init__(f"{where}: {reason}" if where else reason)


# --- JSON, bounded ---------------------------------------------------------------------------


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text} overflows a float")
    return value


def _depth_over(value: Any, limit: int) -> bool:
    stack = [(value, 1)]
    while stack:
        v, d = stack.pop()
        children = v.values() if isinstance(v, dict) else v if isinstance(v, list) else None
        if children is None:
            continue
        if d > limit:
            return True
        stack.extend((c, d + 1) for c in children)
    return False


def parse_json(raw: bytes, file: str) -> Any:
    """Strict JSON: UTF-8, no NaN/Infinity, no number that overflows, at most
    ``MAX_JSON_DEPTH`` levels of nesting."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ArtifactInvalid(file, f"is not UTF-8 (invalid byte at offset {e.start})") from None
    try:
        value = json.loads(text, parse_constant=_no_constant, parse_float=_finite)
    except RecursionError:
        raise ArtifactInvalid(file, f"is nested deeper than {MAX_JSON_DEPTH} levels") from None
    except ValueError as e:  # JSONDecodeError, a constant, an overflow, a huge integer
        raise ArtifactInvalid(file, f"is not valid JSON ({e})") from None
    if _depth_over(value, MAX_JSON_DEPTH):
        raise ArtifactInvalid(file, f"is nested deeper than {MAX_JSON_DEPTH} levels")
    return value


def regular(path: Path, file: str) -> os.stat_result:
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        raise ArtifactInvalid(file, "is missing") from None
    if not stat.S_ISREG(st.st_mode):
        raise ArtifactInvalid(file, "is not a regular file")
    return st


def read_manifest_bytes(path: Path) -> bytes:
    regular(path / MANIFEST, MANIFEST)
    with (path / MANIFEST).open("rb") as f:
        raw = f.read(MAX_MANIFEST_BYTES + 1)
    if len(raw) > MAX_MANIFEST_BYTES:
        raise ArtifactInvalid(MANIFEST, f"is larger than {MAX_MANIFEST_BYTES} bytes")
    return raw


# --- safetensors headers ---------------------------------------------------------------------


@dataclass(frozen=True)
class TensorInfo:
    dtype: str
    shape: tuple[int, ...]
    begin: int
    end: int


def _is_count(x: Any) -> bool:
    return type(x) is int and x >= 0


def _tensor_info(file: str, name: str, entry: Any, data_len: int) -> TensorInfo:
    if not isinstance(entry, dict) or set(entry) != {"dtype", "shape", "data_offsets"}:
        raise ArtifactInvalid(file, f"tensor {name!r} needs exactly dtype, shape, data_offsets")
    dtype, shape, offsets = entry["dtype"], entry["shape"], entry["data_offsets"]
    if dtype not in DTYPE_SIZES:
        raise ArtifactInvalid(file, f"tensor {name!r} has an unknown dtype {dtype!r}")
    if not (isinstance(shape, list) and len(shape) <= MAX_TENSOR_RANK):
        raise ArtifactInvalid(file, f"tensor {name!r}: shape must be a list of sizes")
    if not all(_is_count(x) for x in shape):
        raise ArtifactInvalid(file, f"tensor {name!r}: shape must be a list of sizes")
    if not (isinstance(offsets, list) and len(offsets) == 2 and all(map(_is_count, offsets))):
        raise ArtifactInvalid(file, f"tensor {name!r}: data_offsets must be [begin, end]")
    begin, end = offsets
    if not begin <= end <= data_len:
        raise ArtifactInvalid(
            file, f"tensor {name!r} lies outside the file's {data_len} data bytes (truncated?)"
        )
    if end - begin != math.prod(shape) * DTYPE_SIZES[dtype]:
        raise ArtifactInvalid(file, f"tensor {name!r}: its byte range does not fit its shape")
    return TensorInfo(dtype, tuple(shape), begin, end)


def read_safetensors_header(path: Path, file: str) -> dict[str, TensorInfo]:
    """Every tensor a safetensors file declares, its header checked against the file."""
    size = regular(path, file).st_size
    with path.open("rb") as f:
        head = f.read(8)
        if len(head) < 8:
            raise ArtifactInvalid(file, "is truncated: it has no safetensors header")
        n = int.from_bytes(head, "little")
        if n > MAX_HEADER_BYTES:
            raise ArtifactInvalid(
                file, f"declares a {n}-byte header; at most {MAX_HEADER_BYTES} are read"
            )
        if n > size - 8:
            raise ArtifactInvalid(file, f"is truncated: its header needs {n} bytes")
        raw = f.read(n)
    header = parse_json(raw, file)
    if not isinstance(header, dict):
        raise ArtifactInvalid(file, "its header is not a JSON object")
    data_len = size - 8 - n
    tensors: dict[str, TensorInfo] = {}
    for name, entry in header.items():
        if name == "__metadata__":
            if not isinstance(entry, dict) or not all(isinstance(v, str) for v in entry.values()):
                raise ArtifactInvalid(file, "__metadata__ must map strings to strings")
            continue
        tensors[name] = _tensor_info(file, name, entry, data_len)
    # safetensors lays tensors out back to back: no gap, no overlap, nothing after the last.
    pos = 0
    for name, t in sorted(tensors.items(), key=lambda kv: (kv[1].begin, kv[1].end)):
        if t.begin != pos:
            raise ArtifactInvalid(file, f"tensor {name!r} overlaps another or leaves a gap")
        pos = t.end
    if pos != data_len:
        raise ArtifactInvalid(file, f"holds {data_len - pos} bytes no tensor accounts for")
    return tensors
