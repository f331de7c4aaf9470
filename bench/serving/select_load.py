"""Load test of POST /select: C concurrent clients for D seconds, one JSON line of figures.

    python -m bench.serving.select_load              # batching off, then on: both, and the ratio
    python -m bench.serving.select_load --batching on --metric epic
    python -m bench.serving.select_load --url http://127.0.0.1:8000 --library planar-default:stable

Without --url a fresh server (temporary SQLite DB + artifact store, ``--server-workers``
processes) is started for each run with the library given by --library-path (default: the
shipped one) registered as ``planar-default``; ``--batching both`` (the default) runs it with
dynamic batching off and then on (SKILLMATCH_SELECT_BATCHING), ``--rounds`` times alternately,
and reports both and their throughput ratio. Every request is a new task (a goal drawn at
random: no task cache, each pays its reward's canonicalisation), as users send them;
``--repeated`` draws from a pool of --tasks goals instead, every one sent once before the clock
starts. Reports client-side req/s, p50, p99, the server-side p50 of the matching itself (the
responses' elapsed_ms) and of the whole request handling (timings_ms.total), the server's CPU
per request (its processes' CPU time over the run, from /proc), and the load generator's own CPU.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from bench import support


async def run(args: argparse.Namespace, url: str, server_pid: int | None) -> dict[str, Any]:
    rng = random.Random(0)
    pool = [support.random_goal_task(rng) for _ in range(args.tasks)]
    base: dict[str, Any] = {"library": args.library, "method": args.method}
    if args.metric != "default":  # default: the library's recommended metric
        base["metric"] = args.metric
    limits = httpx.Limits(max_connections=args.clients, max_keepalive_connections=args.clients)
    headers = {"Authorization": f"Bearer {args.token}"} if args.token else {}
    async with httpx.AsyncClient(base_url=url, limits=limits, timeout=60, headers=headers) as c:

        async def warm() -> None:
            for task in pool:
                r = await c.post("/select", json={**base, "task": task})
                r.raise_for_status()

        # warm every connection, hence every server process: context built, every pooled task
        # canonicalised once in each
        await asyncio.gather(*(warm() for _ in range(args.clients)))
        latencies: list[float] = []
        matching: list[float] = []
        server_total: list[float] = []
        errors = 0
        stop = time.perf_counter() + args.duration

        async def client(i: int) -> None:
            nonlocal errors
            crng = random.Random(1000 + i)
            while time.perf_counter() < stop:
                task = crng.choice(pool) if args.repeated else support.random_goal_task(crng)
                t0 = time.perf_counter()
                try:
                    r = await c.post(
                        "/select", json={**base, "task": task, "seed": crng.randrange(1 << 30)}
                    )
                except httpx.HTTPError:
                    errors += 1
                    continue
                dt = time.perf_counter() - t0
                if r.status_code != 200:
                    errors += 1
                    continue
                body = r.json()
                latencies.append(dt * 1e3)
                matching.append(float(body["elapsed_ms"]))
                server_total.append(float(body.get("timings_ms", {}).get("total", "nan")))

        server_cpu0 = None if server_pid is None else support.process_tree_cpu_s(server_pid)
        t_start, cpu_start = time.perf_counter(), time.process_time()
        await asyncio.gather(*(client(i) for i in range(args.clients)))
        wall = time.perf_counter() - t_start
        # The load generator shares the machine's cores with the server: its own CPU.
        client_cpu = time.process_time() - cpu_start
        server_cpu = (
            None
            if server_pid is None or server_cpu0 is None
            else support.process_tree_cpu_s(server_pid) - server_cpu0
        )
    per_request = None if server_cpu is None or not latencies else server_cpu / len(latencies)
    return {
        "bench": "select_load",
        "url": url,
        "library": args.library,
        "method": args.method,
        "metric": args.metric,
        "server_workers": args.server_workers if args.url is None else None,
        "shared_socket": args.shared_socket,
        "clients": args.clients,
        "duration_s": round(wall, 2),
        "tasks": args.tasks if args.repeated else "distinct",
        "requests": len(latencies),
        "errors": errors,
        "req_per_s": round(len(latencies) / wall, 1),
        "p50_ms": round(support.pct(latencies, 50), 2),
        "p99_ms": round(support.pct(latencies, 99), 2),
        "server_matching_p50_ms": round(statistics.median(matching), 2) if matching else None,
        "server_matching_p99_ms": round(support.pct(matching, 99), 2),
        "server_total_p50_ms": round(statistics.median(server_total), 2) if server_total else None,
        "server_cpu_s": None if server_cpu is None else round(server_cpu, 2),
        "server_cpu_per_request_ms": None if per_request is None else round(1e3 * per_request, 2),
        "client_cpu_s": round(client_cpu, 2),
        "client_cpu_share": round(client_cpu / (wall * (os.cpu_count() or 1)), 3),
        "cpu_count": os.cpu_count(),
        "loadavg_1m": round(os.getloadavg()[0], 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--url", help="a running server; default: start one on loopback")
    ap.add_argument("--library", default="planar-default:stable")
    ap.add_argument("--library-path", type=Path, help="library to serve when starting a server")
    ap.add_argument("--token", default=os.environ.get("SKILLMATCH_BENCH_TOKEN"))
    ap.add_argument("--clients", type=int, default=16)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--method", default="cem", choices=["cem", "random", "gd", "grid"])
    ap.add_argument("--metric", default="default", help="a metric, or default (the library's)")
    ap.add_argument("--tasks", type=int, default=32, help="size of the task pool")
    ap.add_argument(
        "--repeated", action="store_true", help="draw tasks from the pool (task cache hits)"
    )
    ap.add_argument(
        "--batching",
        choices=["on", "off", "both"],
        default="both",
        help="dynamic batching of the servers this bench starts (both: off, then on)",
    )
    ap.add_argument("--rounds", type=int, default=1, help="alternating off/on rounds (both)")
    ap.add_argument(
        "--server-env",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting for the servers this bench starts (repeatable)",
    )
    ap.add_argument(
        "--server-workers",
        type=int,
        default=2,
        help="uvicorn processes when the bench starts its own server",
    )
    ap.add_argument(
        "--shared-socket",
        action="store_true",
        help="uvicorn's own --workers (one listening socket shared by the processes)",
    )
    args = ap.parse_args()
    if args.url is not None:
        print(json.dumps(asyncio.run(run(args, args.url, None))), flush=True)
        return
    from trainer.assets import default_library_path

    lib = args.library_path or default_library_path("planar")
    if not (lib / "manifest.json").is_file():
        raise SystemExit(f"no library at {lib}: pass --library-path or --url")
    extra_env = dict(_setting(kv) for kv in args.server_env)
    modes = {"on": [True], "off": [False], "both": [False, True] * args.rounds}[args.batching]
    runs: dict[str, list[dict[str, Any]]] = {"off": [], "on": []}
    for batching in modes:
        with tempfile.TemporaryDirectory(prefix="select-load-") as tmp:
            server = support.serve_library(
                lib, Path(tmp), args.server_workers, args.shared_socket, batching, extra_env
            )
            try:
                out = asyncio.run(run(args, server.url, server.proc.pid))
            finally:
                server.stop(timeout=20)
        out["batching"] = batching
        out["server_env"] = extra_env  # what the variant was, kept with its figures
        runs["on" if batching else "off"].append(out)
        if args.batching != "both":
            print(json.dumps(out), flush=True)
    if args.batching == "both":
        print(json.dumps(summary(runs)), flush=True)


def _setting(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise SystemExit(f"--server-env wants KEY=VALUE, got {text!r}")
    return key, value


def summary(runs: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Both modes' runs, the medians of their figures and the on/off throughput ratio."""

    def median_of(key: str, mode: str) -> float | None:
        values = [r[key] for r in runs[mode] if r.get(key) is not None]
        return round(statistics.median(values), 2) if values else None

    keys = ("req_per_s", "p50_ms", "p99_ms", "server_matching_p50_ms", "server_cpu_per_request_ms")
    medians = {mode: {k: median_of(k, mode) for k in keys} for mode in runs}
    on, off = medians["on"]["req_per_s"], medians["off"]["req_per_s"]
    return {
        "bench": "select_load",
        "batching": "both",
        "median_on": medians["on"],
        "median_off": medians["off"],
        "ratio_req_per_s": round(on / off, 2) if on and off else None,
        "runs": runs["off"] + runs["on"],
    }


if __name__ == "__main__":
    main()
