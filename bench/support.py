"""What the bench scripts share, the only module they import from each other: a skillmatch
server of their own on a free loopback port (``service.devserver``) and the load generator's
pieces, the options the EPIC benches share, and the zero-shot tables' columns and statistics.

The scripts run as modules from the repository root, ``python -m bench.<group>.<name>``, and
import this as ``bench.support``. The goal sets the science benches evaluate on are the
protocol's, not the benches': ``trainer.evaluation.goals``.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from service import devserver
    from trainer.library.format import SkillLibrary
    from trainer.selection.matching import Matching
    from trainer.spec import CompiledTask

# The methods of the zero-shot tables (bench.science.fetch_eval's columns, in table order;
# bench.science.kitchen_eval's are these but random search, plus imagined_min).
FETCH_METHODS = (
    "default",
    "irm_cem",
    "irm_gd",
    "irm_random",
    "imagined",
    "epic+imagined",
    "env_rollout",
    "env_cem",
    "grid",
    "relabel",
    "random",
)


def start_server(
    env: Mapping[str, str],
    workdir: Path,
    *,
    ready_path: str = "/readyz",
    uvicorn_args: Sequence[str] = (),
    workers: int = 1,
) -> devserver.Server:
    """``uvicorn service.app:create_app`` on a free port, logging to ``workdir/server.log``;
    returns once ``ready_path`` answers 200 (exits if the server dies or takes over 120 s)."""
    from service import devserver

    server = devserver.start_server(env, workdir / "server.log", uvicorn_args, workers)
    try:
        server.wait_ready(ready_path, timeout=120)
    except devserver.ServerNotReady as e:
        raise SystemExit(f"{e.reason}: {e.log[-2000:]}") from None
    if workers > 1:  # every process serving, so connections spread over all of them
        wait_listeners(int(server.url.rsplit(":", 1)[1]), workers)
    return server


def wait_listeners(port: int, count: int, timeout: float = 120.0) -> None:
    """Wait until ``count`` sockets listen on ``port`` (Linux /proc/net/tcp*): with
    ``serve --workers N`` every process binds its own SO_REUSEPORT socket and listens only once
    it serves, and connections opened before the last one listens all go to the others."""
    import time

    deadline = time.monotonic() + timeout
    while True:
        found = 0
        for table in ("/proc/net/tcp", "/proc/net/tcp6"):
            try:
                with open(table) as f:
                    rows = f.read().splitlines()[1:]
            except OSError:
                continue
            for row in rows:
                fields = row.split()
                if fields[3] == "0A" and int(fields[1].rsplit(":", 1)[1], 16) == port:
                    found += 1
        if found >= count:
            return
        if time.monotonic() > deadline:
            raise SystemExit(f"only {found} of {count} server processes listen on port {port}")
        time.sleep(0.2)


def process_tree_cpu_s(pid: int) -> float:
    """User + system CPU seconds used so far by process ``pid`` and its live descendants (the
    server processes of ``serve --workers``), from /proc (Linux)."""
    import os

    tick = os.sysconf("SC_CLK_TCK")
    stats: dict[int, tuple[int, float]] = {}  # pid -> (parent, cpu seconds)
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        stats[int(entry)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick)
    total, frontier = 0.0, [pid]
    while frontier:
        p = frontier.pop()
        if p in stats:
            total += stats[p][1]
        frontier.extend(c for c, (parent, _) in stats.items() if parent == p)
    return total


def epic_parser(
    doc: str, *, n: int, m: int, kind: str, skill_dim: int = 8, hidden: int = 64
) -> argparse.ArgumentParser:
    """The parser of an EPIC bench (described by the first line of its ``doc``) with the
    options they all take: the random network's size, the EPIC samples, the seed."""
    from trainer.epic import SAMPLING_KINDS

    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--skill-dim", type=int, default=skill_dim)
    p.add_argument("--hidden", type=int, default=hidden)
    p.add_argument("--n", type=int, default=n, help="Pearson pairs")
    p.add_argument("--m", type=int, default=m, help="canonical samples")
    p.add_argument("--kind", default=kind, choices=SAMPLING_KINDS)
    p.add_argument("--seed", type=int, default=0)
    return p


def planar_goal_tasks(
    count: int, seed: int = 0
) -> tuple[SkillLibrary, Matching, list[CompiledTask]]:
    """The shipped planar library, its recommended matching context, and ``count`` goal tasks
    nobody sent before (targets uniform in the arena, from ``seed``), compiled: what the
    in-process serving benches select on."""
    from trainer.assets import default_library_path
    from trainer.library.format import load_library
    from trainer.library.sampling import sampling_config
    from trainer.selection.matching import Matching
    from trainer.spec import compile_task

    lib = load_library(default_library_path("planar"))
    matching = Matching.build(lib, sampling_config(lib))
    rng = random.Random(seed)
    tasks = [
        compile_task(
            {
                "goal": {
                    "feature": "pos",
                    "target": [rng.uniform(-120, 120), rng.uniform(-120, 120)],
                }
            },
            lib.env.matching_schema,
        )
        for _ in range(count)
    ]
    return lib, matching, tasks


def serve_library(
    library_path: Path,
    workdir: Path,
    workers: int = 1,
    shared_socket: bool = False,
    batching: bool | None = None,
    extra_env: dict[str, str] | None = None,
) -> devserver.Server:
    """The API serving ``library_path`` as ``planar-default`` (temporary SQLite DB and artifact
    store under ``workdir``, no worker) with ``workers`` processes: ``skillmatch serve --workers``
    (a socket per process), or with ``shared_socket`` uvicorn's own ``--workers`` (one socket
    for all; to compare). ``batching`` sets SKILLMATCH_SELECT_BATCHING (None: the default)."""
    from service import devserver

    env = devserver.environment(
        workdir,
        {
            "SKILLMATCH_AUTO_MIGRATE": "true",
            "SKILLMATCH_WORKER": "false",
            "SKILLMATCH_DEFAULT_LIBRARY_PATH": str(library_path),
        },
        unset=("SKILLMATCH_DATABASE_URL", "SKILLMATCH_ARTIFACT_DIR"),
    )
    if batching is not None:
        env["SKILLMATCH_SELECT_BATCHING"] = str(batching).lower()
    env.update(extra_env or {})
    if workers > 1:
        # migrate and register the default library once, so N processes do not race on it
        serve_library(library_path, workdir, 1).stop(timeout=30)
        env["SKILLMATCH_AUTO_MIGRATE"] = "false"
    if shared_socket:
        args = ["--workers", str(workers)]
        return start_server(env, workdir, ready_path="/healthz", uvicorn_args=args)
    return start_server(env, workdir, ready_path="/healthz", workers=workers)


def random_goal_task(rng: random.Random) -> dict[str, Any]:
    """A planar goal task as clients send it: a target uniform in the arena, to 0.1 (the load
    benches' tasks nobody sent before)."""
    return {
        "goal": {
            "feature": "pos",
            "target": [round(rng.uniform(-120, 120), 1), round(rng.uniform(-120, 120), 1)],
        }
    }


def pct(values: list[float], q: float) -> float:
    """The ``q``-th percentile of ``values`` (nearest rank; NaN for none)."""
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, max(0, int(round(q / 100 * (len(s) - 1)))))]


def mean_se(xs: list[float]) -> tuple[float, float]:
    """Mean and standard error of ``xs`` (the error is 0 for a single value)."""
    if len(xs) < 2:
        return xs[0], 0.0
    return statistics.mean(xs), statistics.stdev(xs) / math.sqrt(len(xs))


def read_lines(files: list[str], marker: str) -> list[dict]:
    """The JSON lines of earlier runs' outputs that contain ``marker`` (per-goal lines)."""
    return [json.loads(x) for f in files for x in Path(f).read_text().splitlines() if marker in x]
