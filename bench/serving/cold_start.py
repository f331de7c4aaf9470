"""Cold start: a library nobody has queried yet, through the service and through the CLI.

    python -m bench.serving.cold_start [--versions 3] [--cli-runs 3]

Service: a fresh server (SQLite, temporary artifact store, the shipped planar library) takes
uploads of ``--versions`` new versions (the shipped library with a new note in its manifest:
new digests, so nothing is cached), each followed at once by the first ``/select`` on it (EPIC
and the default metric). The upload answers once the version's matching context is stored
(service.contexts), so the first selection never builds one; reported: the upload's wall time,
and the first selection's client wall time and server timings.

CLI: ``skillmatch select`` on the shipped planar library, wall time including Python start-up,
with an empty context cache (the first call builds and stores the context) and then loaded.
Prints one JSON line; medians over the runs.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
from skillmatch_client import Client

from bench import support
from service import devserver

GOAL = {"goal": {"feature": "pos", "target": [30.0, -20.0]}}


def variant(src: Path, dst: Path, note: str) -> Path:
    """A copy of the library ``src`` with ``note`` in its manifest: valid, a new digest."""
    dst.mkdir(parents=True)
    manifest = json.loads((src / "manifest.json").read_text())
    for name in manifest["files"]:
        shutil.copy2(src / name, dst / name)
    manifest["note"] = note
    (dst / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True))
    return dst


def service_cold(library: Path, workdir: Path, versions: int) -> dict[str, Any]:
    env = devserver.environment(
        workdir,
        {
            "SKILLMATCH_AUTO_MIGRATE": "true",
            "SKILLMATCH_WORKER": "false",
            "SKILLMATCH_DEFAULT_LIBRARY_PATH": str(library),
        },
        unset=("SKILLMATCH_DATABASE_URL", "SKILLMATCH_ARTIFACT_DIR", "SKILLMATCH_WARM_CONTEXTS"),
    )
    workdir.mkdir(parents=True, exist_ok=True)
    server = support.start_server(env, workdir, ready_path="/healthz")
    rows: list[dict[str, Any]] = []
    try:
        with Client(server.url, timeout=120) as client:
            for i in range(versions):
                path = variant(library, workdir / f"v{i}", f"cold-start bench {time.time_ns()}")
                t0 = time.perf_counter()
                created = client.libraries.upload("cold", path)
                t_upload = time.perf_counter() - t0
                row: dict[str, Any] = {"upload_s": round(t_upload, 3)}
                for metric in ("epic", None):  # None: the library's default metric
                    body: dict[str, Any] = {"library": f"cold@{created.version}", "task": GOAL}
                    if metric is not None:
                        body["metric"] = metric
                    t1 = time.perf_counter()
                    r = httpx.post(server.url + "/select", json=body, timeout=120)
                    r.raise_for_status()
                    sel = r.json()
                    key = metric or "default"
                    row[f"first_select_{key}_s"] = round(time.perf_counter() - t1, 3)
                    row[f"first_select_{key}_context_cached"] = sel["cache"]["context"]
                    row[f"first_select_{key}_timings_ms"] = sel["timings_ms"]
                rows.append(row)
    finally:
        server.stop(timeout=20)

    def med(key: str) -> float:
        return round(statistics.median(r[key] for r in rows), 3)

    return {
        "upload_s_median": med("upload_s"),
        "first_select_epic_s_median": med("first_select_epic_s"),
        "first_select_default_s_median": med("first_select_default_s"),
        "versions": rows,
    }


def cli_select(library: Path, cache: Path, metric: str | None) -> float:
    exe = Path(sys.executable).with_name("skillmatch")
    cmd = [str(exe), "select", "--library", str(library), "--task", json.dumps(GOAL)]
    if metric is not None:
        cmd += ["--metric", metric]
    env = {**os.environ, "SKILLMATCH_CONTEXT_CACHE": str(cache)}
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    return time.perf_counter() - t0


def cli_cold(library: Path, workdir: Path, runs: int) -> dict[str, Any]:
    first, loaded, default = [], [], []
    for i in range(runs):
        cache = workdir / f"cache{i}"  # empty: the first call builds and stores the context
        first.append(cli_select(library, cache, "epic"))
        loaded.append(cli_select(library, cache, "epic"))
        default.append(cli_select(library, cache, None))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import torch"], check=True)
    import_torch = time.perf_counter() - t0
    return {
        "cli_first_s": [round(x, 2) for x in first],
        "cli_loaded_epic_s": [round(x, 2) for x in loaded],
        "cli_loaded_default_s": [round(x, 2) for x in default],
        "cli_loaded_epic_s_median": round(statistics.median(loaded), 2),
        "import_torch_s": round(import_torch, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--library-path", type=Path, help="default: the shipped planar library")
    ap.add_argument("--versions", type=int, default=3)
    ap.add_argument("--cli-runs", type=int, default=3)
    args = ap.parse_args()
    from trainer.assets import default_library_path

    library = args.library_path or default_library_path("planar")
    with tempfile.TemporaryDirectory(prefix="cold-start-") as tmp:
        out: dict[str, Any] = {"bench": "cold_start", "library": str(library)}
        out.update(service_cold(library, Path(tmp) / "service", args.versions))
        if args.cli_runs > 0:
            out.update(cli_cold(library, Path(tmp), args.cli_runs))
        out["loadavg_1m"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
