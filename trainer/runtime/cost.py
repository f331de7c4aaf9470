"""What a selection will cost, estimated from what it will compute, before any of it runs.

A service refuses a request whose estimate is above its budget (so one request cannot tie a
server up for minutes) and stops a running one at its deadline (trainer.common.cancel) when the
estimate was wrong. The estimate counts the work: reward evaluations to canonicalise each task
segment (times the expression's size), EPIC candidates scored against the Pearson samples,
imagined rollouts (candidates x steps x model members x start states, in network FLOPs plus
a per-step overhead), the context builds that a new sampling config or the rollout
sequencing variant needs, and real env steps. The unit costs were measured on the 2-core
development machine with one torch thread (docs/benchmarks.md, "Cost model"); they are rough
(within a few x), which is what a budget needs: the deadline is the hard bound.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from trainer.agents.dads_dynamics import SkillDynamics
from trainer.library.format import SkillLibrary
from trainer.selection.methods import get_method
from trainer.selection.metrics import get_metric

# Unit costs in seconds (measured; see the module doc).
EVAL_NODE_S = 3e-9  # one reward evaluation, per AST node of its expression (at least 4)
EPIC_CANDIDATE_PAIR_S = 6e-10  # CIC closed form: one candidate, one Pearson pair
DADS_DENSITY_S = 1.6e-8  # DADS: one mixture density of one candidate
CONTEXT_PAIR_S = 2.5e-6  # building a CIC context: one (Pearson, canonical) pair
FLOP_S = 1.25e-11  # imagined rollouts: one network FLOP (about 80 GFLOP/s)
IMAGINED_STEP_S = 2e-5  # imagined rollouts: the per-step overhead of one batch
ENV_STEP_S = 2e-4  # one real env step with the policy (MuJoCo; planar is cheaper)
GD_FACTOR = 3.0  # a gradient step costs about a forward and two backward passes
GD_STEP_S = 2.5e-3  # the per-step overhead of a gradient step (autograd through the context)


@dataclass(frozen=True)
class CostEstimate:
    seconds: float
    parts: Mapping[str, float] = field(default_factory=dict)  # seconds per kind of work

    def describe(self) -> str:
        shown = ", ".join(f"{k} {v:.1f} s" for k, v in self.parts.items() if v >= 0.05)
        return f"about {self.seconds:.1f} s" + (f" ({shown})" if shown else "")


def canonicalisation_s(n_pearson: int, n_canonical: int, nodes: int) -> float:
    return n_pearson * (2 * n_canonical + 1) * max(nodes, 4) * EVAL_NODE_S


def epic_candidates_s(lib: SkillLibrary, n_pearson: int, n_canonical: int, k: float) -> float:
    disc = lib.discriminator
    if isinstance(disc, SkillDynamics):
        return k * 2 * n_pearson * (n_canonical + 1) * disc.components * DADS_DENSITY_S
    return k * n_pearson * EPIC_CANDIDATE_PAIR_S


def context_build_s(lib: SkillLibrary, n_pearson: int, n_canonical: int) -> float:
    disc = lib.discriminator
    if isinstance(disc, SkillDynamics):
        return 2 * n_pearson * n_canonical * disc.components * DADS_DENSITY_S
    return n_pearson * n_canonical * CONTEXT_PAIR_S


def _mlp_flops(sizes: Sequence[int]) -> int:
    return sum(2 * a * b for a, b in zip(sizes[:-1], sizes[1:], strict=False))


def imagined_s(lib: SkillLibrary, candidates: float, steps: int, batches: int) -> float:
    """Rollouts of ``candidates`` skills for ``steps`` steps in ``batches`` sequential calls."""
    reset = lib.transitions.get("reset_obs")
    # The imagination starts from the distinct reset states (trainer.selection.imagined_metric).
    starts = 1 if reset is None else max(1, int(torch.unique(reset, dim=0).shape[0]))
    a = lib.actor.shape
    if lib.dynamics is not None:
        m = lib.dynamics.shape
        per_row = _mlp_flops([a.obs_dim + a.skill_dim, a.hidden, a.hidden, a.action_dim])
        per_row += _mlp_flops([m.obs_dim + m.action_dim, m.hidden, m.hidden, m.obs_dim])
        rows = candidates * starts * m.members
    else:  # DADS's skill dynamics alone
        disc = lib.discriminator
        if not isinstance(disc, SkillDynamics):
            return 0.0  # no model: the selection is refused with its own error (409)
        h = disc.shape.hidden
        per_row = _mlp_flops([disc.state_dim + a.skill_dim, h, h, 2 * disc.state_dim + 1])
        per_row *= max(1, disc.components)
        rows = candidates * starts
    return rows * steps * per_row * FLOP_S + batches * steps * IMAGINED_STEP_S


def estimate_selection(
    lib: SkillLibrary,
    *,
    method: str,
    metric: str,
    budget: Mapping[str, Any],
    segments: Sequence[tuple[int, int | None]],
    variant: str | None,
    n_pearson: int,
    n_canonical: int,
    context_cached: bool,
) -> CostEstimate:
    """The estimated cost of one selection. ``segments`` holds each segment's (expression
    nodes, steps or None); ``budget`` is the method's full budget (defaults merged)."""
    spec, scored = get_method(method), get_metric(metric)
    k, batches = spec.evaluations(budget), spec.loss_calls(budget)
    factor = GD_FACTOR if spec.gradient else 1.0
    parts: dict[str, float] = {}

    def add(name: str, seconds: float) -> None:
        parts[name] = parts.get(name, 0.0) + seconds

    if not context_cached:
        add("context build", context_build_s(lib, n_pearson, n_canonical))
    horizon = lib.env.horizon
    for i, (nodes, steps) in enumerate(segments):
        # Every metric canonicalises the task once per segment (EPIC scores it, or reports the
        # pick's EPIC loss).
        add("canonicalisation", canonicalisation_s(n_pearson, n_canonical, nodes))
        if scored.needs_model:
            # The metric's own cost terms: the candidates EPIC shortlists from, those imagined
            # (and the pick's own imagined view).
            n = steps or horizon
            if scored.epic_share:
                add(
                    "epic candidates",
                    epic_candidates_s(lib, n_pearson, n_canonical, k * scored.epic_share),
                )
            add("imagined rollouts", imagined_s(lib, k * scored.imagined_share + 1, n, batches))
            continue
        add(
            "epic candidates",
            epic_candidates_s(lib, n_pearson, n_canonical, k * factor * scored.epic_share),
        )
        if spec.gradient:
            add("gradient steps", batches * GD_STEP_S)
        if variant == "rollout" and i > 0:
            # A new context on the previous segment's visited states, and its env rollout.
            add("context build", context_build_s(lib, n_pearson, n_canonical))
            add("env steps", sum(int(s or 0) for _, s in segments[:i]) * ENV_STEP_S)
    return CostEstimate(sum(parts.values()), parts)
