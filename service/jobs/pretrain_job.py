"""The pretrain job: one run, or a sweep (several seeds, a small grid), each registering its
own library version exactly once.

Delivery is at-least-once. A run's version carries the job in its lineage (``job_id``, and for
a sweep ``sweep.index``), so an attempt first looks for the versions earlier attempts
registered and skips those runs; then registers the finished libraries earlier attempts left
in the job's scratch dir; then trains the rest on the configured executor
(``service.jobs.executors``: in-process, one after another, or Ray tasks in parallel),
registering each as it finishes. A run lost on the cluster fails the attempt after the others
are registered, and the queue's retry re-runs only it.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from service.jobs.execution import Run, RunDone
from service.jobs.executors import executor_for
from service.jobs.kinds import (
    JOB_LOG_EVERY,
    finished_artifact,
    fresh_output,
    parse_params,
    register_result,
    version_of_job,
    version_result,
)
from service.jobs.pretrain_params import PretrainParams, SweepMember
from service.jobs.runner import JobContext
from trainer.library.format import read_manifest


def _is_sweep(params: dict[str, Any]) -> bool:
    return params.get("seeds") is not None or params.get("grid") is not None


def run_pretrain(ctx: JobContext) -> dict[str, Any]:
    # The library name was resolved at submit time. A single run's params are re-validated
    # only where they are used, for training: a retry that registers must not fail on them.
    name = ctx.params["library"]
    sweep = _is_sweep(ctx.params)
    if not sweep and (done := _earlier(ctx, name, None)) is not None:
        return done
    params = parse_params(ctx, PretrainParams)
    params.hyperparameters.log_every = params.hyperparameters.log_every or JOB_LOG_EVERY
    results: dict[int, dict[str, Any]] = {}
    todo: list[Run] = []
    for member in params.members():
        if sweep and (done := _earlier(ctx, name, member)) is not None:
            results[member.index] = done
            continue
        cfg = params.config(threads=ctx.state.settings.torch_threads, member=member)
        extra = {"training_job": {"id": ctx.job_id, "attempt": ctx.attempt}}
        if sweep:
            extra["training_job"]["sweep"] = _member_entry(member)
        out = fresh_output(ctx, _run_dir(member if sweep else None))
        todo.append(Run(member, cfg, out, extra, sweep))

    executor = executor_for(ctx.state.settings)

    def register(done: RunDone) -> None:
        m = done.run.member
        results[m.index] = {
            **_register(ctx, name, m if sweep else None, done.artifact, done.node),
            "run_s": round(done.wall_s, 1),  # training, dynamics fit and writing, where it ran
        }
        ctx.log(f"{m.label()}: trained in {done.wall_s:.1f} s on {done.node.get('host')}")

    if todo:
        cfg0 = todo[0].cfg
        ctx.log(
            f"pretraining {cfg0.algo.upper()} on {cfg0.env} (skill_dim {cfg0.skill_dim}, "
            f"{cfg0.steps} env steps; {', '.join(r.member.label() for r in todo)}) "
            f"on the {executor.name} executor"
        )
        executor.run(ctx, todo, params.resources, register)
    if not sweep:
        return {**results[0], "executor": executor.name}
    shutil.rmtree(ctx.workdir, ignore_errors=True)
    members = [results[m.index] for m in params.members()]
    return {
        "library": name,
        "sweep": True,
        "executor": executor.name,
        "versions": [r["ref"] for r in members],
        "members": members,
    }


def _member_entry(member: SweepMember) -> dict[str, Any]:
    return {"index": member.index, "seed": member.seed, "overrides": member.overrides}


def _run_dir(member: SweepMember | None) -> str:
    """Where a run's library goes in the job's scratch dir (``member``: of a sweep)."""
    return f"member-{member.index}/library" if member is not None else "library"


def _register(
    ctx: JobContext,
    name: str,
    member: SweepMember | None,
    artifact: Path,
    node: dict[str, Any] | None,
) -> dict[str, Any]:
    """Register a run's library once; its entry in the job's result."""
    manifest, _ = read_manifest(artifact)
    lineage: dict[str, Any] = {"training": manifest.get("training", {}), "node": node}
    if member is not None:
        lineage["sweep"] = _member_entry(member)
    reg = register_result(
        ctx,
        name,
        artifact,
        member=member.index if member is not None else None,
        scratch=artifact.parent if member is not None else None,
        **lineage,
    )
    return {
        **version_result(reg.library, reg.version, reg.digest, reg.created, manifest),
        **({"member": _member_entry(member)} if member is not None else {}),
        "node": node,
    }


def _earlier(ctx: JobContext, name: str, member: SweepMember | None) -> dict[str, Any] | None:
    """A run (``member``: of a sweep) an earlier attempt did: its version found, or its
    finished library registered now; its entry in the job's result (None: train it)."""
    with ctx.state.sessions() as session:
        found = version_of_job(session, ctx.job_id, member.index if member else None)
    if found is not None:
        lib_name, row = found
        ctx.log(f"{lib_name}@{row.version} was already registered by this job; not training")
        return {
            **version_result(lib_name, row.version, row.digest, False, row.manifest),
            **({"member": _member_entry(member)} if member is not None else {}),
            "node": (row.lineage or {}).get("node"),
        }
    artifact = finished_artifact(ctx.workdir, _run_dir(member))
    if artifact is None:
        return None
    ctx.log(f"resuming from the trained library an earlier attempt left ({artifact.parent.name})")
    return _register(ctx, name, member, artifact, None)
