"""``POST /select`` and its records (DESIGN.md section 2), and the loss landscape plot."""

from __future__ import annotations

import datetime as dt
import io
import logging
import time
import uuid
from collections.abc import Mapping
from typing import Any

import torch
from sqlalchemy import select
from sqlalchemy.orm import Session

from service import registry
from service.db.models import LibraryVersion, Selection
from service.errors import Invalid, NotFound
from service.jsonsafe import json_safe
from service.pagination import decode_cursor, encode_cursor
from service.schemas import Budget, LibraryRef, Page, SegmentSkill, SelectionRead, SelectRequest
from service.state import CachedMatching, ServiceState
from trainer.epic import SamplingConfig
from trainer.library import REPLAY, SkillLibrary
from trainer.matching import (
    Matching,
    TaskSelection,
    check_offsets_available,
    check_skill_reward,
    merge_sampling,
    select_for_task,
)
from trainer.spec import CompiledTask, SpecError, compile_task

log = logging.getLogger(__name__)

# Budget fields each method accepts (trainer.select's keyword arguments).
METHOD_BUDGET = {
    "random": {"n_candidates"},
    "cem": {"iterations", "samples", "elites"},
    "gd": {"steps", "lr", "restarts"},
    "grid": {"n_points"},
}
MAX_CONTEXT_PAIRS = 1 << 22  # n_pearson * n_canonical: bounds the cost of one context build
MAX_GD_EVALS = 100_000  # steps * restarts


def check_budget(method: str, budget: Budget | None) -> dict[str, Any]:
    given = budget.model_dump(exclude_none=True) if budget is not None else {}
    wrong = sorted(set(given) - METHOD_BUDGET[method])
    if wrong:
        raise Invalid(f"budget field(s) {', '.join(wrong)} do not apply to method {method!r} "
                      f"(it takes {', '.join(sorted(METHOD_BUDGET[method]))})",
                      code="invalid_budget", detail={"fields": wrong})
    if method == "cem":
        samples, elites = given.get("samples", 1000), given.get("elites", 100)
        if elites > samples:
            raise Invalid(f"budget.elites ({elites}) must not exceed budget.samples ({samples})",
                          code="invalid_budget")
    if method == "gd" and given.get("steps", 500) * given.get("restarts", 1) > MAX_GD_EVALS:
        raise Invalid(f"budget.steps * budget.restarts must be at most {MAX_GD_EVALS}",
                      code="invalid_budget")
    return given


def compile_checked(task: dict[str, Any], schema: Mapping[str, int]) -> CompiledTask:
    """Compile a task against a feature schema; a spec error becomes a 422 with its span."""
    try:
        return compile_task(task, schema)
    except SpecError as e:
        raise Invalid(e.message, code="spec_error", detail=e.to_dict()) from None


def _compile(task: dict[str, Any], library: SkillLibrary) -> CompiledTask:
    return compile_checked(task, library.env.matching_schema)


def checked_sampling(manifest: Mapping[str, Any], overrides: Mapping[str, Any]) -> SamplingConfig:
    """A library version's recommended sampling with request overrides, validated and
    size-capped (422). The manifest also says whether the version stores the pretraining
    transitions ``offsets: "transitions"`` draws on, and whether it is a CIC library, the only
    kind ``skill_reward: "vmf"`` applies to."""
    try:
        cfg = SamplingConfig.from_dict(merge_sampling(manifest.get("matching", {}), overrides))
        check_offsets_available(cfg, REPLAY in manifest.get("files", {}))
        check_skill_reward(cfg, is_cic=manifest.get("algo", "cic") == "cic")
    except (ValueError, TypeError) as e:
        raise Invalid(f"invalid sampling: {e}", code="invalid_sampling") from None
    if cfg.n_pearson * cfg.n_canonical > MAX_CONTEXT_PAIRS:
        raise Invalid(f"sampling.n_pearson * sampling.n_canonical must be at most "
                      f"{MAX_CONTEXT_PAIRS}", code="invalid_sampling")
    return cfg


def matching_for(state: ServiceState, digest: str, library: SkillLibrary,
                 sampling: SamplingConfig) -> tuple[CachedMatching, bool]:
    """The cached matching context for (library version, sampling config)."""
    return state.matchings.get_or_create(
        (digest, sampling.key()),
        lambda: CachedMatching.wrap(Matching.build(library, sampling), state.metrics))


def run_selection(state: ServiceState, req: SelectRequest,
                  session: Session | None = None) -> SelectionRead:
    """Resolve, compile, match, store. Blocking CPU work: call it from a worker thread.
    Opens its own DB session unless one is given."""
    if session is None:
        with state.sessions() as own:
            return run_selection(state, req, own)
    t0 = time.perf_counter()
    version = registry.resolve(session, req.library)
    name = version.library.name
    session.commit()  # end the read transaction before the CPU work
    t_resolve = time.perf_counter()
    cache: dict[str, bool] = {}
    library = state.libraries.get(version.digest)
    t_load = time.perf_counter()
    compiled = _compile(req.task, library)
    sampling = checked_sampling(library.manifest,
                                req.sampling.model_dump(exclude_none=True) if req.sampling else {})
    budget = check_budget(req.method, req.budget)
    matching, cache["context"] = matching_for(state, version.digest, library, sampling)
    t_context = time.perf_counter()
    task_keys = [(req.metric, seg.reward.spec_hash) for seg in compiled.segments]
    cache["task"] = all(matching.losses.get(k) is not None for k in task_keys)
    try:
        result = select_for_task(matching, compiled, req.method, req.seed, req.metric,
                                 req.variant, **budget)
    except ValueError as e:
        raise Invalid(f"selection failed: {e}", code="selection_failed") from None
    t_select = time.perf_counter()
    row = _record(session, version, req, compiled, sampling, budget, result, cache, {
        "resolve": t_resolve - t0, "load": t_load - t_resolve, "context": t_context - t_load,
        "select": t_select - t_context})
    state.metrics.selections.labels(req.method).inc()
    state.metrics.matching_seconds.labels(req.method).observe(result.elapsed_ms / 1e3)
    log.debug("selection %s on %s@%d: %s loss %s in %.1f ms", row.id, name, version.version,
              req.method, row.epic_loss, result.elapsed_ms)
    return selection_read(row, name, version)


def _record(session: Session, version: LibraryVersion, req: SelectRequest,
            compiled: CompiledTask, sampling: SamplingConfig, budget: dict[str, Any],
            result: TaskSelection, cache: dict[str, bool],
            timings_s: dict[str, float]) -> Selection:
    out = json_safe(result.to_dict())
    t_store = time.perf_counter()
    timings = {k: round(v * 1e3, 3) for k, v in timings_s.items()}
    out["timings_ms"] = timings  # stored as is; "store" and "total" join it only in the answer
    out["cache"] = cache
    row = Selection(
        id=uuid.uuid4().hex, version_id=version.id, method=req.method, metric=req.metric,
        variant=req.variant if compiled.is_sequence else None, seed=req.seed,
        spec_hash=compiled.spec_hash, task=json_safe(req.task), sampling=sampling.to_dict(),
        budget=budget, result=out, epic_loss=out.get("epic_loss"),
        elapsed_ms=float(result.elapsed_ms), created_at=dt.datetime.now(dt.UTC))
    session.add(row)
    session.commit()
    timings["store"] = round((time.perf_counter() - t_store) * 1e3, 3)
    timings["total"] = round(sum(timings.values()), 3)
    return row


def selection_read(row: Selection, library_name: str, version: LibraryVersion) -> SelectionRead:
    res = row.result
    skills = None
    if "skills" in res:
        skills = [SegmentSkill(skill=s["skill"], epic_loss=s.get("epic_loss"), steps=s.get("steps"))
                  for s in res["skills"]]
    return SelectionRead(
        id=row.id, created_at=row.created_at,
        library=LibraryRef(name=library_name, version=version.version, digest=version.digest,
                           ref=f"{library_name}@{version.version}"),
        task=row.task, spec_hash=row.spec_hash, method=row.method, metric=row.metric,
        variant=row.variant, seed=row.seed, sampling=row.sampling, budget=row.budget,
        skill=res.get("skill"), skills=skills, epic_loss=row.epic_loss,
        candidates_scored=int(res.get("candidates_scored", 0)),
        env_samples=int(res.get("env_samples", 0)), elapsed_ms=row.elapsed_ms,
        timings_ms=res.get("timings_ms", {}), cache=res.get("cache", {}),
        landscape_url=f"/selections/{row.id}/landscape.png")


def _get_row(session: Session, selection_id: str) -> Selection:
    row = session.get(Selection, selection_id) if len(selection_id) <= 32 else None
    if row is None:
        raise NotFound(f"selection {selection_id!r} does not exist", code="selection_not_found")
    return row


def read_selection(session: Session, selection_id: str) -> SelectionRead:
    row = _get_row(session, selection_id)
    return selection_read(row, row.version.library.name, row.version)


def list_selections(session: Session, limit: int, cursor: str | None) -> Page[SelectionRead]:
    """Selections, newest first."""
    before = decode_cursor(cursor, list)
    q = select(Selection).order_by(Selection.created_at.desc(), Selection.id.desc()).limit(limit + 1)
    if before is not None:
        try:
            ts, sid = dt.datetime.fromisoformat(before[0]), str(before[1])
        except (TypeError, ValueError, IndexError, KeyError):
            raise Invalid("the cursor is not valid for this list", code="invalid_cursor") from None
        if ts.tzinfo is None:
            raise Invalid("the cursor is not valid for this list", code="invalid_cursor")
        q = q.where((Selection.created_at < ts)
                    | ((Selection.created_at == ts) & (Selection.id < sid)))
    rows = list(session.scalars(q))
    more = len(rows) > limit
    rows = rows[:limit]
    return Page(items=[selection_read(r, r.version.library.name, r.version) for r in rows],
                next_cursor=encode_cursor([rows[-1].created_at.isoformat(), rows[-1].id])
                if more else None)


# --- landscape -----------------------------------------------------------------------------


def landscape_png(state: ServiceState, selection_id: str, segment: int,
                  resolution: int) -> bytes:
    """EPIC loss over a 2-D slice of skill space through z* (dims 0 and 1 swept over the
    support, the others fixed at z*), as a PNG. For waypoint tasks, segment ``segment``."""
    with state.sessions() as session:
        row = _get_row(session, selection_id)
        version = row.version
        name = version.library.name
    png, _ = state.landscapes.get_or_create(
        (row.id, segment, resolution),
        lambda: _render_landscape(state, row, name, version, segment, resolution))
    return png


def _segment_loss(state: ServiceState, row: Selection, library: SkillLibrary, digest: str,
                  compiled: CompiledTask, segment: int, skills: list[list[float]]) -> Any:
    sampling = SamplingConfig.from_dict(row.sampling)
    matching, _ = matching_for(state, digest, library, sampling)
    reward = compiled.segments[segment].reward
    if row.variant == "rollout" and segment > 0:
        # As in trainer.matching.select_for_task: the previous segment's latter half of states.
        from trainer.rollout import rollout_sequence

        steps = [int(s.steps or 0) for s in compiled.segments[:segment]]
        z = torch.tensor(skills[:segment], dtype=torch.float32)[None]
        states = rollout_sequence(library.actor, library.env, z, steps)[0][-steps[-1]:]
        states = states[states.shape[0] // 2:]
        m = Matching.build(library, matching.sampling,
                           pearson_states=library.env.disc_state(states))
        return m.loss_fn(reward, row.metric)
    return matching.loss_fn(reward, row.metric)


def _render_landscape(state: ServiceState, row: Selection, name: str, version: LibraryVersion,
                      segment: int, resolution: int) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    library = state.libraries.get(version.digest)
    compiled = _compile(row.task, library)
    n_seg = len(compiled.segments)
    if not 0 <= segment < n_seg:
        raise Invalid(f"segment {segment} is out of range: this task has {n_seg} segment(s)",
                      code="invalid_segment")
    res = row.result
    skills = [s["skill"] for s in res["skills"]] if "skills" in res else [res["skill"]]
    z_star = torch.tensor(skills[segment], dtype=torch.float32)
    loss_fn = _segment_loss(state, row, library, version.digest, compiled, segment, skills)
    low, high = library.support
    d = library.skill_dim
    fig = Figure(figsize=(5.4, 4.4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    title = f"{name}@{version.version} · {row.method} · segment {segment}" if n_seg > 1 \
        else f"{name}@{version.version} · {row.method}"
    with torch.no_grad():
        if d >= 2:
            xs = torch.linspace(float(low[0]), float(high[0]), resolution)
            ys = torch.linspace(float(low[1]), float(high[1]), resolution)
            gy, gx = torch.meshgrid(ys, xs, indexing="ij")
            z = z_star.repeat(resolution * resolution, 1)
            z[:, 0], z[:, 1] = gx.flatten(), gy.flatten()
            loss = loss_fn(z).reshape(resolution, resolution).double().numpy()
            im = ax.imshow(loss, origin="lower", aspect="auto", cmap="viridis",
                           extent=(float(low[0]), float(high[0]), float(low[1]), float(high[1])))
            fig.colorbar(im, ax=ax, label=f"{row.metric} loss")
            ax.plot([float(z_star[0])], [float(z_star[1])], marker="*", markersize=14,
                    color="red", markeredgecolor="white", linestyle="none", label="z*")
            ax.set_xlabel("z[0]")
            ax.set_ylabel("z[1]")
            if d > 2:
                rest = ", ".join(f"{v:.2f}" for v in z_star[2:].tolist())
                ax.set_title(f"{title}\nz[2:] fixed at ({rest})", fontsize=9)
            else:
                ax.set_title(title, fontsize=9)
        else:
            xs = torch.linspace(float(low[0]), float(high[0]), resolution)
            loss = loss_fn(xs[:, None]).double().numpy()
            ax.plot(xs.numpy(), loss)
            ax.axvline(float(z_star[0]), color="red", label="z*")
            ax.set_xlabel("z[0]")
            ax.set_ylabel(f"{row.metric} loss")
            ax.set_title(title, fontsize=9)
        ax.legend(loc="upper right", fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
