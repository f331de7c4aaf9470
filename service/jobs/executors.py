"""Where a job's pretraining runs: in the worker's own thread, or as Ray tasks on a cluster.

A worker always claims the job, heartbeats its lease, buffers its events and registers what
it produced (``service.jobs.runner`` / ``pretrain_job``); an executor only runs the training of
the job's runs (one, or a sweep's members) and hands each finished library back, on the
worker's thread, as soon as it is done. ``SKILLMATCH_EXECUTOR`` picks one: ``inprocess`` (the
default; the runs one after another) or ``ray`` (``service.jobs.ray_executor``; the runs in
parallel, each a Ray task with the job's declared resources).
"""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from service.config import Settings
from service.jobs.params import Resources, SweepMember
from service.jobs.runner import JobContext
from trainer.pipelines.train_library import train_library
from trainer.pretrain.loop import PretrainConfig


@dataclass(frozen=True)
class Run:
    """One pretraining run of a job: its member, its config, where its library goes."""

    member: SweepMember
    cfg: PretrainConfig
    out: Path
    extra: dict[str, Any]
    sweep: bool  # the job is a sweep (its metric points name the member)


@dataclass(frozen=True)
class RunDone:
    """A finished run: its library on the worker's disk, and where and how long it ran."""

    run: Run
    artifact: Path
    node: dict[str, Any]
    wall_s: float


OnDone = Callable[[RunDone], None]


class Reporter(Protocol):
    """Where a job's computation reports: the job itself (``JobContext``), or a Ray queue."""

    def progress(self, step: int, total: int | None) -> None: ...

    def metric(self, step: int, values: dict[str, Any]) -> None: ...

    def log(self, message: str, level: str = "info", **data: Any) -> None: ...

    def should_stop(self) -> bool: ...


# A job's computation, free of the service's state so that it can run on another machine:
# (its library's directory, its payload, where it reports, where it writes its artifact if it
# makes one) -> its summary (JSON). It raises InterruptedError when told to stop.
Work = Callable[[Path, dict[str, Any], Reporter, Path], dict[str, Any]]


class Executor(Protocol):
    name: str

    def run(self, ctx: JobContext, runs: list[Run], resources: Resources, on_done: OnDone) -> None:
        """Train every run, calling ``on_done`` on this thread as each one finishes; raise
        ``JobStopped`` (``ctx.check_stop``) when the job must stop, and any other exception
        when a run was lost (the queue re-queues the job; finished runs are registered)."""
        ...

    def call(
        self,
        ctx: JobContext,
        work: Work,
        library: Path,
        payload: dict[str, Any],
        resources: Resources,
        out: Path,
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Run ``work`` on the job's library; its summary and where it ran. Its artifact, if
        it wrote one, is at ``out`` on this host afterwards."""
        ...


@dataclass
class Progress:
    """The job's progress over its runs: the sum of their env steps; metric points carry the
    member's index when the job is a sweep."""

    ctx: JobContext
    runs: list[Run]
    _steps: dict[int, int] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.total = sum(r.cfg.steps for r in self.runs)
        self.sweep = any(r.sweep for r in self.runs)
        self.ctx.progress(0, self.total)

    def update(self, index: int, step: int, metrics: dict[str, Any] | None) -> None:
        with self._lock:
            self._steps[index] = step
            done = sum(self._steps.values())
        self.ctx.progress(done, self.total)
        if metrics:
            self.metric(index, step, metrics)

    def metric(self, index: int, step: int, values: dict[str, Any]) -> None:
        self.ctx.metric(step, {**values, "member": index} if self.sweep else values)


def this_node(executor: str) -> dict[str, Any]:
    return {"executor": executor, "host": socket.gethostname(), "pid": os.getpid()}


class InProcessExecutor:
    """The runs one after another in the worker's thread (the embedded default)."""

    name = "inprocess"

    def run(self, ctx: JobContext, runs: list[Run], resources: Resources, on_done: OnDone) -> None:
        tracker = Progress(ctx, runs)
        for run in runs:
            ctx.check_stop()
            index = run.member.index

            def progress(step: int, total: int, metrics: dict[str, float], i: int = index) -> bool:
                tracker.update(i, step, metrics)
                return not ctx.should_stop()

            t0 = time.perf_counter()
            try:
                artifact, _ = train_library(run.cfg, run.out, progress, extra=run.extra)
            except InterruptedError:
                ctx.check_stop()
                raise
            on_done(RunDone(run, artifact, this_node(self.name), time.perf_counter() - t0))

    def call(
        self,
        ctx: JobContext,
        work: Work,
        library: Path,
        payload: dict[str, Any],
        resources: Resources,
        out: Path,
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        return work(library, payload, ctx, out), this_node(self.name)


def executor_for(settings: Settings) -> Executor:
    if settings.executor == "ray":
        from service.jobs.ray_executor import RayExecutor

        return RayExecutor(settings.ray_address)
    return InProcessExecutor()
