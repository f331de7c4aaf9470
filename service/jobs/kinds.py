"""The job bodies: finetune, evaluate, fit_dynamics (pretrain: ``service.jobs.pretrain_job``).

Delivery is at-least-once, so every body is safe to run again:

- ``pretrain`` registers its library version exactly once. The version's lineage names the
  job; a retry first looks for a version with that lineage (registered by an attempt that died
  before it could record success) and returns it; else it registers a finished artifact an
  earlier attempt left in the job's scratch dir (its last checkpoint: the trained library); else
  it trains from scratch (CIC pretraining has no mid-run checkpoints). The registration itself
  runs in a transaction opened by a fenced write on the job row, so a worker that lost its
  lease cannot register.
- ``finetune`` selects (or takes) z, trains, and stores the finetuned policy in the
  content-addressed artifact store (idempotent by digest); a finished artifact of an earlier
  attempt is reused.
- ``evaluate`` is a pure function of its params; a retry recomputes it.
- ``fit_dynamics`` fits a new dynamics model for the pinned version and registers the result
  as a new version exactly once, like ``pretrain``: a version with the job's lineage is
  returned, else a finished artifact of an earlier attempt is registered, else it fits again.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from service import registration
from service.contexts import warm_context
from service.db.models import Library, LibraryVersion
from service.jobs.execution import Work, WorkCall
from service.jobs.executors import executor_for
from service.jobs.params import PIN, EvaluateParams, FinetuneParams, FitDynamicsParams, Resources
from service.jobs.runner import JobContext, JobFailed
from service.jobs.work import evaluate_work, finetune_work, fit_dynamics_work
from service.registration import RegisteredVersion
from trainer.library.format import LibraryError, read_manifest, verify_library

log = logging.getLogger(__name__)

JOB_LOG_EVERY = 50  # CIC updates between progress points (cancel and metrics granularity)

P = TypeVar("P", bound=BaseModel)


def parse_params(ctx: JobContext, model: type[P]) -> P:
    """The job's stored params, validated by its kind's params model (without the pin)."""
    try:
        return model.model_validate({k: v for k, v in ctx.params.items() if k != PIN})
    except ValidationError as e:
        raise JobFailed("invalid_params", f"the job's params are not valid: {e}") from None


def version_of_job(
    session: Session, job_id: str, member: int | None = None
) -> tuple[str, LibraryVersion] | None:
    """The library version registered by job ``job_id`` (lineage.job_id), if any; of a sweep,
    the one of its run ``member`` (lineage.sweep.index)."""
    query = (
        select(Library.name, LibraryVersion)
        .join(Library, Library.id == LibraryVersion.library_id)
        .where(LibraryVersion.lineage["job_id"].as_string() == job_id)
    )
    if member is not None:
        query = query.where(LibraryVersion.lineage["sweep"]["index"].as_integer() == member)
    row = session.execute(query.order_by(LibraryVersion.id).limit(1)).first()
    return (row[0], row[1]) if row is not None else None


def finished_artifact(workdir: Path, name: str) -> Path | None:
    """A complete artifact ``attempt-*/<name>`` an earlier attempt wrote (checksums OK)."""
    for p in sorted(workdir.glob(f"attempt-*/{name}")):
        try:
            verify_library(p)
        except LibraryError:
            continue
        return p
    return None


def fresh_output(ctx: JobContext, name: str) -> Path:
    out = ctx.workdir / f"attempt-{ctx.attempt}" / name
    if out.exists():
        shutil.rmtree(out)
    return out


def register_result(
    ctx: JobContext,
    name: str,
    artifact: Path,
    *,
    member: int | None = None,
    scratch: Path | None = None,
    **lineage: Any,
) -> RegisteredVersion:
    """The job's artifact (of a sweep: its run ``member``'s) registered once
    (``register_fenced``), its lineage naming the job and ``lineage``'s entries; ``scratch``
    (default: the job's whole work directory) is removed afterwards."""
    ctx.check_stop()
    head = {
        "job_id": ctx.job_id,
        "kind": ctx.claimed.kind,
        "attempt": ctx.attempt,
        "params": ctx.params,
    }
    reg = register_fenced(
        ctx, name, artifact, {**head, **lineage}, ctx.params.get("description", ""), member
    )
    ctx.log(f"registered {reg.library}@{reg.version} ({reg.digest[:12]})")
    shutil.rmtree(scratch or ctx.workdir, ignore_errors=True)
    if reg.created and ctx.state.settings.warm_contexts:
        # Stored beside the artifacts: the first /select on the new version, in any server
        # process, loads it instead of building it.
        warm_context(ctx.state, reg.digest)
        ctx.log("matching context stored")
    return reg


def register_fenced(
    ctx: JobContext,
    name: str,
    artifact: Path,
    lineage: dict[str, Any],
    description: str,
    member: int | None = None,
) -> RegisteredVersion:
    """Register ``artifact`` as the next version of ``name``, exactly once per job (per run
    ``member`` of a sweep)."""
    with ctx.state.sessions() as session:
        ctx.fence(session)  # holds the job row (PG) / the write lock (SQLite) to the commit
        found = version_of_job(session, ctx.job_id, member)
        if found is not None:
            session.commit()
            lib_name, row = found
            return RegisteredVersion(lib_name, row.version, row.digest, False, row.id)
        return registration.register_version(
            session, name, artifact, lineage, store=ctx.state.store, description=description
        )


def _registered(name: str, version: int, digest: str, created: bool) -> dict[str, Any]:
    """The head of a job result that registered (or found) a library version."""
    return {
        "library": name,
        "version": version,
        "ref": f"{name}@{version}",
        "digest": digest,
        "created": created,
    }


def version_result(
    name: str, version: int, digest: str, created: bool, manifest: dict[str, Any]
) -> dict[str, Any]:
    training = manifest.get("training", {})
    return {
        **_registered(name, version, digest, created),
        "env": manifest.get("env"),
        "skill_dim": manifest.get("skill_dim"),
        "env_steps": training.get("env_steps"),
        "updates": training.get("updates"),
        "wall_s": training.get("wall_s"),
        "final_metrics": training.get("final_metrics"),
    }


def _payload(ctx: JobContext) -> dict[str, Any]:
    """What a job's ``Work`` gets: its params (without the pin), its identity, its threads."""
    return {
        "params": {k: v for k, v in ctx.params.items() if k != PIN},
        "job": {"id": ctx.job_id, "attempt": ctx.attempt},
        "threads": ctx.state.settings.torch_threads,
    }


def _run_work(
    ctx: JobContext, work: Work, resources: Resources, out: Path
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``work`` on the job's pinned library, through the configured executor."""
    library = ctx.state.store.path(ctx.params[PIN]["digest"])
    ctx.state.store.verify(ctx.params[PIN]["digest"])  # gone or corrupted: artifact_corrupted
    try:
        call = WorkCall(work, library, _payload(ctx), out)
        return executor_for(ctx.state.settings).call(ctx, call, resources)
    except InterruptedError:
        ctx.check_stop()
        raise


def run_finetune(ctx: JobContext) -> dict[str, Any]:
    params = parse_params(ctx, FinetuneParams)
    artifact = finished_artifact(ctx.workdir, "policy")
    node: dict[str, Any] | None = None
    if artifact is not None:
        ctx.log(
            f"resuming from the finetuned policy an earlier attempt left ({artifact.parent.name})"
        )
        made = read_manifest(artifact)[0]
        summary = {"skill": made["skill"], "selection": made.get("selection")}
    else:
        artifact = fresh_output(ctx, "policy")
        summary, node = _run_work(ctx, finetune_work, params.resources, artifact)
    stored = ctx.state.store.put(artifact)
    m = stored.manifest
    shutil.rmtree(ctx.workdir, ignore_errors=True)
    curve = [{"step": int(pt["step"]), "eval_return": pt["eval_return"]} for pt in m["curve"]]
    return {
        "library": ctx.params[PIN],
        "skill": summary["skill"],
        "selection": summary["selection"],
        "zero_shot_return": m["zero_shot_return"],
        "final_return": m["final_return"],
        "improvement": m["final_return"] - m["zero_shot_return"],
        "curve": curve,
        "env_steps": m["training"]["env_steps"],
        "updates": m["training"]["updates"],
        "wall_s": m["training"]["wall_s"],
        "artifact": {
            "digest": stored.digest,  # in the artifact store; its server path is not shown
            "size_bytes": stored.size_bytes,
            "kind": m.get("kind"),
        },
        "node": node,
    }


def run_evaluate(ctx: JobContext) -> dict[str, Any]:
    params = parse_params(ctx, EvaluateParams)
    res, node = _run_work(ctx, evaluate_work, params.resources, ctx.workdir / "unused")
    for i, (m, v) in enumerate(res["methods"].items()):
        ctx.metric(
            i + 1,
            {
                "method": m,
                "return_mean": v["return_mean"],
                "return_se": v["return_se"],
                "normalized": v["normalized"],
                "env_steps": v["env_steps"],
            },
        )
    ctx.progress(len(res["methods"]), len(res["methods"]))
    return {"library": ctx.params[PIN], "task": params.task, **res, "node": node}


def _fit_result(
    name: str, version: int, digest: str, created: bool, manifest: dict[str, Any], parent: Any
) -> dict[str, Any]:
    dynamics = manifest.get("dynamics", {})
    return {
        **_registered(name, version, digest, created),
        "parent": parent,
        "config": dynamics.get("config"),
        "held_out": dynamics.get("held_out"),
        "selection": manifest.get("selection"),
    }


def run_fit_dynamics(ctx: JobContext) -> dict[str, Any]:
    # The source version was pinned and the new version's library name resolved at submit time.
    name, parent = ctx.params["name"], ctx.params[PIN]
    with ctx.state.sessions() as session:
        found = version_of_job(session, ctx.job_id)
        if found is not None:
            lib_name, row = found
            ctx.log(f"{lib_name}@{row.version} was already registered by this job; not fitting")
            return _fit_result(lib_name, row.version, row.digest, False, row.manifest, parent)
    artifact = finished_artifact(ctx.workdir, "library")
    if artifact is not None:
        ctx.log(f"resuming from the library an earlier attempt left ({artifact.parent.name})")
    else:
        params = parse_params(ctx, FitDynamicsParams)
        ctx.log(f"fitting a dynamics model for {parent['ref']} ({params.steps} steps per member)")
        artifact = fresh_output(ctx, "library")
        _, node = _run_work(ctx, fit_dynamics_work, params.resources, artifact)
        ctx.log(f"fitted on {node.get('host')} ({node['executor']})")
    manifest, _ = read_manifest(artifact)
    reg = register_result(ctx, name, artifact, parent=parent, dynamics=manifest.get("dynamics", {}))
    return _fit_result(reg.library, reg.version, reg.digest, reg.created, manifest, parent)
