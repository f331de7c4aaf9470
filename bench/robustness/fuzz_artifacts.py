"""Fuzz the artifact validator (trainer.library.check) with mutated copies of a real library.

    python -m bench.robustness.fuzz_artifacts --seconds 120 --seed 0

Each input is the shipped planar library with one mutation: a manifest value replaced by a
hostile JSON value (wrong type, huge or negative number, deep nesting, long string), a key
removed, the manifest's bytes flipped or truncated, or a safetensors file's header bytes
flipped, truncated or its length prefix replaced (with the manifest's checksum made to match,
so only the validator can catch it). ``check_library`` must accept the input or raise
``LibraryError`` (which the service turns into a 422 naming the file and field); anything else
is a crash. Prints one JSON line: inputs tried, outcomes, crashes (with the first few), and the
slowest input.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import random
import shutil
import struct
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

from trainer.assets import default_library_path
from trainer.library.check import check_library
from trainer.library.format import LibraryError

HOSTILE: list[Any] = [
    None, True, -1, 0, -5, 10**30, 2**63, 1.5, -1e308, "abc", "", "x" * 10_000, [], [1, 2],
    {}, {"a": {"b": {"c": 1}}}, [[[[[]]]]], "cic", "dads", "planar", "fetch_reach",
]  # fmt: skip


def json_paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """The path (keys and indices) of every value inside the JSON document ``value``."""
    out = [prefix] if prefix else []
    if isinstance(value, dict):
        for k, v in value.items():
            out += json_paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += json_paths(v, (*prefix, i))
    return out


def replace_at(doc: Any, path: tuple[Any, ...], value: Any, delete: bool) -> None:
    """Set the value at ``path`` in ``doc`` to ``value`` (in place); with ``delete``, remove
    its key instead when it is in an object."""
    node = doc
    for key in path[:-1]:
        node = node[key]
    if delete and isinstance(node, dict):
        node.pop(path[-1])
    else:
        node[path[-1]] = value


def mutate(rng: random.Random, base: Path, out: Path) -> str:
    """Write a mutated copy of the library ``base`` to ``out``; returns what was done."""
    shutil.copytree(base, out)
    manifest = json.loads((base / "manifest.json").read_text())
    kind = rng.choice(["value", "value", "delete", "manifest bytes", "tensor header"])
    if kind in ("value", "delete"):
        path = rng.choice(json_paths(manifest))
        replace_at(manifest, path, rng.choice(HOSTILE), kind == "delete")
        (out / "manifest.json").write_text(json.dumps(manifest))
        return f"{kind} {'.'.join(map(str, path))}"
    if kind == "manifest bytes":
        raw = bytearray((base / "manifest.json").read_bytes())
        for _ in range(rng.randint(1, 8)):
            raw[rng.randrange(len(raw))] = rng.randrange(256)
        (out / "manifest.json").write_bytes(bytes(raw[: rng.randint(1, len(raw))]))
        return "manifest bytes"
    name = rng.choice(sorted(manifest["files"]))
    data = bytearray((base / name).read_bytes())
    how = rng.choice(["flip", "truncate", "length"])
    if how == "flip":
        for _ in range(rng.randint(1, 16)):
            data[rng.randrange(min(len(data), 512))] = rng.randrange(256)
    elif how == "truncate":
        data = data[: rng.randrange(len(data))]
    else:
        data[:8] = struct.pack("<Q", rng.choice([0, 1, 7, 1 << 31, 1 << 62, len(data) + 1]))
    (out / name).write_bytes(bytes(data))
    manifest["files"][name] = hashlib.sha256(bytes(data)).hexdigest()
    (out / "manifest.json").write_text(json.dumps(manifest))
    return f"tensor header {how} {name}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng, base = random.Random(args.seed), default_library_path("planar")
    outcomes: Counter[str] = Counter()
    crashes: list[dict[str, str]] = []
    slowest = (0.0, "")
    end = time.monotonic() + args.seconds
    with tempfile.TemporaryDirectory(prefix="fuzz-artifacts-") as tmp:
        i = 0
        while time.monotonic() < end:
            out = Path(tmp) / f"lib{i}"
            what = mutate(rng, base, out)
            t = time.perf_counter()
            try:
                check_library(out)
                outcomes["accepted"] += 1
            except LibraryError:
                outcomes["refused"] += 1
            except Exception as e:  # noqa: BLE001 - that is what the fuzz looks for
                outcomes["crash"] += 1
                crashes.append({"input": what, "error": f"{type(e).__name__}: {e}"[:300]})
            took = time.perf_counter() - t
            if took > slowest[0]:
                slowest = (took, what)
            shutil.rmtree(out)
            i += 1
    print(
        json.dumps(
            {
                "bench": "fuzz_artifacts",
                "seconds": args.seconds,
                "seed": args.seed,
                "inputs": i,
                "outcomes": dict(outcomes),
                "crashes": len(crashes),
                "first_crashes": crashes[:5],
                "slowest_ms": round(1e3 * slowest[0], 1),
                "slowest": slowest[1],
            }
        )
    )


if __name__ == "__main__":
    main()
