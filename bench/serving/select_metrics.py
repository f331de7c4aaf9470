"""Cost of one warm POST /select per metric: p50 of the server-side times, a new task each time.

    python -m bench.serving.select_metrics                # the shipped planar library
    python -m bench.serving.select_metrics --library-path DIR --requests 40

Starts a server on loopback (temporary SQLite DB and artifact store, one uvicorn process, no
worker) serving the library as ``planar-default``. For each metric (``default`` = the library's
recommendation), one client first sends 3 tasks (the matching context is built, the code paths
are warm), then --requests requests one after the other, each a goal task never sent before:
no task cache helps. Prints one JSON line: per metric the p50 and p90 of the matching itself
(``elapsed_ms``) and of the whole request handling (``timings_ms.total``), the metric the
server used, and the pick's imagined-return spread.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import tempfile
from pathlib import Path
from typing import Any

import httpx

from bench.support import pct, random_goal_task, serve_library

METRICS = ("default", "epic", "imagined", "epic+imagined")


def measure(c: httpx.Client, library: str, metric: str, n: int, seed: int) -> dict[str, Any]:
    rng = random.Random(seed)
    body: dict[str, Any] = {"library": library}
    if metric != "default":
        body["metric"] = metric
    for _ in range(3):
        c.post("/select", json={**body, "task": random_goal_task(rng)}).raise_for_status()
    matching, total, used = [], [], set()
    for _ in range(n):
        r = c.post("/select", json={**body, "task": random_goal_task(rng)})
        r.raise_for_status()
        out = r.json()
        matching.append(float(out["elapsed_ms"]))
        total.append(float(out["timings_ms"]["total"]))
        used.add(f"{out['metric']} ({out.get('metric_source', 'request')})")
    return {
        "used": sorted(used),
        "matching_p50_ms": round(statistics.median(matching), 1),
        "matching_p90_ms": round(pct(matching, 90), 1),
        "server_total_p50_ms": round(statistics.median(total), 1),
        "server_total_p90_ms": round(pct(total, 90), 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--library-path", type=Path, help="default: the shipped planar library")
    ap.add_argument("--metrics", default=",".join(METRICS))
    ap.add_argument("--requests", type=int, default=30)
    args = ap.parse_args()
    from trainer.assets import default_library_path

    lib = args.library_path or default_library_path("planar")
    with tempfile.TemporaryDirectory(prefix="select-metrics-") as tmp:
        server = serve_library(lib, Path(tmp), 1)
        try:
            with httpx.Client(base_url=server.url, timeout=120) as c:
                figures = {
                    m: measure(c, "planar-default", m, args.requests, 7 + i)
                    for i, m in enumerate(args.metrics.split(","))
                }
        finally:
            server.stop(timeout=20)
    print(
        json.dumps(
            {
                "bench": "select_metrics",
                "library": str(lib),
                "requests": args.requests,
                "metrics": figures,
                "cpu_count": os.cpu_count(),
                "loadavg_1m": round(os.getloadavg()[0], 2),
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
