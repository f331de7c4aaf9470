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

from service.errors import ServiceError
from service.jobs.execution import OnDone, Progress, Run, RunDone, Work, WorkCall
from service.jobs.params import Resources
from service.jobs.runner import JobContext, JobFailed
from trainer.library.format import MANIFEST, read_manifest
from trainer.pipelines.train_library import train_library
from trainer.pretrain.loop import PretrainConfig
from trainer.spec import SpecError

log = logging.getLogger(__name__)

POLL_S = 0.25  # how often the worker forwards progress and looks at the stop flag
PROGRESS_EVERY_S = 0.5  # a task sends a progress point at most this often
_connect_lock = threading.Lock()
# Failures of the job itself, raised by its work on a node: failed for good, as in-process.
PERMANENT = (JobFailed, ServiceError, SpecError)


def train_on_node(
    cfg: PretrainConfig, extra: dict[str, Any], index: int, progress_q: Any
) -> dict[str, Any]:
    """The body of one Ray task: train, then return the library's files and where it ran."""
    import torch

    torch.set_num_threads(cfg.threads)
    node = _node()
    reporter = NodeReporter(progress_q, member=index)
    reporter.log(_started(node), member=index, node=node)
    last = [0.0]

    def progress(step: int, total: int, metrics: dict[str, float]) -> bool:
        now = time.monotonic()
        if now - last[0] >= PROGRESS_EVERY_S or step >= total:
            last[0] = now
            reporter.progress(step, total)
            reporter.metric(step, metrics)
        return True

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="skillmatch-ray-") as tmp:
        path, _ = train_library(cfg, Path(tmp) / "library", progress, extra=extra)
        files = read_files(path)
    return {"files": files, "node": node, "wall_s": time.perf_counter() - t0}


def _started(node: dict[str, Any]) -> str:
    return f"started on Ray node {node['node_id'][:12]} ({node['host']}, pid {node['pid']})"


def read_files(path: Path) -> dict[str, bytes]:
    """An artifact directory's files by their manifest's names (manifest.json included)."""
    manifest, _ = read_manifest(path)
    return {name: (path / name).read_bytes() for name in [MANIFEST, *manifest["files"]]}


class NodeReporter:
    """A ``Reporter`` on a Ray node: everything goes to the worker through the queue, fire
    and forget; a stop comes as ``ray.cancel`` instead."""

    def __init__(self, progress_q: Any, member: int | None = None) -> None:
        self._q = progress_q
        self._member = member  # a sweep's run: its index (its progress is summed over runs)

    def _send(self, *item: Any) -> None:
        # Fire and forget (the queue is unbounded): a task blocked in ray.get would lend its
        # CPU to another task, and the cluster would run more runs than it has CPUs.
        self._q.actor.put_nowait.remote((self._member, *item))

    def progress(self, step: int, total: int | None) -> None:
        self._send("progress", step, total)

    def metric(self, step: int, values: dict[str, Any]) -> None:
        self._send("metric", step, values)

    def log(self, message: str, level: str = "info", **data: Any) -> None:
        self._send("log", message, level, data)

    def should_stop(self) -> bool:
        return False


def call_on_node(
    work: Work, files: dict[str, bytes], payload: dict[str, Any], threads: int, progress_q: Any
) -> dict[str, Any]:
    """The body of a Ray task running a job's ``Work`` on a copy of its library."""
    import torch

    torch.set_num_threads(threads)
    node = _node()
    reporter = NodeReporter(progress_q)
    reporter.log(_started(node), node=node)
    with tempfile.TemporaryDirectory(prefix="skillmatch-ray-") as tmp:
        library = write_files(Path(tmp) / "library", files)
        out = Path(tmp) / "out"
        value = work(library, payload, reporter, out)
        made = read_files(out) if (out / MANIFEST).is_file() else {}
    return {"value": value, "files": made, "node": node}


def _node() -> dict[str, Any]:
    import ray

    return {
        "executor": "ray",
        "node_id": ray.get_runtime_context().get_node_id(),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "started_unix": round(time.time(), 3),  # where a sweep's time goes: bench.science.ray_sweep
    }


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
                self._relay(ctx, progress_q, tracker)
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
            self._relay(ctx, progress_q, tracker)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            progress_q.shutdown(force=True)
        if lost:
            names = ", ".join(f"{r.member.label()} ({why})" for r, why in lost)
            raise RunLost(f"{len(lost)} of {len(runs)} runs were lost on the cluster: {names}")

    def call(
        self, ctx: JobContext, call: WorkCall, resources: Resources
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        ray = self._connect()
        from ray.exceptions import RayError, RayTaskError
        from ray.util.queue import Queue

        progress_q = Queue(actor_options={"num_cpus": 0})
        ref = (
            ray.remote(call_on_node)
            .options(
                num_cpus=resources.num_cpus,
                num_gpus=resources.num_gpus,
                max_retries=0,
                name=f"{ctx.claimed.kind}-{ctx.job_id[:8]}",
            )
            .remote(
                call.work,
                read_files(call.library),
                call.payload,
                max(1, int(resources.num_cpus)),
                progress_q,
            )
        )
        done = False
        try:
            while not done:
                done = bool(ray.wait([ref], timeout=POLL_S)[0])
                self._relay(ctx, progress_q)
                if not done and ctx.should_stop():
                    ray.cancel(ref, force=True)
                    ctx.log("stopping: the Ray task was cancelled")
                    ctx.check_stop()
            self._relay(ctx, progress_q)
            try:
                result = ray.get(ref)
            except RayTaskError as e:
                if isinstance(e.cause, PERMANENT):
                    raise e.cause from None  # the job's own failure, as in-process
                raise RunLost(f"the Ray task raised {type(e.cause).__name__}: {e.cause}") from None
            except RayError as e:
                ctx.log(f"the Ray task was lost ({type(e).__name__})", "warning")
                raise RunLost(f"the Ray task was lost ({type(e).__name__})") from None
        finally:
            if not done:
                ray.cancel(ref, force=True)
            progress_q.shutdown(force=True)
        if result["files"]:
            write_files(call.out, result["files"])
        return result["value"], result["node"]

    @staticmethod
    def _relay(ctx: JobContext, progress_q: Any, tracker: Progress | None = None) -> None:
        """The tasks' reports into the job; a sweep run's progress and metric points through
        ``tracker`` (summed over runs, points tagged with the run)."""
        try:
            items = progress_q.get_nowait_batch(progress_q.qsize())
        except Exception:  # noqa: BLE001 - the queue actor is gone: nothing more to relay
            return
        for member, kind, *rest in items:
            if kind == "log":
                message, level, data = rest
                ctx.log(message, level, **data)
            elif tracker is not None and member is not None:
                if kind == "progress":
                    tracker.update(member, rest[0], None)
                else:
                    tracker.metric(member, rest[0], rest[1])
            elif kind == "progress":
                ctx.progress(rest[0], rest[1])
            else:
                ctx.metric(rest[0], rest[1])
