"""``skillmatch serve --workers 2``: two processes, each with its own SO_REUSEPORT socket on
one port; both serve, and SIGTERM stops them all."""

from __future__ import annotations

import os
import time
from pathlib import Path

import httpx

from service import devserver
from tests.service.support import Databases, migrated

HANG_GUARD_S = 120.0


def test_two_processes_serve_one_port_and_stop_together(
    tmp_path: Path, databases: Databases, library_path: Path
) -> None:
    url = migrated(databases.new("sqlite", "multi"))
    env = devserver.environment(
        tmp_path,
        {
            "SKILLMATCH_DATABASE_URL": url,
            "SKILLMATCH_WORKER": "false",
            "SKILLMATCH_WARM_CONTEXTS": "false",
            "SKILLMATCH_DEFAULT_LIBRARY_PATH": str(library_path),
        },
        unset=("SKILLMATCH_TOKENS",),
    )
    server = devserver.start_server(env, tmp_path / "server.log", workers=2)
    try:
        server.wait_ready("/readyz", timeout=HANG_GUARD_S)
        port = int(server.url.rsplit(":", 1)[1])
        end = time.monotonic() + HANG_GUARD_S
        while True:  # the second process may still be starting when the first answers
            listening = {pid: _listening_sockets(pid, port) for pid in _children(server.proc.pid)}
            serving = {pid: socks for pid, socks in listening.items() if socks}
            if len(serving) >= 2 or time.monotonic() > end:
                break
            time.sleep(0.2)
        assert len(serving) == 2, server.log()[-2000:]  # two server processes...
        (a,), (b,) = serving.values()
        assert a != b  # ...each with a socket of its own, not one shared
        for _ in range(8):  # fresh connections, each answered
            with httpx.Client(base_url=server.url, timeout=30) as c:
                assert c.get("/healthz").status_code == 200
    finally:
        code = server.stop(timeout=60)
    assert code == 0, server.log()[-2000:]
    for pid in serving:
        assert not Path(f"/proc/{pid}").exists() or _zombie(pid), f"{pid} outlived the stop"


def _children(parent: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == parent:
            out.append(int(stat.parent.name))
    return out


def _zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def _listening_sockets(pid: int, port: int) -> set[int]:
    """Inodes of the TCP sockets listening on ``port`` that process ``pid`` holds."""
    listen = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not os.path.exists(table):
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            cols = line.split()
            if int(cols[1].rsplit(":", 1)[1], 16) == port and cols[3] == "0A":
                listen.add(int(cols[9]))
    held = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            held.add(int(target[8:-1]))
    return held & listen
