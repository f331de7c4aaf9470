"""What the bench scripts share: a skillmatch server of their own on a free loopback port
(``service.devserver``), and the options the EPIC benches share.

The scripts run as ``python bench/<name>.py``, so this directory is ``sys.path[0]`` and they
``import _support``.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from service import devserver

if TYPE_CHECKING:
    from trainer.library.format import SkillLibrary
    from trainer.selection.matching import Matching
    from trainer.spec import CompiledTask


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
    import random

    from trainer.assets import default_library_path
    from trainer.library.format import load_library
    from trainer.selection.matching import Matching, sampling_config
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
