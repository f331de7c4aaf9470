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

import dataclasses
import logging
import shutil
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from service import registry
from service.contexts import warm_context
from service.db.models import Library, LibraryVersion
from service.jobs.params import PIN, EvaluateParams, FinetuneParams, FitDynamicsParams
from service.jobs.runner import JobContext, JobFailed
from service.jsonsafe import json_safe
from service.registry import RegisteredVersion
from trainer.default_metric import resolve_metric
from trainer.evaluate import EvalBudget, evaluate_task
from trainer.finetune import FinetuneConfig, finetune, write_finetuned
from trainer.fit_model import CannotFitModel, fit_library_model
from trainer.library import LibraryError, SkillLibrary, read_manifest, verify_library
from trainer.matching import Matching, sampling_config, select_for_task
from trainer.methods import DEFAULT_METHOD, get_method
from trainer.spec import CompiledTask, compile_task

log = logging.getLogger(__name__)

JOB_LOG_EVERY = 50  # CIC updates between progress points (cancel and metrics granularity)
CURVE_POINTS = 20  # default finetune eval points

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
        return registry.register_version(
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


def _library(ctx: JobContext) -> SkillLibrary:
    return ctx.state.libraries.get(ctx.params[PIN]["digest"])


def _task(task: dict[str, Any], lib: SkillLibrary) -> CompiledTask:
    compiled = compile_task(task, lib.env.matching_schema)
    if compiled.is_sequence:
        raise JobFailed("invalid_task", "a single-reward task is needed")
    return compiled


def run_finetune(ctx: JobContext) -> dict[str, Any]:
    params = parse_params(ctx, FinetuneParams)
    lib = _library(ctx)
    compiled = _task(params.task, lib)
    reward = compiled.segments[0].reward
    seed = params.seed
    if params.skill is not None:
        skill = [float(x) for x in params.skill]
        selection: dict[str, Any] = {"method": "explicit", "skill": skill}
    else:
        method = params.method or DEFAULT_METHOD
        choice = resolve_metric(lib.manifest, params.metric, get_method(method).metrics)
        matching = Matching.build(lib, sampling_config(lib, None, seed=seed))
        sel = select_for_task(matching, compiled, method, seed=seed, metric=choice.metric)
        skill = [float(x) for x in sel.segments[0].skill]
        selection = json_safe({**sel.to_dict(), **choice.to_dict()})
    ctx.log(
        f"skill z = {[round(x, 4) for x in skill]} ({selection['method']}"
        + (
            f", EPIC loss {selection['epic_loss']:.4f})"
            if selection.get("epic_loss") is not None
            else ")"
        ),
        skill=skill,
    )
    ctx.check_stop()

    artifact = finished_artifact(ctx.workdir, "policy")
    if artifact is not None:
        ctx.log(
            f"resuming from the finetuned policy an earlier attempt left ({artifact.parent.name})"
        )
    else:
        hp = params.hyperparameters.model_dump(mode="json", exclude_none=True)
        steps = params.steps
        hp.setdefault("eval_every", max(1, steps // CURVE_POINTS))
        cfg = FinetuneConfig(steps=steps, seed=seed, threads=ctx.state.settings.torch_threads, **hp)

        def progress(step: int, total: int, point: dict[str, float]) -> bool:
            ctx.progress(step, total)
            ctx.metric(step, point)
            if step == 0:
                ctx.log(f"zero-shot return {point['eval_return']:.2f}")
            return not ctx.should_stop()

        ctx.progress(0, steps)
        res = finetune(lib, reward, skill, cfg, progress, should_stop=ctx.should_stop)
        ctx.check_stop()
        if not res.completed:
            raise InterruptedError("finetuning stopped early")
        ctx.log(
            f"finetuned: return {res.zero_shot_return:.2f} -> {res.final_return:.2f} "
            f"after {res.env_steps} env steps ({res.wall_s:.1f} s)"
        )
        artifact = write_finetuned(
            fresh_output(ctx, "policy"),
            res,
            lib,
            task=params.task,
            extra={"job": {"id": ctx.job_id, "attempt": ctx.attempt}, "selection": selection},
        )
    stored = ctx.state.store.put(artifact)
    m = stored.manifest
    shutil.rmtree(ctx.workdir, ignore_errors=True)
    curve = [{"step": int(pt["step"]), "eval_return": pt["eval_return"]} for pt in m["curve"]]
    return {
        "library": ctx.params[PIN],
        "skill": skill,
        "selection": selection,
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
    }


def run_evaluate(ctx: JobContext) -> dict[str, Any]:
    params = parse_params(ctx, EvaluateParams)
    lib = _library(ctx)
    compiled = _task(params.task, lib)
    methods = list(params.methods)
    budget = dataclasses.replace(
        EvalBudget.for_env(lib.env.name), **params.budget.model_dump(mode="json", exclude_none=True)
    )
    done = [0]
    ctx.progress(0, len(methods))

    def progress(method: str) -> None:
        done[0] += 1
        ctx.progress(done[0], len(methods))
        ctx.log(f"{method} done ({done[0]}/{len(methods)})")
        ctx.check_stop()  # raises JobStopped out of the harness

    sampling = (
        params.sampling.model_dump(mode="json", exclude_none=True)
        if params.sampling is not None
        else None
    )
    res = evaluate_task(
        lib,
        compiled,
        methods,
        seeds=params.seeds,
        sampling=sampling,
        budget=budget,
        progress=progress,
    )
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
    return {"library": ctx.params[PIN], "task": params.task, **json_safe(res)}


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
        ctx.state.store.verify(parent["digest"])  # gone or corrupted: artifact_corrupted
        done = [0]

        def progress(step: int, total: int) -> bool:
            done[0] = step
            ctx.progress(step, total)
            return not ctx.should_stop()

        ctx.progress(0, None)
        ctx.log(f"fitting a dynamics model for {parent['ref']} ({params.steps} steps per member)")
        try:
            artifact, report = fit_library_model(
                ctx.state.store.path(parent["digest"]),
                fresh_output(ctx, "library"),
                steps=params.steps,
                seed=params.seed,
                progress=progress,
            )
        except InterruptedError:
            ctx.check_stop()
            raise
        except CannotFitModel as e:
            raise JobFailed(e.code, e.message) from None
        ctx.metric(done[0], json_safe(report.to_dict()))
        ctx.log(
            f"fitted: held-out R2 {report.r2:.4f}, one-step RMSE {report.one_step_rmse:.4g} "
            f"({report.n_train} train / {report.n_holdout} held-out transitions, "
            f"{report.wall_s:.1f} s)"
        )
    manifest, _ = read_manifest(artifact)
    reg = register_result(ctx, name, artifact, parent=parent, dynamics=manifest.get("dynamics", {}))
    return _fit_result(reg.library, reg.version, reg.digest, reg.created, manifest, parent)
