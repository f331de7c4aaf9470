"""The parameters of each kind of job (``params`` of a ``POST /jobs`` body), validated, with
limits that keep one request from asking for unbounded work (``trainer.common.config``'s):
pretraining at most ``MAX_PRETRAIN_STEPS`` env steps, finetuning at most ``MAX_FINETUNE_STEPS``,
evaluation at most ``MAX_EVAL_SEEDS`` seeds with bounded baseline budgets, networks at most
``MAX_HIDDEN`` wide, a dynamics fit at most ``MAX_DYNAMICS_STEPS`` gradient steps per member.

A job's ``hyperparameters`` are not declared here: they are the overrides of the trainer's
config (``config_overrides``, from ``trainer.common.config``), its fields, bounds and help, so
the service, the CLI's ``--set`` and the OpenAPI schema cannot drift apart. Pretraining's
params (and sweeps): ``service.jobs.pretrain_params``.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import TYPE_CHECKING, Annotated, Any, Literal, cast

from pydantic import ConfigDict, Field, field_validator, model_validator

from service.schemas import (
    MAX_INT,
    LibraryName,
    Method,
    Metric,
    RequestModel,
    SamplingOverrides,
    Scene,
)
from trainer.common.config import (
    MAX_DYNAMICS_STEPS,
    MAX_FINETUNE_STEPS,
    MAX_SKILL_DIM,
    Bounds,
    overrides_model,
    within,
)
from trainer.evaluation.finetune import FinetuneConfig
from trainer.evaluation.harness import ALL_METHODS, DEFAULT_METHODS
from trainer.evaluation.long_horizon import SEQUENCE_METHODS
from trainer.pipelines.fit_model import DEFAULT_STEPS as DEFAULT_DYNAMICS_STEPS
from trainer.selection.methods import METHODS

MAX_EVAL_SEEDS = 10

if TYPE_CHECKING:
    EvalMethod = str
else:
    # single tasks: trainer.evaluation.harness's; waypoint tasks: trainer.evaluation.long_horizon's
    EvalMethod = Literal[tuple(dict.fromkeys((*ALL_METHODS, *SEQUENCE_METHODS)))]
Seed = Annotated[int, Field(ge=0, le=MAX_INT)]
LibraryRefStr = Annotated[
    str,
    Field(
        min_length=1,
        max_length=200,
        description="'name' (latest), 'name@3' or 'name:alias'; "
        "resolved to one version when submitted.",
        examples=["planar-default:stable"],
    ),
]
TaskBody = Annotated[
    dict[str, Any],
    Field(
        description="A single-reward task in the spec language: {'reward': expr} | {'goal': {...}}.",
        examples=[{"goal": {"feature": "pos", "target": [60, 60]}}],
    ),
]


PIN = "library_version"  # the library version the submit step pinned (stored, not a param)


class ConfigOverrides(RequestModel):
    """The base of a job's ``hyperparameters``: the overrides of a trainer config, built from
    its declaration (``config_overrides``). Typed loosely: its fields are the config's."""

    if TYPE_CHECKING:

        def __getattr__(self, name: str) -> Any: ...

        def __setattr__(self, name: str, value: Any) -> None: ...


def config_overrides(
    config: type,
    *,
    name: str,
    doc: str,
    exclude: Collection[str],
    module: str,
    tighten: Mapping[str, Bounds] | None = None,
) -> type[ConfigOverrides]:
    """The model of a job's overrides of ``config``: its fields but ``exclude`` (the job's
    top-level params), with the trainer's bounds, narrowed by ``tighten`` where a job needs
    stricter ones. ``name`` is the OpenAPI schema's title, ``module`` the one defining it."""
    return overrides_model(
        config,
        name=name,
        doc=doc,
        exclude=exclude,
        base=ConfigOverrides,
        tighten=tighten,
        module=module,
    )


class Resources(RequestModel):
    """What one pretraining run asks of the cluster (``SKILLMATCH_EXECUTOR=ray``: the Ray
    task's ``num_cpus`` / ``num_gpus``). In-process workers record them and run anyway."""

    num_cpus: float = Field(default=1.0, ge=0.0, le=1024.0)
    num_gpus: float = Field(default=0.0, ge=0.0, le=64.0)


# --- finetune ------------------------------------------------------------------------------


if TYPE_CHECKING:
    FinetuneHyperparameters = ConfigOverrides
else:
    FinetuneHyperparameters = config_overrides(
        FinetuneConfig,
        name="FinetuneHyperparameters",
        doc="Overrides of ``trainer.evaluation.finetune.FinetuneConfig``.",
        exclude=("steps", "seed", "threads"),  # steps and seed: the job's; threads: the worker's
        module=__name__,
    )


class FinetuneParams(RequestModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "library": "planar-default:stable",
                    "task": {"goal": {"feature": "pos", "target": [60, 60]}},
                    "method": "cem",
                    "steps": 20_000,
                    "seed": 0,
                }
            ]
        },
    )

    library: LibraryRefStr
    task: TaskBody
    method: Method | None = Field(
        default=None, description="Selection method for z* (default 'cem' unless skill is given)."
    )
    metric: Metric | None = Field(
        default=None,
        description="Metric of the selection (default: the library's recommended one, as on "
        "/select); not with skill.",
    )
    skill: list[float] | None = Field(
        default=None,
        min_length=1,
        max_length=MAX_SKILL_DIM,
        description="An explicit z instead of a selection.",
    )
    steps: Annotated[int, within(FinetuneConfig, "steps")] = Field(
        default=50_000, description=f"Env steps (at most {MAX_FINETUNE_STEPS:,})."
    )
    seed: Seed = 0
    hyperparameters: FinetuneHyperparameters = Field(default_factory=FinetuneHyperparameters)
    resources: Resources = Field(default_factory=Resources)

    @model_validator(mode="after")
    def _one_source(self) -> FinetuneParams:
        if self.skill is not None and (self.method is not None or self.metric is not None):
            raise ValueError(
                "give either method/metric (select z*) or skill (explicit z), not both"
            )
        return self

    @field_validator("skill")
    @classmethod
    def _finite(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and any(x != x or x in (float("inf"), float("-inf")) for x in v):
            raise ValueError("skill values must be finite")
        return v


# --- evaluate ------------------------------------------------------------------------------


class EvalBudgetBody(RequestModel):
    """Overrides of ``trainer.evaluation.harness.EvalBudget`` (bounded)."""

    oracle_skills: int | None = Field(default=None, ge=10, le=20_000)
    spearman_skills: int | None = Field(default=None, ge=10, le=5_000)
    env_rollout_skills: int | None = Field(default=None, ge=1, le=1_000)
    env_cem_iterations: int | None = Field(default=None, ge=1, le=10)
    env_cem_samples: int | None = Field(default=None, ge=2, le=1_000)
    env_cem_elites: int | None = Field(default=None, ge=1, le=1_000)
    gd_steps: int | None = Field(default=None, ge=1, le=int(METHODS["gd"].param("steps").le))
    # Waypoint tasks (trainer.evaluation.long_horizon): the random floor, the oracle's greedy search, HRL.
    random_sequences: int | None = Field(default=None, ge=2, le=1_000)
    oracle_per_segment: int | None = Field(default=None, ge=1, le=1_000)
    hrl_episodes: int | None = Field(default=None, ge=1, le=2_000)

    @model_validator(mode="after")
    def _elites(self) -> EvalBudgetBody:
        if (self.env_cem_elites or 10) > (self.env_cem_samples or 50):
            raise ValueError("env_cem_elites must not exceed env_cem_samples")
        return self


class EvaluateParams(RequestModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "library": "planar-default",
                    "task": {"reward": "-dist(pos, [50, -30])"},
                    "methods": ["irm_cem", "irm_random", "grid", "random"],
                    "seeds": 3,
                }
            ]
        },
    )

    library: LibraryRefStr
    task: TaskBody
    methods: list[EvalMethod] = Field(
        default_factory=lambda: cast(list[EvalMethod], list(DEFAULT_METHODS)),
        min_length=1,
        max_length=len(ALL_METHODS),
    )
    seeds: int = Field(default=3, ge=1, le=MAX_EVAL_SEEDS)
    sampling: SamplingOverrides | None = None
    budget: EvalBudgetBody = Field(default_factory=EvalBudgetBody)
    resources: Resources = Field(default_factory=Resources)
    scene: Scene | None = Field(
        default=None,
        description="Waypoint tasks: the obstacle layout of the library's env they run in.",
    )

    @field_validator("methods")
    @classmethod
    def _unique(cls, v: list[str]) -> list[str]:
        return list(dict.fromkeys(v))

    @property
    def is_waypoints(self) -> bool:
        """A waypoint task: evaluated by ``trainer.evaluation.long_horizon``, not ``trainer.evaluation.harness``."""
        return "waypoints" in self.task


# --- fit_dynamics --------------------------------------------------------------------------


class FitDynamicsParams(RequestModel):
    """Fit a new dynamics model for a CIC library of format 2 (``trainer.pipelines.fit_model``) and
    register it as a new version: same skills, new model, its parent in the lineage."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"library": "my-planar@1", "steps": 5_000, "seed": 1}]},
    )

    library: LibraryRefStr
    name: LibraryName | None = Field(
        default=None,
        description="Register the new version under this library (default: the library of "
        "the version fitted for).",
    )
    steps: int = Field(
        default=DEFAULT_DYNAMICS_STEPS,
        ge=1,
        le=MAX_DYNAMICS_STEPS,
        description=f"Gradient steps per ensemble member (at most {MAX_DYNAMICS_STEPS:,}).",
    )
    seed: Seed | None = Field(default=None, description="Seed of the fit (default: the library's).")
    description: str = Field(default="", max_length=10_000)
    resources: Resources = Field(default_factory=Resources)
