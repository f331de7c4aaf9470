"""The parameters of each kind of job (``params`` of a ``POST /jobs`` body), validated, with
limits that keep one request from asking for unbounded work: pretraining at most
``MAX_PRETRAIN_STEPS`` env steps, finetuning at most ``MAX_FINETUNE_STEPS``, evaluation at most
``MAX_EVAL_SEEDS`` seeds with bounded baseline budgets, networks at most ``MAX_HIDDEN`` wide,
a dynamics fit at most ``MAX_DYNAMICS_STEPS`` gradient steps per ensemble member.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Literal, cast

from pydantic import ConfigDict, Field, ValidationError, field_validator, model_validator

from service.schemas import (
    MAX_INT,
    LibraryName,
    Method,
    Metric,
    RequestModel,
    SamplingOverrides,
    Scene,
)
from trainer.envs import DEFAULT_ENV, ENV_SPECS
from trainer.evaluation.harness import ALL_METHODS, DEFAULT_METHODS
from trainer.evaluation.long_horizon import SEQUENCE_METHODS
from trainer.pipelines.fit_model import DEFAULT_STEPS as DEFAULT_DYNAMICS_STEPS
from trainer.pipelines.train_library import make_config
from trainer.pretrain.cic import CICConfig
from trainer.pretrain.loop import PretrainConfig
from trainer.selection.methods import METHODS

MAX_PRETRAIN_STEPS = 5_000_000
MAX_FINETUNE_STEPS = 1_000_000
MAX_HIDDEN = 1024
MAX_SKILL_DIM = 64
MAX_EVAL_SEEDS = 10
MAX_DYNAMICS_STEPS = 50_000  # per ensemble member, as pretraining's dynamics_steps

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


# --- pretrain ------------------------------------------------------------------------------


class PretrainHyperparameters(RequestModel):
    """Overrides of the pretraining config, ``trainer.pretrain.cic.CICConfig`` or
    ``trainer.pretrain.dads.DADSConfig`` (the CIC-only fields are refused for DADS). Defaults:
    the env's and the config's, except ``log_every`` = 50 updates, so progress, metrics and
    cancel are seen often."""

    n_envs: int | None = Field(default=None, ge=1, le=1024)
    batch_size: int | None = Field(default=None, ge=2, le=4096)
    buffer_size: int | None = Field(default=None, ge=64, le=2_000_000)
    learning_starts: int | None = Field(default=None, ge=1, le=2_000_000)
    hidden: int | None = Field(default=None, ge=4, le=MAX_HIDDEN)
    disc_hidden: int | None = Field(default=None, ge=4, le=MAX_HIDDEN)
    embed: int | None = Field(default=None, ge=2, le=512)
    temperature: float | None = Field(default=None, gt=0.0, le=100.0)
    lr: float | None = Field(default=None, gt=0.0, le=1.0)
    disc_lr: float | None = Field(default=None, gt=0.0, le=1.0)
    gamma: float | None = Field(default=None, ge=0.0, le=1.0)
    tau: float | None = Field(default=None, gt=0.0, le=1.0)
    expl_std_start: float | None = Field(default=None, ge=0.0, le=10.0)
    expl_std_end: float | None = Field(default=None, ge=0.0, le=10.0)
    expl_decay_steps: int | None = Field(default=None, ge=1, le=MAX_INT)
    target_noise: float | None = Field(default=None, ge=0.0, le=10.0)
    target_noise_clip: float | None = Field(default=None, ge=0.0, le=10.0)
    knn_k: int | None = Field(default=None, ge=1, le=256)
    apt_weight: float | None = Field(default=None, ge=0.0, le=1e3)
    logit_weight: float | None = Field(default=None, ge=0.0, le=1e3)
    pair_mode: Literal["step", "start"] | None = None
    start_states: Literal["fixed", "uniform"] | None = Field(
        default=None,
        description="where pretraining episodes start: the env's reset, or "
        "uniformly over the workspace (planar only)",
    )
    logit_reward: Literal["positive", "contrastive"] | None = None
    disc_inputs: Literal["pair", "next"] | None = Field(
        default=None, description="what the CIC discriminator sees: (s, s') or only s'"
    )
    apt_over: Literal["groups", "disc"] | None = Field(
        default=None,
        description="what CIC's entropy term is over: the env's exploration groups "
        "(Kitchen: the hand and each object) or the discriminator's input",
    )
    updates_per_iter: float | None = Field(
        default=None, gt=0.0, le=64.0, description="gradient updates per iteration of the envs"
    )
    log_every: int | None = Field(
        default=None,
        ge=1,
        le=200,
        description="updates between progress points; also bounds how long a cancel takes",
    )
    model_transitions: int | None = Field(
        default=None,
        ge=0,
        le=262_144,
        description="transitions kept for a dynamics model (a uniform sample of the run)",
    )
    dynamics_steps: int | None = Field(
        default=None,
        ge=0,
        le=MAX_DYNAMICS_STEPS,
        description="gradient steps per member of the dynamics ensemble fitted at the end "
        "(CIC; 0: none)",
    )


MAX_SWEEP = 16  # versions one pretrain job may register (seeds × grid combinations)
MAX_GRID_KEYS = 2
MAX_GRID_VALUES = 8
GridValue = float | int | str


class Resources(RequestModel):
    """What one pretraining run asks of the cluster (``SKILLMATCH_EXECUTOR=ray``: the Ray
    task's ``num_cpus`` / ``num_gpus``). In-process workers record them and run anyway."""

    num_cpus: float = Field(default=1.0, ge=0.0, le=1024.0)
    num_gpus: float = Field(default=0.0, ge=0.0, le=64.0)


@dataclass(frozen=True)
class SweepMember:
    """One run of a pretrain job: its place in the sweep, its seed, its grid overrides."""

    index: int
    seed: int
    overrides: dict[str, GridValue]

    def label(self) -> str:
        grid = ", ".join(f"{k}={v}" for k, v in self.overrides.items())
        return f"seed {self.seed}" + (f", {grid}" if grid else "")


class PretrainParams(RequestModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "env": "planar",
                    "skill_dim": 4,
                    "steps": 200_000,
                    "seed": 0,
                    "library": "my-planar",
                }
            ]
        },
    )

    env: str = Field(default=DEFAULT_ENV, max_length=64, description="An env id (trainer.envs).")
    algo: Literal["cic", "dads"] = "cic"
    skill_dim: int | None = Field(
        default=None,
        ge=1,
        le=MAX_SKILL_DIM,
        description="Default: the env's (trainer.pipelines.train_library).",
    )
    steps: int | None = Field(
        default=None,
        ge=1,
        le=MAX_PRETRAIN_STEPS,
        description=f"Env steps (at most {MAX_PRETRAIN_STEPS:,}); default: the env's.",
    )
    seed: Seed = 0
    hyperparameters: PretrainHyperparameters = Field(default_factory=PretrainHyperparameters)
    library: LibraryName | None = Field(
        default=None,
        description="Register the result as a new version of this library "
        "(default '<env>-<algo>').",
    )
    description: str = Field(default="", max_length=10_000)
    seeds: list[Seed] | None = Field(
        default=None,
        min_length=1,
        max_length=MAX_SWEEP,
        description="A sweep: one run and one version per seed (instead of seed). With "
        "SKILLMATCH_EXECUTOR=ray the runs go in parallel.",
    )
    grid: dict[str, list[GridValue]] | None = Field(
        default=None,
        description=f"A sweep over at most {MAX_GRID_KEYS} hyperparameters: every combination "
        f"(times seeds) is a run and a version; at most {MAX_SWEEP} runs in all.",
        examples=[{"temperature": [0.5, 1.0]}],
    )
    resources: Resources = Field(default_factory=Resources)

    @field_validator("env")
    @classmethod
    def _known_env(cls, v: str) -> str:
        if v not in ENV_SPECS:
            raise ValueError(f"unknown env {v!r}; known: {', '.join(sorted(ENV_SPECS))}")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> PretrainParams:
        hp = self.hyperparameters
        if self.algo != "cic":
            cic_only = sorted(
                k
                for k in (
                    "embed",
                    "temperature",
                    "knn_k",
                    "apt_weight",
                    "logit_weight",
                    "logit_reward",
                    "disc_inputs",
                    "apt_over",
                )
                if getattr(hp, k) is not None or k in (self.grid or {})
            )
            if cic_only:
                raise ValueError(f"hyperparameters {cic_only} apply to CIC only, not {self.algo}")
        self._check_sweep()
        # Check the configs the worker will build, env defaults included, not guessed defaults.
        for member in self.members():
            self._check_config(self.config(member=member))
        return self

    def _check_sweep(self) -> None:
        if self.seeds is not None:
            # (a stored job's params carry the default seed 0 beside its seeds)
            if "seed" in self.model_fields_set and self.seed != 0:
                raise ValueError("give seed or seeds, not both")
            if len(set(self.seeds)) != len(self.seeds):
                raise ValueError("seeds must be distinct")
        if self.grid is None:
            return
        if not 1 <= len(self.grid) <= MAX_GRID_KEYS:
            raise ValueError(f"grid takes 1 to {MAX_GRID_KEYS} hyperparameters")
        known = PretrainHyperparameters.model_fields
        for key, values in self.grid.items():
            if key not in known or key == "log_every":
                raise ValueError(f"grid: {key!r} is not a hyperparameter one can sweep")
            if getattr(self.hyperparameters, key) is not None:
                raise ValueError(f"grid: {key!r} is also set in hyperparameters")
            if not 1 <= len(values) <= MAX_GRID_VALUES or len(set(map(repr, values))) != len(
                values
            ):
                raise ValueError(f"grid: {key!r} takes 1 to {MAX_GRID_VALUES} distinct values")
            for v in values:  # each value within the hyperparameter's own bounds
                try:
                    PretrainHyperparameters.model_validate({key: v})
                except ValidationError as e:
                    msg = e.errors()[0]["msg"]
                    raise ValueError(f"grid: {key!r} value {v!r}: {msg}") from None
        n = len(self.seeds or [0])
        for values in self.grid.values():
            n *= len(values)
        if n > MAX_SWEEP:
            raise ValueError(f"the sweep has {n} runs; at most {MAX_SWEEP}")

    @staticmethod
    def _check_config(cfg: PretrainConfig) -> None:
        if isinstance(cfg, CICConfig) and cfg.apt_weight > 0 and cfg.knn_k >= cfg.batch_size:
            raise ValueError(
                f"hyperparameters.knn_k ({cfg.knn_k}) must be below batch_size ({cfg.batch_size})"
            )
        if cfg.learning_starts > cfg.buffer_size:
            raise ValueError(
                f"hyperparameters.learning_starts ({cfg.learning_starts}) must not "
                f"exceed buffer_size ({cfg.buffer_size})"
            )
        if cfg.steps < cfg.n_envs:
            raise ValueError("steps must be at least n_envs (one step of every env)")

    @property
    def is_sweep(self) -> bool:
        return self.seeds is not None or self.grid is not None

    def members(self) -> list[SweepMember]:
        """The runs of this job: one, or the sweep's seeds × grid combinations, in order."""
        combos: list[dict[str, GridValue]] = [{}]
        for key, values in (self.grid or {}).items():
            combos = [{**c, key: v} for c in combos for v in values]
        seeds = self.seeds if self.seeds is not None else [self.seed]
        runs = [(seed, c) for seed in seeds for c in combos]
        return [SweepMember(i, seed, c) for i, (seed, c) in enumerate(runs)]

    def config(self, threads: int = 1, member: SweepMember | None = None) -> PretrainConfig:
        """The trainer config of one run: the env's defaults, then the job's overrides, then
        the member's grid values."""
        hp = self.hyperparameters.model_dump(exclude_none=True)
        return make_config(
            self.algo,
            self.env,
            skill_dim=self.skill_dim,
            steps=self.steps,
            seed=self.seed if member is None else member.seed,
            threads=threads,
            **{**hp, **(member.overrides if member is not None else {})},
        )

    @property
    def library_name(self) -> str:
        return self.library or f"{self.env}-{self.algo}"


# --- finetune ------------------------------------------------------------------------------


class FinetuneHyperparameters(RequestModel):
    """Overrides of ``trainer.evaluation.finetune.FinetuneConfig``."""

    n_envs: int | None = Field(default=None, ge=1, le=1024)
    batch_size: int | None = Field(default=None, ge=2, le=4096)
    lr: float | None = Field(default=None, gt=0.0, le=1.0)
    critic_lr: float | None = Field(default=None, gt=0.0, le=1.0)
    gamma: float | None = Field(default=None, ge=0.0, le=1.0)
    tau: float | None = Field(default=None, gt=0.0, le=1.0)
    expl_std: float | None = Field(default=None, ge=0.0, le=10.0)
    target_noise: float | None = Field(default=None, ge=0.0, le=10.0)
    target_noise_clip: float | None = Field(default=None, ge=0.0, le=10.0)
    policy_delay: int | None = Field(default=None, ge=1, le=100)
    critic_warmup: int | None = Field(
        default=None,
        ge=0,
        le=MAX_FINETUNE_STEPS,
        description="critic-only updates before the actor moves",
    )
    eval_every: int | None = Field(
        default=None,
        ge=1,
        le=MAX_FINETUNE_STEPS,
        description="env steps between learning-curve points",
    )
    hidden: int | None = Field(default=None, ge=4, le=MAX_HIDDEN, description="critic width")
    learning_starts: int | None = Field(default=None, ge=1, le=MAX_FINETUNE_STEPS)
    buffer_size: int | None = Field(default=None, ge=64, le=2_000_000)
    reward_scale: float | None = Field(default=None, gt=0.0, le=1e9)
    bc_weight: float | None = Field(
        default=None, ge=0.0, le=100.0, description="pull toward the starting skill (TD3+BC)"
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
    steps: int = Field(
        default=50_000,
        ge=1,
        le=MAX_FINETUNE_STEPS,
        description=f"Env steps (at most {MAX_FINETUNE_STEPS:,}).",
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
