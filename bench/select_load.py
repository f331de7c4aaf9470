"""Load test of POST /select: C concurrent clients for D seconds, one JSON line of figures.

    python bench/select_load.py                      # starts a server on loopback itself
    python bench/select_load.py --url http://127.0.0.1:8000 --library planar-default:stable

Without --url a fresh server (temporary SQLite DB + artifact store) is started with
``uvicorn service.app:create_app --factory`` and the library given by --library-path (default:
the shipped one) registered as ``planar-default``. Each client posts tasks drawn from a pool
of --tasks distinct goal tasks; every task is sent once before the clock starts ("warm":
matching context built, tasks canonicalised). --distinct makes every request a new task (no
task cache: each pays the reward canonicalisation). Reports client-side req/s, p50, p99, and
the server-side p50 of the matching itself (the responses' elapsed_ms) and of the whole
request handling (timings_ms.total).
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

import _support
import httpx

from service import devserver


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, max(0, int(round(q / 100 * (len(s) - 1)))))]


def make_task(rng: random.Random) -> dict[str, Any]:
    return {
        "goal": {
            "feature": "pos",
            "target": [round(rng.uniform(-120, 120), 1), round(rng.uniform(-120, 120), 1)],
        }
    }


def start_server(
    library_path: Path, workdir: Path, workers: int = 1, shared_socket: bool = False
) -> devserver.Server:
    """The API with ``workers`` processes: ``skillmatch serve --workers`` (a socket per process),
    or with ``shared_socket`` uvicorn's own ``--workers`` (one socket for all; to compare)."""
    env = devserver.environment(
        workdir,
        {
            "SKILLMATCH_AUTO_MIGRATE": "true",
            "SKILLMATCH_WORKER": "false",
            "SKILLMATCH_DEFAULT_LIBRARY_PATH": str(library_path),
        },
        unset=("SKILLMATCH_DATABASE_URL", "SKILLMATCH_ARTIFACT_DIR"),
    )
    if workers > 1:
        # migrate and register the default library once, so N processes do not race on it
        start_server(library_path, workdir, 1).stop(timeout=30)
        env["SKILLMATCH_AUTO_MIGRATE"] = "false"
    if shared_socket:
        args = ["--workers", str(workers)]
        return _support.start_server(env, workdir, ready_path="/healthz", uvicorn_args=args)
    return _support.start_server(env, workdir, ready_path="/healthz", workers=workers)


async def run(args: argparse.Namespace, url: str) -> dict[str, Any]:
    rng = random.Random(0)
    pool = [make_task(rng) for _ in range(args.tasks)]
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
                task = make_task(crng) if args.distinct else crng.choice(pool)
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

        t_start, cpu_start = time.perf_counter(), time.process_time()
        await asyncio.gather(*(client(i) for i in range(args.clients)))
        wall = time.perf_counter() - t_start
        # The load generator shares the machine's cores with the server: its own CPU.
        client_cpu = time.process_time() - cpu_start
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
        "tasks": "distinct" if args.distinct else args.tasks,
        "requests": len(latencies),
        "errors": errors,
        "req_per_s": round(len(latencies) / wall, 1),
        "p50_ms": round(pct(latencies, 50), 2),
        "p99_ms": round(pct(latencies, 99), 2),
        "server_matching_p50_ms": round(statistics.median(matching), 2) if matching else None,
        "server_matching_p99_ms": round(pct(matching, 99), 2),
        "server_total_p50_ms": round(statistics.median(server_total), 2) if server_total else None,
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
    ap.add_argument("--distinct", action="store_true", help="a new task for every request")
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
    server = None
    tmp = None
    url = args.url
    if url is None:
        from trainer.assets import default_library_path

        lib = args.library_path or default_library_path("planar")
        if not (lib / "manifest.json").is_file():
            raise SystemExit(f"no library at {lib}: pass --library-path or --url")
        tmp = tempfile.TemporaryDirectory(prefix="select-load-")
        server = start_server(lib, Path(tmp.name), args.server_workers, args.shared_socket)
        url = server.url
    try:
        print(json.dumps(asyncio.run(run(args, url))), flush=True)
    finally:
        if server is not None:
            server.stop(timeout=20)
        if tmp is not None:
            tmp.cleanup()


if __name__ == "__main__":
    main()
