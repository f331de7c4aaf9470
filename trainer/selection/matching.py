"""Intrinsic reward matching for one library: sampling choice, cached context, task selection.

This is the one entry point the CLI, the evaluation harness and the service use to turn a
(library, compiled task, method) into skills. Everything here is free of environment samples
except the "rollout" sequencing variant, which says how many it used.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch

from trainer.agents.dads_dynamics import SkillDynamics
from trainer.agents.rollout import rollout_sequence
from trainer.common.losses import LossFn
from trainer.epic import (
    CICKernelContext,
    CICMatchingContext,
    DADSMatchingContext,
    MatchingContext,
    SamplingConfig,
    make_samples,
)
from trainer.epic.degenerate import DegenerateReward, check_loss, check_pairs
from trainer.library.format import SkillLibrary
from trainer.library.sampling import check_skill_reward, transition_offsets
from trainer.selection.batched_search import search
from trainer.selection.imagined_metric import imagination
from trainer.selection.methods import DEFAULT_METHOD, SEQUENCE_VARIANTS, get_method
from trainer.selection.metrics import DEFAULT_METRIC, EPIC, get_metric, needs_model
from trainer.selection.result import SelectionResult, TaskSelection
from trainer.selection.search import latter_half, select, select_sequence, select_sequence_rollout
from trainer.selection.view import MatchingView
from trainer.spec.targets import segment_locations, target_warnings

if TYPE_CHECKING:
    from trainer.spec import CompiledTask

log = logging.getLogger(__name__)


def metric_loss(
    view: MatchingView,
    reward: Any,
    metric: str = DEFAULT_METRIC,
    steps: int | None = None,
    start: torch.Tensor | None = None,
) -> LossFn:
    """The loss of candidate skills for ``reward`` under ``metric``: its registry entry
    (``trainer.selection.metrics``) builds it on ``view``, so a metric built on another (as
    epic+imagined on EPIC) asks the view, and a wrapper's cache serves both. ``steps`` (default:
    the env's horizon) and ``start`` (default: the env's reset states) are the imagined
    rollout's, which the EPIC metrics ignore."""
    entry = get_metric(metric)  # ValueError names the valid ones
    return entry.loss(view, reward, steps or view.library.env.horizon, start)


@dataclass
class Matching:
    """A library with one sampling config and its precomputed matching context (CIC closed
    form, vmf kernel or DADS)."""

    library: SkillLibrary
    sampling: SamplingConfig
    context: MatchingContext
    build_ms: float = 0.0

    @classmethod
    def build(
        cls,
        library: SkillLibrary,
        sampling: SamplingConfig,
        pearson_states: torch.Tensor | None = None,
    ) -> Matching:
        t0 = time.perf_counter()
        check_skill_reward(sampling, is_cic=not isinstance(library.discriminator, SkillDynamics))
        low, high = library.env.disc_bounds()
        samples = make_samples(
            low,
            high,
            sampling,
            pearson_states=pearson_states,
            offset_pool=transition_offsets(library, sampling),
        )
        with torch.no_grad():
            disc = library.discriminator
            # One interface: CIC's closed form or its vmf kernel, DADS's chunked densities.
            ctx: MatchingContext
            if isinstance(disc, SkillDynamics):
                ctx = DADSMatchingContext.build(disc, samples)
            elif sampling.skill_reward == "vmf":
                ctx = CICKernelContext.build(disc, samples, sampling.vmf_temperature)
            else:
                ctx = CICMatchingContext.build(disc, samples)
        ms = 1e3 * (time.perf_counter() - t0)
        log.info(
            "matching context for %s (%s) built in %.0f ms", library.digest[:12], sampling.key(), ms
        )
        return cls(library, sampling, ctx, ms)

    def loss_fn(
        self,
        reward: Any,
        metric: str = DEFAULT_METRIC,
        steps: int | None = None,
        start: torch.Tensor | None = None,
    ) -> LossFn:
        """``metric_loss`` on this matching. EPIC refuses a reward whose canonicalisation is not
        finite or constant on the samples (DegenerateReward): no candidate could be ranked by it."""
        return metric_loss(self, reward, metric, steps, start)


def _loss_on(
    matching: MatchingView, reward: Any, metric: str, pearson: torch.Tensor | None
) -> LossFn:
    """The loss of ``reward`` on the context's own samples, or on these Pearson states."""
    if pearson is None:
        return matching.loss_fn(reward, metric)
    lib = matching.library
    m = Matching.build(lib, matching.sampling, pearson_states=lib.env.disc_state(pearson))
    return m.loss_fn(reward, metric)


def _last_segment_states(
    lib: SkillLibrary, skills: list[list[float]], seg_steps: list[int]
) -> torch.Tensor:
    """Roll the skills out from the initial state, one per segment; the last segment's states."""
    z = torch.tensor(skills, dtype=torch.float32)[None]
    return rollout_sequence(lib.actor, lib.env, z, seg_steps)[0][-seg_steps[-1] :]


def segment_loss_fn(
    matching: MatchingView,
    task: CompiledTask,
    segment: int,
    skills: list[list[float]],
    metric: str = DEFAULT_METRIC,
    variant: str | None = "offline",
    start: torch.Tensor | None = None,
) -> LossFn:
    """The loss ``select_for_task`` minimised for segment ``segment`` of ``task``, given the
    skills it picked (``skills[:segment]`` are used): for rollout sequencing, segment k >= 1
    matches on the latter half of segment k - 1's states. ``start``: the task's start
    observations for the model metrics (None: the env's reset states)."""
    reward = task.segments[segment].reward
    if needs_model(metric):
        at = _imagined_start(matching.library, task, skills[:segment], start)
        return matching.loss_fn(reward, metric, _steps(task, segment, matching), at)
    if variant != "rollout" or segment == 0:
        return matching.loss_fn(reward, metric)
    steps = [int(s.steps or 0) for s in task.segments[:segment]]
    states = _last_segment_states(matching.library, skills[:segment], steps)
    return _loss_on(matching, reward, metric, latter_half(states))


def _steps(task: CompiledTask, k: int, matching: MatchingView) -> int:
    return int(task.segments[k].steps or matching.library.env.horizon)


def _imagined_start(
    lib: SkillLibrary,
    task: CompiledTask,
    skills: list[list[float]],
    start: torch.Tensor | None = None,
) -> torch.Tensor | None:
    """Where the imagined rollout of the skills chosen for the first segments ends, from
    ``start`` (None: the env's reset states)."""
    if skills:
        imag = imagination(lib)
        for k, skill in enumerate(skills):
            start = imag.end_states(skill, int(task.segments[k].steps or lib.env.horizon), start)
    return start


def _located(where: str, make: Callable[[], LossFn]) -> LossFn:
    """``make()``, with a DegenerateReward it raises placed at ``where`` in the task."""
    try:
        return make()
    except DegenerateReward as e:
        raise (e if e.location else e.at(where)) from None


def check_task(matching: MatchingView, task: CompiledTask) -> list[str]:
    """Refuse (DegenerateReward) a task with a reward that is not finite, or constant, on the
    context's sampled states; return its warnings (targets outside their feature's range)."""
    for seg, where in zip(task.segments, segment_locations(task), strict=True):
        try:
            check_pairs(seg.reward, matching.context.samples)
        except DegenerateReward as e:
            raise e.at(where) from None
    env = matching.library.env
    bounds = {f.name: (f.low, f.high) for f in env.features}
    return target_warnings(task, bounds, env.name)


def select_for_task(
    matching: MatchingView,
    task: CompiledTask,
    method: str = DEFAULT_METHOD,
    seed: int = 0,
    metric: str = DEFAULT_METRIC,
    variant: str = "offline",
    start: torch.Tensor | None = None,
    rollout: Callable[[list[list[float]], list[int]], torch.Tensor] | None = None,
    **budget: Any,
) -> TaskSelection:
    """Pick z* (or one z per waypoint segment) for a compiled task. ``start`` (S, obs_dim):
    where the task starts, for the model metrics, when it is not the env's reset state (an
    obstacle layout's block start); EPIC does not depend on it. ``rollout``: how the rollout
    variant rolls the chosen skills out (default: in the library's env, from its start): the
    states of the last segment.

    A reward no skill can be ranked by (not finite or constant on the sampled states, or no
    candidate with a finite loss) raises DegenerateReward, located in the task."""
    spec = get_method(method)
    spec.check_metric(metric)  # ValueError names the valid ones
    budget = spec.full_budget(metric, budget)  # the model budget under model metrics
    t0 = time.perf_counter()
    warnings = check_task(matching, task)
    lib = matching.library
    low, high = lib.support
    d = lib.skill_dim
    rewards = [seg.reward for seg in task.segments]
    steps = [seg.steps for seg in task.segments]
    where = segment_locations(task)
    if not task.is_sequence and (start is None or not needs_model(metric)):
        loss = _located(where[0], lambda: matching.loss_fn(rewards[0], metric, steps[0]))
        # CEM on EPIC joins concurrent requests' searches on this context (one pass each
        # iteration) where the service batches; alone it is ``select`` itself.
        results = [search(method, loss, d, low, high, seed, **budget)]
    elif needs_model(metric):
        # Either variant chains the segments through the model: segment k starts where the
        # imagined rollout of the skills picked for 0..k-1 ends. No env samples.
        results = []
        for k in range(len(rewards)):
            skills = [r.skill for r in results]
            loss = _located(
                where[k],
                functools.partial(
                    segment_loss_fn, matching, task, k, skills, metric, variant, start
                ),
            )
            results.append(select(method, loss, d, low, high, seed + k, **budget))
    elif variant == "offline":
        fns = [
            _located(w, functools.partial(matching.loss_fn, r, metric))
            for r, w in zip(rewards, where, strict=True)
        ]
        results = select_sequence(fns, method, d, low, high, seed, **budget)
    elif variant == "rollout":

        def make_loss(k: int, pearson: torch.Tensor | None) -> LossFn:
            return _located(where[k], lambda: _loss_on(matching, rewards[k], metric, pearson))

        results = select_sequence_rollout(
            make_loss,
            rollout or functools.partial(_last_segment_states, lib),
            [int(s or 0) for s in steps],
            method,
            d,
            low=low,
            high=high,
            seed=seed,
            **budget,
        )
    else:
        raise ValueError(
            f"unknown sequencing variant {variant!r}; valid: {', '.join(SEQUENCE_VARIANTS)}"
        )
    for result, w in zip(results, where, strict=True):
        try:
            check_loss(result.loss, metric)
        except DegenerateReward as e:
            raise e.at(w) from None
    views = [
        _views(matching, task, k, results, metric, variant, start) for k in range(len(results))
    ]
    return TaskSelection(
        method,
        metric,
        results,
        steps,
        task.is_sequence,
        1e3 * (time.perf_counter() - t0),
        variant if task.is_sequence else None,
        views=views,
        warnings=warnings,
    )


def _views(
    matching: MatchingView,
    task: CompiledTask,
    k: int,
    results: list[SelectionResult],
    metric: str,
    variant: str,
    start: torch.Tensor | None = None,
) -> dict[str, float | None]:
    """Segment k's pick seen by EPIC and by the model (mean and spread over its members),
    reusing the search's own loss."""
    lib = matching.library
    skills = [r.skill for r in results]
    z = torch.tensor([skills[k]], dtype=torch.float32)
    # A model-based selection draws no env samples, so its EPIC view matches offline.
    epic_variant = "offline" if needs_model(metric) else variant
    epic: float | None = results[k].loss
    if metric != EPIC:
        try:
            with torch.no_grad():
                fn = segment_loss_fn(matching, task, k, skills, EPIC, epic_variant)
                epic = float(fn(z)[0])
        except DegenerateReward:  # EPIC cannot rank by this reward; the chosen metric could
            epic = None
    out: dict[str, float | None] = {
        "epic_loss": epic,
        "imagined_return": None,
        "imagined_std": None,
    }
    if lib.has_model:
        at = _imagined_start(lib, task, skills[:k], start)
        imag = imagination(lib)
        got = imag.returns(task.segments[k].reward, _steps(task, k, matching), z, at)
        out["imagined_return"] = float(got.mean[0])
        # One model (DADS's skill dynamics) has no spread to report.
        out["imagined_std"] = float(got.std[0]) if imag.members > 1 else None
    return out
