"""Intrinsic reward matching for one library: sampling choice, cached context, task selection.

This is the one entry point the CLI, the evaluation harness and the service use to turn a
(library, compiled task, method) into skills. Everything here is free of environment samples
except the "rollout" sequencing variant, which says how many it used.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch

from trainer.agents.dads_dynamics import SkillDynamics
from trainer.agents.rollout import rollout_sequence
from trainer.epic import (
    MAX_KERNEL_PAIRS,
    CICKernelContext,
    CICMatchingContext,
    DADSMatchingContext,
    MatchingContext,
    SamplingConfig,
    make_samples,
)
from trainer.epic.degenerate import DegenerateReward, check_loss, check_pairs, checked_matcher
from trainer.library.format import SkillLibrary
from trainer.selection.batched_search import search
from trainer.selection.imagined_metric import imagination, imagined_loss, shortlist_loss
from trainer.selection.methods import (
    ABLATION_METRICS,
    DEFAULT_METHOD,
    DEFAULT_METRIC,
    EPIC,
    IMAGINED,
    IMAGINED_MIN,
    METRICS,
    MODEL_METRICS,
    SEQUENCE_VARIANTS,
    get_method,
)
from trainer.selection.search import (
    LossFn,
    SelectionResult,
    latter_half,
    select,
    select_sequence,
    select_sequence_rollout,
)
from trainer.spec.targets import segment_locations, target_warnings

if TYPE_CHECKING:
    from trainer.spec import CompiledTask

log = logging.getLogger(__name__)


def merge_sampling(recommended: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Overrides on top of a library's recommendation. The recommended offsets belong to its
    "local" kind: an override to another kind that says nothing of offsets drops them."""
    merged = {**recommended, **overrides}
    if "offsets" not in overrides and merged.get("kind", "workspace") != "local":
        merged.pop("offsets", None)
    return merged


def sampling_config(
    library: SkillLibrary, overrides: Mapping[str, Any] | None = None, seed: int | None = None
) -> SamplingConfig:
    """The library's recommended sampling, with request overrides and an explicit seed on top."""
    merged = merge_sampling(library.matching, overrides or {})
    if seed is not None:
        merged["seed"] = seed
    return SamplingConfig.from_dict(merged)


def check_offsets_available(sampling: SamplingConfig, has_transitions: bool) -> None:
    """Transition offsets draw on a library's stored pretraining transitions: refuse them
    (ValueError) for a library that has none."""
    if sampling.offsets == "transitions" and not has_transitions:
        raise ValueError(
            "offsets 'transitions' needs a library version that stores pretraining "
            "transitions (replay.safetensors); this one does not: use offsets 'cube'"
        )


def check_skill_reward(sampling: SamplingConfig, is_cic: bool) -> None:
    """The vmf reward transforms CIC's cosine (a DADS library has none) and scores every
    candidate on all N x M canonical pairs, which are capped (ValueError)."""
    if sampling.skill_reward == "logit":
        return
    if not is_cic:
        raise ValueError(
            f"skill_reward {sampling.skill_reward!r} applies to CIC libraries only; "
            "DADS libraries take 'logit' (their own log-ratio reward)"
        )
    if sampling.n_pearson * sampling.n_canonical > MAX_KERNEL_PAIRS:
        raise ValueError(
            f"skill_reward 'vmf' scores every candidate on all canonical pairs: n_pearson x "
            f"n_canonical = {sampling.n_pearson} x {sampling.n_canonical} exceeds "
            f"{MAX_KERNEL_PAIRS}; use fewer canonical samples (16 score like 1024 on planar)"
        )


def transition_offsets(library: SkillLibrary, sampling: SamplingConfig) -> torch.Tensor | None:
    """Displacements s' - s of the library's stored transitions, where the sampling draws on them."""
    check_offsets_available(sampling, bool(library.replay))
    if sampling.offsets != "transitions":
        return None
    return library.replay["s_next"] - library.replay["s"]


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
        """The loss of candidate skills for ``reward``; ``steps`` (default: the env's horizon)
        and ``start`` (default: the env's reset states) are the imagined rollout's, which the
        other metrics ignore. EPIC refuses a reward whose canonicalisation is not finite or
        constant on the samples (DegenerateReward): no candidate could be ranked by it."""
        if metric == EPIC:
            return checked_matcher(self.context, reward).loss
        if metric in ABLATION_METRICS:
            return self.context.ablation(reward, metric).loss  # type: ignore[arg-type]
        if metric in MODEL_METRICS:
            n = steps or self.library.env.horizon
            if metric == IMAGINED_MIN:
                return imagined_loss(self.library, reward, n, start, worst_member=True)
            imagined = imagined_loss(self.library, reward, n, start)
            if metric == IMAGINED:
                return imagined
            return shortlist_loss(self.loss_fn(reward, EPIC), imagined)
        raise ValueError(f"unknown metric {metric!r}; valid: {', '.join(METRICS)}")


@dataclass
class TaskSelection:
    method: str
    metric: str
    segments: list[SelectionResult]
    steps: list[int | None]
    is_sequence: bool
    elapsed_ms: float
    variant: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    # Both views of each segment's pick, whatever the metric: its EPIC loss and its imagined
    # return (None where the library has no model).
    views: list[dict[str, float | None]] = field(default_factory=list)
    # Things about the task the answer should carry (e.g. a target outside the workspace).
    warnings: list[str] = field(default_factory=list)

    @property
    def env_samples(self) -> int:
        return sum(r.env_samples for r in self.segments)

    @property
    def candidates_scored(self) -> int:
        return sum(r.candidates_scored for r in self.segments)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "method": self.method,
            "metric": self.metric,
            "candidates_scored": self.candidates_scored,
            "env_samples": self.env_samples,
            "elapsed_ms": round(self.elapsed_ms, 3),
        }
        views = self.views or [{"epic_loss": r.loss} for r in self.segments]
        if self.is_sequence:
            out["skills"] = [
                {"skill": r.skill, "loss": r.loss, "steps": n, **v}
                for r, n, v in zip(self.segments, self.steps, views, strict=True)
            ]
            out["loss"] = sum(r.loss for r in self.segments) / len(self.segments)
            epic = [x for v in views if (x := v.get("epic_loss")) is not None]
            out["epic_loss"] = sum(epic) / len(epic) if len(epic) == len(views) else None
            imagined = [x for v in views if (x := v.get("imagined_return")) is not None]
            out["imagined_return"] = sum(imagined) if len(imagined) == len(views) else None
            out["variant"] = self.variant
        else:
            out["skill"] = self.segments[0].skill
            out["loss"] = self.segments[0].loss
            out.update(views[0])
        out["warnings"] = list(self.warnings)
        out.update(self.extra)
        return out


def _loss_on(matching: Matching, reward: Any, metric: str, pearson: torch.Tensor | None) -> LossFn:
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
    matching: Matching,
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
    if metric in MODEL_METRICS:
        at = _imagined_start(matching.library, task, skills[:segment], start)
        return matching.loss_fn(reward, metric, _steps(task, segment, matching), at)
    if variant != "rollout" or segment == 0:
        return matching.loss_fn(reward, metric)
    steps = [int(s.steps or 0) for s in task.segments[:segment]]
    states = _last_segment_states(matching.library, skills[:segment], steps)
    return _loss_on(matching, reward, metric, latter_half(states))


def _steps(task: CompiledTask, k: int, matching: Matching) -> int:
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


def check_task(matching: Matching, task: CompiledTask) -> list[str]:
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
    matching: Matching,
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
    budget = {**spec.defaults_for(metric), **budget}  # the model budget under model metrics
    t0 = time.perf_counter()
    warnings = check_task(matching, task)
    lib = matching.library
    low, high = lib.support
    d = lib.skill_dim
    rewards = [seg.reward for seg in task.segments]
    steps = [seg.steps for seg in task.segments]
    where = segment_locations(task)
    if not task.is_sequence and (start is None or metric not in MODEL_METRICS):
        loss = _located(where[0], lambda: matching.loss_fn(rewards[0], metric, steps[0]))
        # CEM on EPIC joins concurrent requests' searches on this context (one pass each
        # iteration) where the service batches; alone it is ``select`` itself.
        results = [search(method, loss, d, low, high, seed, **budget)]
    elif metric in MODEL_METRICS:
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
    matching: Matching,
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
    epic_variant = "offline" if metric in MODEL_METRICS else variant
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
