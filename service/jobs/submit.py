"""``POST /jobs``: check a job body against the registry and the spec language, pin its
library reference to one version, and queue it (idempotently)."""

from __future__ import annotations

import hashlib
from typing import Any

from sqlalchemy.orm import Session

from service import registry
from service.contexts import checked_sampling
from service.db.models import LibraryVersion
from service.errors import Conflict, Invalid
from service.jobs import queue
from service.jobs.params import PIN, EvaluateParams, FinetuneParams, FitDynamicsParams
from service.jobs.pretrain_params import PretrainParams
from service.jobs.reads import job_read
from service.jobs.schemas import JobCreate, JobRead
from service.selection import compile_checked
from trainer.envs import EnvSpec, get_env_spec
from trainer.evaluation.harness import ALL_METHODS
from trainer.evaluation.long_horizon import SEQUENCE_METHODS
from trainer.evaluation.seq_tasks import task_env_factory
from trainer.library.format import manifest_has_model
from trainer.pipelines.fit_model import CannotFitModel, check_fittable
from trainer.selection.methods import DEFAULT_METHOD
from trainer.selection.metrics import needs_model
from trainer.spec import CompiledTask

ANONYMOUS = "anonymous"


def idempotency_scope(authorization: str | None) -> str:
    """Keys are scoped per bearer token (its sha256, never the token itself)."""
    if authorization and authorization.lower().startswith("bearer "):
        token = authorization[7:].strip()
        if token:
            return hashlib.sha256(token.encode()).hexdigest()[:32]
    return ANONYMOUS


def _env(name: str) -> EnvSpec:
    try:
        return get_env_spec(name)
    except ValueError as e:
        raise Invalid(str(e), code="unknown_env") from None


def _compile(task: dict[str, Any], env: EnvSpec, kind: str) -> CompiledTask:
    compiled = compile_checked(task, env.matching_schema)
    if compiled.is_sequence:
        raise Invalid(
            f"a {kind} job takes a single-reward task ({{'reward': ...}} or "
            "{'goal': ...}), not waypoints",
            code="invalid_task",
        )
    return compiled


def _pin(row: LibraryVersion) -> dict[str, Any]:
    name = row.library.name
    return {
        "name": name,
        "version": row.version,
        "digest": row.digest,
        "ref": f"{name}@{row.version}",
    }


def _check_skill(skill: list[float], row: LibraryVersion) -> None:
    if len(skill) != row.skill_dim:
        raise Invalid(
            f"skill has {len(skill)} dims; the library's skills have {row.skill_dim}",
            code="invalid_skill",
        )
    support = row.manifest.get("skill_support", {})
    low = support.get("low", [0.0] * row.skill_dim)
    high = support.get("high", [1.0] * row.skill_dim)
    bad = [
        i for i, (x, lo, hi) in enumerate(zip(skill, low, high, strict=True)) if not lo <= x <= hi
    ]
    if bad:
        raise Invalid(
            f"skill is outside the library's skill support at dims {bad}",
            code="invalid_skill",
            detail={"low": low, "high": high},
        )


def _fit_dynamics_params(
    session: Session, p: FitDynamicsParams, params: dict[str, Any]
) -> dict[str, Any]:
    """The library pinned, a model fittable for it (else 409 with ``CannotFitModel``'s code:
    ``transitions_missing``), the new version's library name resolved."""
    row = registry.resolve(session, p.library)
    try:
        check_fittable(row.manifest, p.library)
    except CannotFitModel as e:
        raise Conflict(e.message, code=e.code) from None
    params[PIN] = _pin(row)
    params["name"] = registry.check_name(p.name or row.library.name)
    return params


def prepare_params(session: Session, body: JobCreate) -> dict[str, Any]:
    """The params stored with the job: validated, library pinned. Raises 404 / 409 / 422."""
    p = body.params
    params = p.model_dump(mode="json", exclude_none=True)
    if isinstance(p, PretrainParams):
        # The env was checked by the schema; every env in trainer.envs can be pretrained on.
        registry.check_name(p.library_name)
        params["library"] = p.library_name
        return params
    if isinstance(p, FitDynamicsParams):
        return _fit_dynamics_params(session, p, params)
    if not isinstance(p, FinetuneParams | EvaluateParams):
        return params  # a kind without submit-time checks
    row = registry.resolve(session, p.library)
    if isinstance(p, EvaluateParams) and p.is_waypoints:
        _check_sequence_evaluation(p, row.env, params)
    else:
        _compile(p.task, _env(row.env), body.kind)
        if isinstance(p, EvaluateParams):
            if p.scene is not None:
                raise Invalid("scene applies to waypoint tasks only", code="invalid_scene")
            if bad := [m for m in p.methods if m not in ALL_METHODS]:
                raise Invalid(
                    f"methods {bad} evaluate waypoint tasks; a single task takes {list(ALL_METHODS)}",
                    code="invalid_methods",
                )
    params[PIN] = _pin(row)
    if isinstance(p, FinetuneParams):
        if p.skill is not None:
            _check_skill(p.skill, row)
        else:
            params["method"] = p.method or DEFAULT_METHOD
            _check_model([p.metric] if p.metric and needs_model(p.metric) else [], row, p.library)
    else:
        checked_sampling(
            row.manifest, p.sampling.model_dump(exclude_none=True) if p.sampling else {}
        )
        _check_model([m for m in p.methods if needs_model(m)], row, p.library)
    return params


def _check_sequence_evaluation(p: EvaluateParams, env: str, params: dict[str, Any]) -> None:
    """A waypoint task for an evaluate job (trainer.evaluation.long_horizon): its env can be evaluated
    there, its methods are the sequence methods (default: all of them)."""
    compile_checked(p.task, _env(env).matching_schema)
    try:
        task_env_factory(env, p.scene)
    except ValueError as e:
        raise Invalid(str(e), code="invalid_scene" if p.scene else "invalid_task") from None
    if "methods" not in p.model_fields_set:
        params["methods"] = list(SEQUENCE_METHODS)
    elif bad := [m for m in p.methods if m not in SEQUENCE_METHODS]:
        raise Invalid(
            f"methods {bad} evaluate single tasks; a waypoint task takes {list(SEQUENCE_METHODS)}",
            code="invalid_methods",
        )


def _check_model(wanted: list[str], row: LibraryVersion, ref: str) -> None:
    """409 when the job asks for model-based metrics the library version cannot serve."""
    if wanted and not manifest_has_model(row.manifest):
        raise Conflict(
            f"metric(s) {', '.join(wanted)} need a library version with a model; "
            f"{ref} has none (format {row.manifest.get('format_version')}): "
            "pretrain it again or fit one (skillmatch fit-dynamics), or leave them out",
            code="model_missing",
        )


def submit_job(
    session: Session, body: JobCreate, key: str | None, scope: str
) -> tuple[JobRead, bool]:
    digest = queue.request_hash(body.model_dump(mode="json"))
    if key is not None:  # a replay must not depend on the registry's current state
        found = queue.find_by_key(session, scope, key)
        if found is not None:
            return job_read(queue.same_request(found, digest)), False
    params = prepare_params(session, body)
    session.commit()  # end the read transaction before the write
    job, created = queue.submit(
        session,
        kind=body.kind,
        params=params,
        max_attempts=body.max_attempts,
        body_hash=digest,
        scope=scope,
        key=key,
    )
    return job_read(job), created
