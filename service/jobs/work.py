"""The computations of the finetune, evaluate and fit_dynamics jobs, apart from the service's
state: each takes its library's directory, its payload (the job's params, without the pin),
a ``Reporter`` and where to write its artifact, and returns its summary. The job bodies
(``service.jobs.kinds``) run them through the configured executor: in the worker's thread, or
as a Ray task on a copy of the library (``service.jobs.ray_executor``); the bodies store and
register what they produce.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from service.jobs.execution import Reporter
from service.jobs.params import EvaluateParams, FinetuneParams, FitDynamicsParams
from service.jobs.runner import JobFailed
from service.jsonsafe import json_safe
from trainer.evaluation.finetune import FinetuneConfig, finetune, write_finetuned
from trainer.evaluation.harness import EvalBudget, evaluate_task
from trainer.evaluation.long_horizon import evaluate_sequence_task
from trainer.evaluation.seq_tasks import SeqTask, task_env_factory
from trainer.library.format import SkillLibrary, load_library
from trainer.library.sampling import sampling_config
from trainer.pipelines.fit_model import CannotFitModel, fit_library_model
from trainer.selection.default_metric import resolve_metric
from trainer.selection.matching import Matching, select_for_task
from trainer.selection.methods import DEFAULT_METHOD, get_method
from trainer.spec import CompiledTask, compile_task

CURVE_POINTS = 20  # default finetune eval points


def single_task(task: dict[str, Any], lib: SkillLibrary) -> CompiledTask:
    compiled = compile_task(task, lib.env.matching_schema)
    if compiled.is_sequence:
        raise JobFailed("invalid_task", "a single-reward task is needed")
    return compiled


def finetune_work(
    library: Path, payload: dict[str, Any], rep: Reporter, out: Path
) -> dict[str, Any]:
    """Select (or take) z, finetune from it, write the policy to ``out``."""
    params = FinetuneParams.model_validate(payload["params"])
    lib = load_library(library)
    compiled = single_task(params.task, lib)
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
    loss = selection.get("epic_loss")
    rep.log(
        f"skill z = {[round(x, 4) for x in skill]} ({selection['method']}"
        + (f", EPIC loss {loss:.4f})" if loss is not None else ")"),
        skill=skill,
    )
    if rep.should_stop():
        raise InterruptedError("stopped after the selection")
    hp = params.hyperparameters.model_dump(mode="json", exclude_none=True)
    steps = params.steps
    hp.setdefault("eval_every", max(1, steps // CURVE_POINTS))
    cfg = FinetuneConfig(steps=steps, seed=seed, threads=payload["threads"], **hp)

    def progress(step: int, total: int, point: dict[str, float]) -> bool:
        rep.progress(step, total)
        rep.metric(step, point)
        if step == 0:
            rep.log(f"zero-shot return {point['eval_return']:.2f}")
        return not rep.should_stop()

    rep.progress(0, steps)
    res = finetune(lib, reward, skill, cfg, progress, should_stop=rep.should_stop)
    if not res.completed:
        raise InterruptedError("finetuning stopped early")
    rep.log(
        f"finetuned: return {res.zero_shot_return:.2f} -> {res.final_return:.2f} "
        f"after {res.env_steps} env steps ({res.wall_s:.1f} s)"
    )
    write_finetuned(
        out, res, lib, task=params.task, extra={"job": payload["job"], "selection": selection}
    )
    return {"skill": skill, "selection": selection}


def evaluate_work(
    library: Path, payload: dict[str, Any], rep: Reporter, out: Path
) -> dict[str, Any]:
    """The evaluation harness on one task (``trainer.evaluation.harness``); no artifact."""
    params = EvaluateParams.model_validate(payload["params"])
    lib = load_library(library)
    if params.is_waypoints:
        return _evaluate_sequence(lib, params, rep)
    compiled = single_task(params.task, lib)
    methods = list(params.methods)
    budget = _budget(lib, params)
    done = [0]
    rep.progress(0, len(methods))

    def progress(method: str) -> None:
        done[0] += 1
        rep.progress(done[0], len(methods))
        rep.log(f"{method} done ({done[0]}/{len(methods)})")
        if rep.should_stop():
            raise InterruptedError("stopped between methods")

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
    return json_safe(res)


def _budget(lib: SkillLibrary, params: EvaluateParams) -> EvalBudget:
    """The env's evaluation budget, then the job's overrides."""
    given = params.budget.model_dump(mode="json", exclude_none=True)
    return dataclasses.replace(EvalBudget.for_env(lib.env.name), **given)


def _evaluate_sequence(lib: SkillLibrary, params: EvaluateParams, rep: Reporter) -> dict[str, Any]:
    """A waypoint task through the long-horizon harness, in its scene or the library's env."""
    task = SeqTask("task", lib.env.name, params.task, task_env_factory(lib.env.name, params.scene))
    b = _budget(lib, params)
    rep.progress(0, None)
    res = evaluate_sequence_task(
        lib,
        task,
        seeds=params.seeds,
        random_sequences=b.random_sequences,
        oracle_per_segment=b.oracle_per_segment,
        methods=tuple(params.methods),
        hrl_episodes=b.hrl_episodes,
    )
    rep.log(f"evaluated {len(params.methods)} methods on {task.segments} segments")
    return json_safe({**res, "scene": params.scene})


def fit_dynamics_work(
    library: Path, payload: dict[str, Any], rep: Reporter, out: Path
) -> dict[str, Any]:
    """A new dynamics model for the library, written as a new library version to ``out``."""
    params = FitDynamicsParams.model_validate(payload["params"])
    done = [0]

    def progress(step: int, total: int) -> bool:
        done[0] = step
        rep.progress(step, total)
        return not rep.should_stop()

    rep.progress(0, None)
    try:
        _, report = fit_library_model(
            library, out, steps=params.steps, seed=params.seed, progress=progress
        )
    except CannotFitModel as e:
        raise JobFailed(e.code, e.message) from None
    summary = json_safe(report.to_dict())
    rep.metric(done[0], summary)
    rep.log(
        f"fitted: held-out R2 {report.r2:.4f}, one-step RMSE {report.one_step_rmse:.4g} "
        f"({report.n_train} train / {report.n_holdout} held-out transitions, "
        f"{report.wall_s:.1f} s)"
    )
    return summary
