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
from typing import Any

from service.jobs.executors import Run, RunDone, executor_for
from service.jobs.kinds import (
    JOB_LOG_EVERY,
    finished_artifact,
    fresh_output,
    parse_params,
    register_result,
    version_of_job,
    version_result,
)
from service.jobs.params import PretrainParams, SweepMember
from service.jobs.runner import JobContext
from trainer.library import read_manifest


def _is_sweep(params: dict[str, Any]) -> bool:
    return params.get("seeds") is not None or params.get("grid") is not None


def _run_dir(member: SweepMember, sweep: bool) -> str:
    return f"member-{member.index}/library" if sweep else "library"


def run_pretrain(ctx: JobContext) -> dict[str, Any]:
    # The library name was resolved at submit time. A single run's params are re-validated
    # only where they are used, for training: a retry that registers must not fail on them.
    name = ctx.params["library"]
    sweep = _is_sweep(ctx.params)
    if not sweep:
        with ctx.state.sessions() as session:
            found = version_of_job(session, ctx.job_id)
        if found is not None:
            lib_name, row = found
            ctx.log(f"{lib_name}@{row.version} was already registered by this job; not training")
            return version_result(lib_name, row.version, row.digest, False, row.manifest)
        artifact = finished_artifact(ctx.workdir, "library")
        if artifact is not None:
            ctx.log(
                f"resuming from the trained library an earlier attempt left ({artifact.parent.name})"
            )
            manifest, _ = read_manifest(artifact)
            reg = register_result(ctx, name, artifact, training=manifest.get("training", {}))
            return version_result(reg.library, reg.version, reg.digest, reg.created, manifest)
    params = parse_params(ctx, PretrainParams)
    params.hyperparameters.log_every = params.hyperparameters.log_every or JOB_LOG_EVERY
    results: dict[int, dict[str, Any]] = {}
    todo: list[Run] = []
    for member in params.members():
        if sweep and _known(ctx, name, member, results):
            continue
        cfg = params.config(threads=ctx.state.settings.torch_threads, member=member)
        extra = {"training_job": {"id": ctx.job_id, "attempt": ctx.attempt}}
        if sweep:
            extra["training_job"]["sweep"] = _member_entry(member)
        out = fresh_output(ctx, _run_dir(member, sweep))
        todo.append(Run(member, cfg, out, extra, sweep))

    executor = executor_for(ctx.state.settings)

    def register(done: RunDone) -> None:
        m = done.run.member
        manifest, _ = read_manifest(done.artifact)
        lineage: dict[str, Any] = {"training": manifest.get("training", {}), "node": done.node}
        if sweep:
            lineage["sweep"] = _member_entry(m)
        reg = register_result(
            ctx,
            name,
            done.artifact,
            member=m.index if sweep else None,
            scratch=done.artifact.parent if sweep else None,
            **lineage,
        )
        results[m.index] = {
            **version_result(reg.library, reg.version, reg.digest, reg.created, manifest),
            **({"member": _member_entry(m)} if sweep else {}),
            "node": done.node,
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


def _known(ctx: JobContext, name: str, member: SweepMember, results: dict[int, Any]) -> bool:
    """A sweep run already done by an earlier attempt: its version found (or its finished
    library registered now) and put into ``results``."""
    with ctx.state.sessions() as session:
        found = version_of_job(session, ctx.job_id, member=member.index)
    if found is not None:
        lib_name, row = found
        results[member.index] = {
            **version_result(lib_name, row.version, row.digest, False, row.manifest),
            "member": _member_entry(member),
            "node": (row.lineage or {}).get("node"),
        }
        return True
    artifact = finished_artifact(ctx.workdir, _run_dir(member, True))
    if artifact is None:
        return False
    manifest, _ = read_manifest(artifact)
    reg = register_result(
        ctx,
        name,
        artifact,
        member=member.index,
        scratch=artifact.parent,
        training=manifest.get("training", {}),
        sweep=_member_entry(member),
    )
    results[member.index] = {
        **version_result(reg.library, reg.version, reg.digest, reg.created, manifest),
        "member": _member_entry(member),
        "node": None,
    }
    return True
