"""Pretraining runs as Ray tasks (``SKILLMATCH_EXECUTOR=ray``, cluster at ``RAY_ADDRESS``).

The worker that claimed the job stays its owner: it keeps the lease alive (its heartbeat
thread), forwards the tasks' progress and metric points to the job (a ``ray.util.queue.Queue``
the tasks write to), registers each finished library itself, exactly once, and honours a
cancel or a lost lease with ``ray.cancel(force=True)``. A task returns its library's files as
bytes (a few MB), so the cluster needs no storage shared with the worker.

Ray's own task retries are off (``max_retries=0``): a run lost with its Ray worker or node ends
the attempt with an error once the job's other runs have finished and registered, and the
queue re-queues the job as it does any failed attempt; the next attempt re-runs only the runs
that have no version yet.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
import tempfile
import threading
import time
from pathlib import Path, PurePosixPath
from typing import Any

from service.jobs.executors import OnDone, Progress, Run, RunDone
from service.jobs.params import Resources
from service.jobs.runner import JobContext
from trainer.library import MANIFEST, read_manifest
from trainer.pretrain import PretrainConfig
from trainer.train_library import train_library

log = logging.getLogger(__name__)

POLL_S = 0.25  # how often the worker forwards progress and looks at the stop flag
PROGRESS_EVERY_S = 0.5  # a task sends a progress point at most this often
_connect_lock = threading.Lock()


def train_on_node(
    cfg: PretrainConfig, extra: dict[str, Any], index: int, progress_q: Any
) -> dict[str, Any]:
    """The body of one Ray task: train, then return the library's files and where it ran."""
    import ray
    import torch

    torch.set_num_threads(cfg.threads)
    node = {
        "executor": "ray",
        "node_id": ray.get_runtime_context().get_node_id(),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "started_unix": round(time.time(), 3),  # where a sweep's time goes (bench/ray_sweep.py)
    }

    def report(item: tuple[Any, ...]) -> None:
        # Fire and forget (the queue is unbounded): a task blocked in ray.get would lend its
        # CPU to another task, and the cluster would run more runs than it has CPUs.
        progress_q.actor.put_nowait.remote(item)

    report(("start", index, node))
    last = [0.0]

    def progress(step: int, total: int, metrics: dict[str, float]) -> bool:
        now = time.monotonic()
        if now - last[0] >= PROGRESS_EVERY_S or step >= total:
            last[0] = now
            report(("progress", index, step, metrics))
        return True

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="skillmatch-ray-") as tmp:
        path, _ = train_library(cfg, Path(tmp) / "library", progress, extra=extra)
        manifest, _ = read_manifest(path)
        files = {name: (path / name).read_bytes() for name in [MANIFEST, *manifest["files"]]}
    return {"files": files, "node": node, "wall_s": time.perf_counter() - t0}


def write_files(out: Path, files: dict[str, bytes]) -> Path:
    """A task's library written under ``out``; names are the manifest's relative paths."""
    out.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        rel = PurePosixPath(name)
        if rel.is_absolute() or ".." in rel.parts or not rel.parts:
            raise ValueError(f"a Ray task returned a file outside its library: {name!r}")
        dest = out.joinpath(*rel.parts)
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_bytes(data)
    return out


class RunLost(RuntimeError):
    """A run's Ray task did not return a library (its worker or node died, or it raised)."""


class RayExecutor:
    name = "ray"

    def __init__(self, address: str | None) -> None:
        self.address = address

    def _connect(self) -> Any:
        import ray

        with _connect_lock:
            if not ray.is_initialized():
                try:
                    ray.init(
                        address=self.address or "auto",
                        namespace="skillmatch",
                        log_to_driver=False,
                        logging_level=logging.WARNING,
                    )
                except Exception as e:  # re-queued: the cluster may be back for the retry
                    where = self.address or "auto"
                    raise RunLost(f"cannot reach the Ray cluster at {where}: {e}") from None
                log.info("connected to the Ray cluster at %s", self.address or "auto")
        return ray

    def run(self, ctx: JobContext, runs: list[Run], resources: Resources, on_done: OnDone) -> None:
        ray = self._connect()
        from ray.exceptions import RayError
        from ray.util.queue import Queue

        tracker = Progress(ctx, runs)
        progress_q = Queue(actor_options={"num_cpus": 0})
        task = ray.remote(train_on_node)
        refs = {
            task.options(
                num_cpus=resources.num_cpus,
                num_gpus=resources.num_gpus,
                max_retries=0,
                name=f"pretrain-{ctx.job_id[:8]}-{r.member.index}",
            ).remote(
                # the task's torch threads are the CPUs it asked for
                dataclasses.replace(r.cfg, threads=max(1, int(resources.num_cpus))),
                r.extra,
                r.member.index,
                progress_q,
            ): r
            for r in runs
        }
        pending = list(refs)
        lost: list[tuple[Run, str]] = []
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1, timeout=POLL_S)
                self._forward(ctx, progress_q, tracker)
                for ref in ready:
                    run = refs[ref]
                    try:
                        out = ray.get(ref)
                    except RayError as e:
                        reason = type(e).__name__
                        ctx.log(
                            f"{run.member.label()}: the Ray task was lost ({reason})", "warning"
                        )
                        lost.append((run, reason))
                        continue
                    artifact = write_files(run.out, out["files"])
                    tracker.update(run.member.index, run.cfg.steps, None)
                    on_done(RunDone(run, artifact, out["node"], float(out["wall_s"])))
                if ctx.should_stop():
                    for ref in pending:
                        ray.cancel(ref, force=True)
                    ctx.log(f"stopping: {len(pending)} Ray tasks cancelled")
                    ctx.check_stop()
            self._forward(ctx, progress_q, tracker)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            progress_q.shutdown(force=True)
        if lost:
            names = ", ".join(f"{r.member.label()} ({why})" for r, why in lost)
            raise RunLost(f"{len(lost)} of {len(runs)} runs were lost on the cluster: {names}")

    @staticmethod
    def _forward(ctx: JobContext, progress_q: Any, tracker: Progress) -> None:
        try:
            items = progress_q.get_nowait_batch(progress_q.qsize())
        except Exception:  # noqa: BLE001 - the queue actor is gone: no more progress to show
            return
        for item in items:
            if item[0] == "start":
                _, index, node = item
                ctx.log(
                    f"run {index} started on Ray node {node['node_id'][:12]} "
                    f"({node['host']}, pid {node['pid']})",
                    member=index,
                    node=node,
                )
            else:
                _, index, step, metrics = item
                tracker.update(index, step, metrics)
