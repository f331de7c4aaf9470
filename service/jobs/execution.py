"""What an executor is given and hands back (``service.jobs.executors``: in the worker's
thread; ``service.jobs.ray_executor``: as Ray tasks): a job's pretraining runs and the finished
ones, a job's other computation (``Work``) and where it reports, the ``Executor`` protocol, and
a job's progress over its runs.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from service.jobs.params import Resources
from service.jobs.pretrain_params import SweepMember
from service.jobs.runner import JobContext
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


@dataclass(frozen=True)
class WorkCall:
    """One ``Work`` of a job with what it is given: the job's library (a directory on this
    host), its payload, and where its artifact, if it writes one, is to be afterwards."""

    work: Work
    library: Path
    payload: dict[str, Any]
    out: Path


class Executor(Protocol):
    name: str

    def run(self, ctx: JobContext, runs: list[Run], resources: Resources, on_done: OnDone) -> None:
        """Train every run, calling ``on_done`` on this thread as each one finishes; raise
        ``JobStopped`` (``ctx.check_stop``) when the job must stop, and any other exception
        when a run was lost (the queue re-queues the job; finished runs are registered)."""
        ...

    def call(
        self, ctx: JobContext, call: WorkCall, resources: Resources
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Run ``call.work`` on the job's library; its summary and where it ran. Its artifact,
        if it wrote one, is at ``call.out`` on this host afterwards."""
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
