"""The registry of skill-selection methods: the one place that names them.

Each entry says which search function runs it, which budget parameters it takes (with their
bounds; the defaults are the function's own keyword defaults), which matching metrics it can
score (their registry: ``trainer.selection.metrics``) and whether it draws environment
samples. The CLI, the evaluation harness, the service's request schemas, its budget checks and
the job schemas all derive from ``METHODS``. To add a method: write its search function
(``loss_fn, skill_dim, low, high, seed, **budget`` -> ``SelectionResult``, like those in
``trainer.selection.search``) and add one ``SelectionMethod`` here.

This module imports no torch: the search functions are named by dotted path and imported on
first use, so argument parsers can offer the method names without loading the science stack.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from trainer.selection.metrics import DIFFERENTIABLE_METRICS, METRICS, needs_model

if TYPE_CHECKING:
    from trainer.selection.result import SelectionResult

SEQUENCE_VARIANTS: tuple[str, ...] = ("offline", "rollout")


class BudgetError(ValueError):
    """A budget a method cannot run; ``fields`` names the budget fields at fault."""

    def __init__(self, message: str, fields: list[str]) -> None:
        super().__init__(message)
        self.fields = fields


@dataclass(frozen=True)
class BudgetParam:
    """One search-budget keyword of a method, with the bounds a request may ask for."""

    name: str
    type: type[int] | type[float]
    le: float
    ge: float | None = None
    gt: float | None = None
    help: str = ""

    def check(self, value: Any) -> None:
        """ValueError unless ``value`` has the right type and lies within the bounds."""
        number = not isinstance(value, bool)
        ok = number and (
            isinstance(value, int) if self.type is int else isinstance(value, int | float)
        )
        if not ok:
            raise BudgetError(
                f"budget.{self.name} must be {self.type.__name__}, got {value!r}", [self.name]
            )
        if (
            (self.ge is not None and value < self.ge)
            or (self.gt is not None and value <= self.gt)
            or value > self.le
        ):
            low = f">= {self.ge} and " if self.ge is not None else ""
            low += f"> {self.gt} and " if self.gt is not None else ""
            raise BudgetError(
                f"budget.{self.name} must be {low}<= {self.le}, got {value!r}", [self.name]
            )


# Checks across budget fields, given the method's defaults merged with the request.
BudgetCheck = Callable[[Mapping[str, Any]], None]


@dataclass(frozen=True)
class SelectionMethod:
    name: str
    search_path: str  # "module:function", imported on first use
    budget: tuple[BudgetParam, ...]
    summary: str
    metrics: tuple[str, ...] = METRICS
    env_samples: bool = False  # every IRM method picks z with no environment samples
    in_default_eval: bool = True  # part of `skillmatch evaluate`'s default comparison
    cross_check: BudgetCheck | None = None
    # Budget keywords the evaluation harness sets from its EvalBudget: (keyword, EvalBudget field).
    eval_budget: tuple[tuple[str, str], ...] = ()
    # The default budget under a model metric, where every candidate costs an imagined rollout
    # of the whole horizon (a metric that needs a model); a request's own budget overrides it.
    model_budget: Mapping[str, Any] = field(default_factory=dict)
    # What one search computes, for the cost model (trainer.runtime.cost), from its full budget: loss
    # evaluations (candidates) and the sequential loss calls they come in.
    evaluations: Callable[[Mapping[str, Any]], int] = lambda b: 1
    loss_calls: Callable[[Mapping[str, Any]], int] = lambda b: 1
    gradient: bool = False  # every evaluation also back-propagates through the loss

    def defaults_for(self, metric: str) -> dict[str, Any]:
        """The budget used when a request gives none, under ``metric``."""
        return {**self.defaults(), **(self.model_budget if needs_model(metric) else {})}

    def full_budget(self, metric: str, given: Mapping[str, Any]) -> dict[str, Any]:
        """``given`` on top of the defaults under ``metric``: what a search runs with."""
        return {**self.defaults_for(metric), **given}

    @property
    def eval_name(self) -> str:
        """Its name in the evaluation harness's table (``irm_cem``)."""
        return f"irm_{self.name}"

    @property
    def search(self) -> Callable[..., SelectionResult]:
        module, _, attr = self.search_path.partition(":")
        fn: Callable[..., SelectionResult] = getattr(importlib.import_module(module), attr)
        return fn

    @property
    def budget_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.budget)

    def param(self, name: str) -> BudgetParam:
        return next(p for p in self.budget if p.name == name)

    def defaults(self) -> dict[str, Any]:
        """The budget the search function uses when a request gives none."""
        params = inspect.signature(self.search).parameters
        missing = [n for n in self.budget_names if params[n].default is inspect.Parameter.empty]
        if missing:
            raise TypeError(f"{self.search_path} has no default for budget {missing}")
        return {n: params[n].default for n in self.budget_names}

    def check_metric(self, metric: str) -> None:
        if metric not in self.metrics:
            raise ValueError(
                f"method {self.name!r} cannot score metric {metric!r}; it takes "
                f"{', '.join(self.metrics)}"
            )

    def describe(self) -> str:
        samples = "env samples" if self.env_samples else "no env samples"
        return f"{self.name}: {self.summary} ({samples})"

    def check_budget(self, given: Mapping[str, Any]) -> dict[str, Any]:
        """The given budget, checked (BudgetError names the first problem)."""
        wrong = sorted(set(given) - set(self.budget_names))
        if wrong:
            raise BudgetError(
                f"budget field(s) {', '.join(wrong)} do not apply to method "
                f"{self.name!r} (it takes {', '.join(sorted(self.budget_names))})",
                wrong,
            )
        by_name = {p.name: p for p in self.budget}
        for name, value in given.items():
            by_name[name].check(value)
        if self.cross_check is not None:
            self.cross_check({**self.defaults(), **given})
        return dict(given)


def _cem_elites(b: Mapping[str, Any]) -> None:
    if b["elites"] > b["samples"]:
        raise BudgetError(
            f"budget.elites ({b['elites']}) must not exceed budget.samples ({b['samples']})",
            ["elites", "samples"],
        )


MAX_GD_EVALS = 100_000  # steps * restarts: bounds one gradient search


def _gd_evals(b: Mapping[str, Any]) -> None:
    if b["steps"] * b["restarts"] > MAX_GD_EVALS:
        raise BudgetError(
            f"budget.steps * budget.restarts must be at most {MAX_GD_EVALS}", ["steps", "restarts"]
        )


_REGISTERED: tuple[SelectionMethod, ...] = (
    SelectionMethod(
        "cem",
        "trainer.selection.search:select_cem",
        (
            BudgetParam("iterations", int, ge=1, le=50),
            BudgetParam("samples", int, ge=2, le=20_000),
            BudgetParam("elites", int, ge=1, le=20_000, help="cem (<= samples)"),
        ),
        "cross-entropy method on the loss (5 x 1000 samples, 100 elites; under a model metric "
        "4 x 40, 5 elites)",
        cross_check=_cem_elites,
        model_budget={"iterations": 4, "samples": 40, "elites": 5},
        evaluations=lambda b: int(b["iterations"]) * int(b["samples"]),
        loss_calls=lambda b: int(b["iterations"]),
    ),
    SelectionMethod(
        "random",
        "trainer.selection.search:select_random",
        (BudgetParam("n_candidates", int, ge=1, le=100_000),),
        "the best of n uniform candidates (5000; under a model metric 160)",
        model_budget={"n_candidates": 160},
        evaluations=lambda b: int(b["n_candidates"]),
    ),
    SelectionMethod(
        "gd",
        "trainer.selection.search:select_gd",
        (
            BudgetParam("steps", int, ge=1, le=5_000),
            BudgetParam("lr", float, gt=0.0, le=1.0),
            BudgetParam("restarts", int, ge=1, le=64),
        ),
        "projected Adam on z through the differentiable loss",
        metrics=DIFFERENTIABLE_METRICS,  # imagined returns are not differentiated
        cross_check=_gd_evals,
        eval_budget=(("steps", "gd_steps"),),
        evaluations=lambda b: (int(b["steps"]) + 1) * int(b["restarts"]),
        loss_calls=lambda b: int(b["steps"]) + 1,
        gradient=True,
    ),
    SelectionMethod(
        "grid",
        "trainer.selection.search:select_grid",
        (BudgetParam("n_points", int, ge=2, le=10_000),),
        "the URLB sweep along the diagonal of the support",
        in_default_eval=False,
        evaluations=lambda b: int(b["n_points"]),
    ),
)

METHODS: dict[str, SelectionMethod] = {m.name: m for m in _REGISTERED}
METHOD_NAMES: tuple[str, ...] = tuple(METHODS)
DEFAULT_METHOD = "cem"


def get_method(name: str) -> SelectionMethod:
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(
            f"unknown selection method {name!r}; valid: {', '.join(METHOD_NAMES)}"
        ) from None


def budget_params() -> dict[str, tuple[BudgetParam, list[str]]]:
    """Every budget keyword of any method, with the methods that take it (for request schemas)."""
    out: dict[str, tuple[BudgetParam, list[str]]] = {}
    for m in _REGISTERED:
        for p in m.budget:
            first, takers = out.setdefault(p.name, (p, []))
            if first != p:  # one request field serves every method that names it
                raise TypeError(f"methods {takers} and {m.name!r} disagree on budget {p.name!r}")
            takers.append(m.name)
    return out
