"""The params of a pretrain job: one run or a sweep (seeds × a grid of hyperparameters), each
run a trainer config (``trainer.pipelines.train_library.make_config``) and a library version.
The hyperparameters are the overrides of ``trainer.pretrain.cic.CICConfig``, derived from its
declaration (``service.jobs.params.config_overrides``); a job only narrows ``log_every``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import ConfigDict, Field, ValidationError, field_validator, model_validator

from service.jobs.params import ConfigOverrides, Resources, Seed, config_overrides
from service.schemas import LibraryName, RequestModel
from trainer.common.config import MAX_PRETRAIN_STEPS, Bounds, within
from trainer.envs import DEFAULT_ENV, ENV_SPECS
from trainer.pipelines.train_library import make_config
from trainer.pretrain.cic import CICConfig
from trainer.pretrain.dads import DADSConfig
from trainer.pretrain.loop import PretrainConfig


def _fields(config: type) -> set[str]:
    return {f.name for f in dataclasses.fields(config)}


CIC_ONLY = tuple(sorted(_fields(CICConfig) - _fields(DADSConfig)))
# A job's progress points come at most this many updates apart: a cancel is seen soon.
MAX_JOB_LOG_EVERY = 200

if TYPE_CHECKING:
    PretrainHyperparameters = ConfigOverrides
else:
    PretrainHyperparameters = config_overrides(
        CICConfig,
        name="PretrainHyperparameters",
        doc="""Overrides of the pretraining config, ``trainer.pretrain.cic.CICConfig`` or
``trainer.pretrain.dads.DADSConfig`` (the CIC-only fields are refused for DADS). Defaults:
the env's and the config's, except ``log_every`` = 50 updates, so progress, metrics and
cancel are seen often.""",
        # env, skill_dim, steps and seed: the job's own params; threads: the worker's
        exclude=("env", "skill_dim", "steps", "seed", "threads"),
        tighten={"log_every": Bounds(le=MAX_JOB_LOG_EVERY)},
        module=__name__,
    )


MAX_SWEEP = 16  # versions one pretrain job may register (seeds × grid combinations)
MAX_GRID_KEYS = 2
MAX_GRID_VALUES = 8
GridValue = float | int | str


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
    skill_dim: Annotated[int, within(PretrainConfig, "skill_dim")] | None = Field(
        default=None, description="Default: the env's (trainer.pipelines.train_library)."
    )
    steps: Annotated[int, within(PretrainConfig, "steps")] | None = Field(
        default=None, description=f"Env steps (at most {MAX_PRETRAIN_STEPS:,}); default: the env's."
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
            grid = self.grid or {}
            cic_only = [k for k in CIC_ONLY if getattr(hp, k) is not None or k in grid]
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
