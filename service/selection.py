"""``POST /select`` and its records (docs/architecture.md), and the loss landscape of a record
(drawn by ``service.plots``)."""

from __future__ import annotations

import datetime as dt
import logging
import time
import uuid
from collections.abc import Mapping, Sequence
from contextlib import nullcontext
from typing import Any

import torch
from sqlalchemy.orm import Session

from service import plots, registry
from service.contexts import checked_sampling, matching_for
from service.db.models import LibraryVersion, Selection
from service.errors import Conflict, Invalid
from service.jsonsafe import json_safe
from service.schemas import Budget, SelectionRead, SelectRequest
from service.selection_reads import UNREADABLE, finite_skill, get_row, selection_read
from service.state import ServiceState
from trainer.envs import scene_segment_steps, scene_start
from trainer.epic import DegenerateReward, SamplingConfig
from trainer.library.format import SkillLibrary
from trainer.runtime.cost import CostEstimate, estimate_selection
from trainer.selection.default_metric import MetricChoice, resolve_metric
from trainer.selection.imagined_metric import MissingModelData
from trainer.selection.matching import segment_loss_fn, select_for_task
from trainer.selection.methods import BudgetError, get_method
from trainer.selection.metrics import METRIC_REGISTRY
from trainer.selection.result import TaskSelection
from trainer.spec import CompiledTask, SpecError, compile_task
from trainer.spec.ast import node_count
from trainer.spec.compiler import CompiledSegment

log = logging.getLogger(__name__)


def check_budget(method: str, budget: Budget | None) -> dict[str, Any]:
    """The request's budget for its method, checked by the method registry (422)."""
    given = budget.model_dump(exclude_none=True) if budget is not None else {}
    try:
        return get_method(method).check_budget(given)
    except BudgetError as e:
        raise Invalid(str(e), code="invalid_budget", detail={"fields": e.fields}) from None


def compile_checked(task: dict[str, Any], schema: Mapping[str, int]) -> CompiledTask:
    """Compile a task against a feature schema; a spec error becomes a 422 with its span."""
    try:
        return compile_task(task, schema)
    except SpecError as e:
        raise Invalid(e.message, code="spec_error", detail=e.to_dict()) from None


def _compile(task: dict[str, Any], library: SkillLibrary) -> CompiledTask:
    return compile_checked(task, library.env.matching_schema)


def check_steps(compiled: CompiledTask, library: SkillLibrary, scene: str | None = None) -> None:
    """A waypoint segment runs at most the env's horizon, or a scene's steps per waypoint (422
    naming the segment)."""
    horizon = max(library.env.horizon, scene_segment_steps(scene) if scene else 0)
    for i, seg in enumerate(compiled.segments):
        if seg.steps is not None and seg.steps > horizon:
            raise Invalid(
                f"task.waypoints[{i}].steps is {seg.steps}, above the horizon of env "
                f"{library.env.name!r} ({horizon} steps)",
                code="invalid_steps",
                detail={"segment": i, "steps": seg.steps, "horizon": horizon},
            )


def check_cost(
    state: ServiceState,
    digest: str,
    library: SkillLibrary,
    segments: Sequence[CompiledSegment],
    sampling: SamplingConfig,
    *,
    method: str,
    metric: str,
    budget: Mapping[str, Any],
    variant: str | None,
) -> CostEstimate:
    """The selection's estimated cost (trainer.runtime.cost), or a 422 when it is above the budget."""
    estimate = estimate_selection(
        library,
        method=method,
        metric=metric,
        budget=budget,
        segments=[(node_count(s.reward.ast), s.steps) for s in segments],
        variant=variant,
        n_pearson=sampling.n_pearson,
        n_canonical=sampling.n_canonical,
        context_cached=state.matchings.get((digest, sampling.key())) is not None,
    )
    limit = state.settings.select_max_cost_s
    if estimate.seconds > limit:
        raise Invalid(
            f"this request would cost {estimate.describe()} of compute by the server's "
            f"estimate, above its limit of {limit:g} s (SKILLMATCH_SELECT_MAX_COST_S): ask for "
            "a smaller budget, fewer samples, steps or waypoints",
            code="too_expensive",
            detail={
                "estimate_s": round(estimate.seconds, 3),
                "limit_s": limit,
                "parts": {k: round(v, 3) for k, v in estimate.parts.items()},
            },
        )
    return estimate


def run_selection(
    state: ServiceState, req: SelectRequest, session: Session | None = None
) -> SelectionRead:
    """Resolve, compile, match, store. Blocking CPU work: call it from a worker thread.
    Opens its own DB session unless one is given."""
    if session is None:
        with state.sessions() as own:
            return run_selection(state, req, own)
    with state.batching.on_the_way() if state.batching is not None else nullcontext():
        return _run_selection(state, req, session)


def _run_selection(state: ServiceState, req: SelectRequest, session: Session) -> SelectionRead:
    t0 = time.perf_counter()
    version = registry.resolve(session, req.library)
    name = version.library.name
    session.commit()  # end the read transaction before the CPU work
    t_resolve = time.perf_counter()
    cache: dict[str, bool] = {}
    library = state.libraries.get(version.digest)
    t_load = time.perf_counter()
    compiled = _compile(req.task, library)
    sampling = checked_sampling(
        library.manifest, req.sampling.model_dump(exclude_none=True) if req.sampling else {}
    )
    budget = check_budget(req.method, req.budget)
    choice = resolve_metric(library.manifest, req.metric, get_method(req.method).metrics)
    try:
        start = scene_start(library.env.name, req.scene) if req.scene is not None else None
    except ValueError as e:
        raise Invalid(str(e), code="invalid_scene", detail={"scene": req.scene}) from None
    check_steps(compiled, library, req.scene)
    check_cost(
        state,
        version.digest,
        library,
        compiled.segments,
        sampling,
        method=req.method,
        metric=choice.metric,
        budget=get_method(req.method).full_budget(choice.metric, budget),
        variant=req.variant if compiled.is_sequence else None,
    )
    matching, cache["context"] = matching_for(state, version.digest, library, sampling)
    t_context = time.perf_counter()
    task_keys = [
        matching.loss_key(choice.metric, seg.reward.spec_hash, seg.steps)
        for seg in compiled.segments
    ]
    cache["task"] = all(matching.losses.get(k) is not None for k in task_keys)
    try:
        with state.batching.session() if state.batching is not None else nullcontext():
            result = select_for_task(
                matching,
                compiled,
                req.method,
                req.seed,
                choice.metric,
                req.variant,
                start=start,
                **budget,
            )
    except MissingModelData as e:
        raise Conflict(str(e), code="model_missing") from None
    except DegenerateReward as e:  # no skill can be ranked by this reward
        raise Invalid(str(e), code="degenerate_reward", detail=e.to_dict()) from None
    except ValueError as e:
        raise Invalid(f"selection failed: {e}", code="selection_failed") from None
    t_select = time.perf_counter()
    row = _record(
        session,
        version,
        req,
        compiled,
        sampling,
        budget,
        result,
        cache,
        {
            "resolve": t_resolve - t0,
            "load": t_load - t_resolve,
            "context": t_context - t_load,
            "select": t_select - t_context,
        },
        choice,
    )
    state.metrics.selections.labels(req.method).inc()
    state.metrics.matching_seconds.labels(req.method).observe(result.elapsed_ms / 1e3)
    log.debug(
        "selection %s on %s@%d: %s loss %s in %.1f ms",
        row.id,
        name,
        version.version,
        req.method,
        row.epic_loss,
        result.elapsed_ms,
    )
    return selection_read(row, name, version)


def check_recordable(result: TaskSelection) -> None:
    """Only a library that passed its checks yet gives non-finite skills fails this: that
    request's error (409), never a row that every later read would have to survive."""
    if not all(finite_skill(r.skill) for r in result.segments):
        raise Conflict(
            "the selection gave a skill that is not finite: this library version cannot serve "
            "this task (nothing was stored)",
            code="nonfinite_result",
        )


def _record(
    session: Session,
    version: LibraryVersion,
    req: SelectRequest,
    compiled: CompiledTask,
    sampling: SamplingConfig,
    budget: dict[str, Any],
    result: TaskSelection,
    cache: dict[str, bool],
    timings_s: dict[str, float],
    choice: MetricChoice,
) -> Selection:
    check_recordable(result)
    out = json_safe({**result.to_dict(), **choice.to_dict()})
    t_store = time.perf_counter()
    timings = {k: round(v * 1e3, 3) for k, v in timings_s.items()}
    out["timings_ms"] = timings  # stored as is; "store" and "total" join it only in the answer
    out["cache"] = cache
    out["scene"] = req.scene
    row = Selection(
        id=uuid.uuid4().hex,
        version_id=version.id,
        method=req.method,
        metric=choice.metric,
        variant=req.variant if compiled.is_sequence else None,
        seed=req.seed,
        spec_hash=compiled.spec_hash,
        task=json_safe(req.task),
        sampling=sampling.to_dict(),
        budget=budget,
        result=out,
        epic_loss=out.get("epic_loss"),
        elapsed_ms=float(result.elapsed_ms),
        created_at=dt.datetime.now(dt.UTC),
    )
    session.add(row)
    session.commit()
    timings["store"] = round((time.perf_counter() - t_store) * 1e3, 3)
    timings["total"] = round(sum(timings.values()), 3)
    return row


# --- landscape -----------------------------------------------------------------------------


def landscape_png(state: ServiceState, selection_id: str, segment: int, resolution: int) -> bytes:
    """EPIC loss over a 2-D slice of skill space through z* (dims 0 and 1 swept over the
    support, the others fixed at z*), as a PNG. For waypoint tasks, segment ``segment``."""
    with state.sessions() as session:
        row = get_row(session, selection_id)
        version = row.version
        name = version.library.name
    png, _ = state.landscapes.get_or_create(
        (row.id, segment, resolution),
        lambda: _render_landscape(state, row, name, version, segment, resolution),
    )
    return png


def _render_landscape(
    state: ServiceState,
    row: Selection,
    name: str,
    version: LibraryVersion,
    segment: int,
    resolution: int,
) -> bytes:
    library = state.libraries.get(version.digest)
    compiled = _compile(row.task, library)
    n_seg = len(compiled.segments)
    if not 0 <= segment < n_seg:
        raise Invalid(
            f"segment {segment} is out of range: this task has {n_seg} segment(s)",
            code="invalid_segment",
        )
    res = row.result
    try:
        skills = [s["skill"] for s in res["skills"]] if "skills" in res else [res["skill"]]
    except (KeyError, TypeError):
        skills = [None]
    if not all(finite_skill(z) for z in skills):
        raise Conflict(UNREADABLE, code="selection_unreadable")
    # What the metric's picture shows (the shortlist metric is +inf off EPIC's shortlist: its
    # picture is the imagined return).
    entry = METRIC_REGISTRY.get(row.metric)
    metric = entry.pictured if entry is not None else row.metric
    sampling = SamplingConfig.from_dict(row.sampling)
    check_cost(
        state,
        version.digest,
        library,
        compiled.segments[: segment + 1],
        sampling,
        method="grid",
        metric=metric,
        budget={"n_points": resolution * resolution},
        variant=row.variant,
    )
    matching, _ = matching_for(state, version.digest, library, sampling)
    scene = row.result.get("scene")
    start = scene_start(library.env.name, scene) if scene else None
    loss_fn = segment_loss_fn(matching, compiled, segment, skills, metric, row.variant, start)
    title = (
        f"{name}@{version.version} · {row.method} · segment {segment}"
        if n_seg > 1
        else f"{name}@{version.version} · {row.method}"
    )
    low, high = library.support
    return plots.landscape_png(
        loss_fn,
        torch.tensor(skills[segment], dtype=torch.float32),
        low,
        high,
        resolution,
        title,
        metric,
    )
