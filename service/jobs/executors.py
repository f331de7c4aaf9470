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
import time
from typing import Any

from service.config import Settings
from service.jobs.execution import Executor, OnDone, Progress, Run, RunDone, WorkCall
from service.jobs.params import Resources
from service.jobs.runner import JobContext
from trainer.pipelines.train_library import train_library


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
        self, ctx: JobContext, call: WorkCall, resources: Resources
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        return call.work(call.library, call.payload, ctx, call.out), this_node(self.name)


def executor_for(settings: Settings) -> Executor:
    if settings.executor == "ray":
        from service.jobs.ray_executor import RayExecutor

        return RayExecutor(settings.ray_address)
    return InProcessExecutor()
