"""``skillmatch serve --workers N``: N server processes, each with its own listening socket.

uvicorn's own ``--workers`` shares one listening socket between its processes. Whichever process
wakes first accepts, so with long-lived keep-alive connections one process can end up with
most of them. On this 2-core machine, 16 clients gave one process 17 s of CPU and the other 5 s
(docs/benchmarks.md). Here every process binds its own socket to the same address with
``SO_REUSEPORT``, and the kernel spreads new connections over the sockets. With batching off
(SKILLMATCH_SELECT_BATCHING=false) each process gets ``cpu_count // N`` selection threads unless
``SKILLMATCH_SELECT_CONCURRENCY`` says otherwise, so N processes do not oversubscribe the cores;
with it on, ``select_batch_max`` each, whose rollouts batch, and ``cpu_count // N`` batches
computed at once (service.config).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import socket
from types import FrameType

from service.config import Settings

log = logging.getLogger(__name__)


def _listen(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.bind((host, port))
    return sock


def _serve_one(host: str, port: int, log_level: str, access_log: bool) -> None:
    import uvicorn

    config = uvicorn.Config(
        "service.app:create_app", factory=True, log_level=log_level, access_log=access_log
    )
    uvicorn.Server(config).run(sockets=[_listen(host, port)])


def serve(host: str, port: int, workers: int, log_level: str, access_log: bool) -> int:
    """Run ``workers`` server processes on host:port until SIGINT or SIGTERM; their worst exit
    code."""
    if not hasattr(socket, "SO_REUSEPORT"):
        raise RuntimeError("SO_REUSEPORT is not available on this platform")
    _listen(host, port).close()  # fail here, once, if the address is taken
    share = str(max(1, (os.cpu_count() or 1) // workers))
    os.environ.setdefault("SKILLMATCH_SELECT_BATCH_PARALLEL", share)
    if not Settings().select_batching:  # batching needs overlapping selections (config.py)
        os.environ.setdefault("SKILLMATCH_SELECT_CONCURRENCY", share)
    ctx = multiprocessing.get_context("spawn")
    procs = [
        ctx.Process(target=_serve_one, args=(host, port, log_level, access_log), daemon=False)
        for _ in range(workers)
    ]

    def stop(signum: int, _frame: FrameType | None) -> None:
        log.info("stopping %d server processes (signal %d)", len(procs), signum)
        for p in procs:
            if p.is_alive() and p.pid is not None:
                os.kill(p.pid, signal.SIGTERM)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    for p in procs:
        p.start()
    log.info("serving on %s:%d with %d processes (SO_REUSEPORT)", host, port, workers)
    for p in procs:
        p.join()
    # uvicorn re-raises the signal it shut down on, so a clean stop exits by SIGTERM/SIGINT.
    clean = {0, -signal.SIGTERM, -signal.SIGINT}
    return max((0 if p.exitcode in clean else abs(p.exitcode or 1)) for p in procs)
