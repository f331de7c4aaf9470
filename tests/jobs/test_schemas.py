"""Job bodies map onto the trainer's configs, and their limits hold."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest
from pydantic import BaseModel, TypeAdapter, ValidationError

from service.jobs.params import EvalBudgetBody, FinetuneHyperparameters, FinetuneParams
from service.jobs.pretrain_params import (
    CIC_ONLY,
    MAX_JOB_LOG_EVERY,
    PretrainHyperparameters,
    PretrainParams,
)
from service.jobs.schemas import JobCreate
from service.schemas import MAX_INT
from trainer.common.config import MAX_FINETUNE_STEPS, MAX_PRETRAIN_STEPS, Bounds, knob_of
from trainer.evaluation.finetune import FinetuneConfig
from trainer.evaluation.harness import EvalBudget
from trainer.pretrain.cic import CICConfig
from trainer.pretrain.dads import DADSConfig
from trainer.pretrain.loop import PretrainConfig


@pytest.mark.parametrize(
    ("model", "config", "top_level"),
    [
        (PretrainHyperparameters, CICConfig, {"env", "skill_dim", "steps", "seed", "threads"}),
        (FinetuneHyperparameters, FinetuneConfig, {"steps", "seed", "threads"}),
        (EvalBudgetBody, EvalBudget, set()),
    ],
)
def test_every_override_is_a_config_field(model: type, config: type, top_level: set) -> None:
    fields = {f.name for f in dataclasses.fields(config)}
    assert set(model.model_fields) <= fields
    assert set(model.model_fields) | top_level == fields  # and nothing is left out


# JSON schema keyword of each bound
_SCHEMA_KEY = {"ge": "minimum", "gt": "exclusiveMinimum", "le": "maximum", "lt": "exclusiveMaximum"}
# Where a job is stricter than the trainer (the trainer's bounds narrowed, never widened).
_JOB_NARROWS = {"log_every": Bounds(le=MAX_JOB_LOG_EVERY), "seed": Bounds(ge=0, le=MAX_INT)}
# Knobs a job does not offer: the worker sets threads; DADS's own knobs are not job params.
_NOT_OFFERED = {"threads", "components", "n_prior", "fixed_std"}


def _schema_bounds(prop: dict[str, Any]) -> dict[str, Any]:
    """The bounds of a property's JSON schema (of its non-null branch where it is optional)."""
    (branch,) = [b for b in prop.get("anyOf", [prop]) if b.get("type") != "null"]
    return {k: branch[key] for k, key in _SCHEMA_KEY.items() if key in branch}


@pytest.mark.parametrize(
    ("params", "hyperparameters", "configs"),
    [
        (PretrainParams, "PretrainHyperparameters", (CICConfig, DADSConfig)),
        (FinetuneParams, "FinetuneHyperparameters", (FinetuneConfig,)),
    ],
)
def test_job_bounds_are_the_trainers(
    params: type[BaseModel], hyperparameters: str, configs: tuple[type, ...]
) -> None:
    """Change detection: every knob of the trainer's configs that a job offers carries the
    knob's own bounds in the job's JSON schema (so in the OpenAPI document), or narrower ones
    where the job says so; none is re-declared with other bounds."""
    schema = params.model_json_schema()
    offered = {**schema["properties"], **schema["$defs"][hyperparameters]["properties"]}
    for config in configs:
        for f in dataclasses.fields(config):
            if f.name in _NOT_OFFERED:
                assert f.name not in offered
                continue
            declared = knob_of(config, f.name).bounds
            want = declared.tightened(_JOB_NARROWS[f.name]) if f.name in _JOB_NARROWS else declared
            assert _schema_bounds(offered[f.name]) == want.kwargs(), (config.__name__, f.name)
            if f.name in schema["$defs"][hyperparameters]["properties"]:
                assert offered[f.name].get("description") == knob_of(config, f.name).doc


def test_cic_only_hyperparameters_are_the_cic_configs_own() -> None:
    cic = {f.name for f in dataclasses.fields(CICConfig)}
    dads = {f.name for f in dataclasses.fields(DADSConfig)}
    base = {f.name for f in dataclasses.fields(PretrainConfig)}
    assert set(CIC_ONLY) == cic - base == cic - dads


def test_bad_hyperparameters_name_the_field() -> None:
    ta: TypeAdapter = TypeAdapter(JobCreate)
    bad = [
        ("pretrain", {}, {"log_every": MAX_JOB_LOG_EVERY + 1}, "log_every", "less than or equal"),
        ("pretrain", {}, {"temperature": 0.0}, "temperature", "greater than 0"),
        ("pretrain", {}, {"pair_mode": "pairs"}, "pair_mode", "'step' or 'start'"),
        (
            "finetune",
            {"library": "x", "task": {}},
            {"policy_delay": 0},
            "policy_delay",
            "equal to 1",
        ),
    ]
    for kind, params, hp, field, msg in bad:
        with pytest.raises(ValidationError) as e:
            ta.validate_python({"kind": kind, "params": {**params, "hyperparameters": hp}})
        (err,) = e.value.errors()
        assert err["loc"][-2:] == ("hyperparameters", field), err
        assert msg in err["msg"], err


def test_limits() -> None:
    ta: TypeAdapter = TypeAdapter(JobCreate)
    ok = ta.validate_python({"kind": "pretrain", "params": {"steps": MAX_PRETRAIN_STEPS}})
    assert ok.params.library_name == "planar-cic"
    for body in (
        {"kind": "pretrain", "params": {"steps": MAX_PRETRAIN_STEPS + 1}},
        {"kind": "pretrain", "params": {"hyperparameters": {"hidden": 4096}}},
        {"kind": "pretrain", "params": {"hyperparameters": {"knn_k": 200, "batch_size": 128}}},
        {
            "kind": "pretrain",
            "params": {"hyperparameters": {"learning_starts": 5000, "buffer_size": 1000}},
        },
        {"kind": "pretrain", "max_attempts": 0},
        {
            "kind": "finetune",
            "params": {"library": "x", "task": {}, "steps": MAX_FINETUNE_STEPS + 1},
        },
        {"kind": "finetune", "params": {"library": "x", "task": {}, "skill": [float("nan")]}},
        {
            "kind": "evaluate",
            "params": {"library": "x", "task": {}, "budget": {"env_cem_samples": 5000}},
        },
    ):
        with pytest.raises(ValidationError):
            ta.validate_python(body)


def test_dads_pretrain_jobs_reject_cic_only_hyperparameters() -> None:
    ta: TypeAdapter = TypeAdapter(JobCreate)
    ok = ta.validate_python(
        {"kind": "pretrain", "params": {"env": "fetch_reach", "algo": "dads", "steps": 1000}}
    )
    assert ok.params.algo == "dads"
    with pytest.raises(ValidationError, match="CIC only"):
        ta.validate_python(
            {
                "kind": "pretrain",
                "params": {
                    "algo": "dads",
                    "hyperparameters": {"knn_k": 8, "updates_per_iter": 2.0},
                },
            }
        )
    with pytest.raises(ValidationError, match=r"\['disc_inputs'\] apply to CIC only"):
        ta.validate_python(
            {
                "kind": "pretrain",
                "params": {"algo": "dads", "hyperparameters": {"disc_inputs": "next"}},
            }
        )
    cic = ta.validate_python(
        {"kind": "pretrain", "params": {"hyperparameters": {"disc_inputs": "next"}}}
    )
    assert cic.params.config().disc_inputs == "next"
    flat = ta.validate_python(
        {
            "kind": "pretrain",
            "params": {"env": "franka_kitchen", "hyperparameters": {"apt_over": "disc"}},
        }
    )
    assert flat.params.config().apt_over == "disc"
    with pytest.raises(ValidationError, match="apt_over"):
        ta.validate_python(
            {"kind": "pretrain", "params": {"hyperparameters": {"apt_over": "hands"}}}
        )


def test_pretrain_jobs_resolve_the_envs_defaults() -> None:
    ta: TypeAdapter = TypeAdapter(JobCreate)
    push = ta.validate_python({"kind": "pretrain", "params": {"env": "fetch_push"}}).params.config()
    assert (push.steps, push.skill_dim, push.n_envs) == (8_000, 4, 8)  # not planar's 1M steps
    planar = ta.validate_python({"kind": "pretrain", "params": {"skill_dim": 2}}).params.config()
    assert planar.skill_dim == 2 and planar.steps == CICConfig().steps
    with pytest.raises(ValidationError, match="learning_starts"):  # checked on the resolved config
        ta.validate_python(
            {
                "kind": "pretrain",
                "params": {"env": "fetch_push", "hyperparameters": {"learning_starts": 30_000}},
            }
        )


def test_uniform_start_states_only_where_the_env_supports_them() -> None:
    ta: TypeAdapter = TypeAdapter(JobCreate)
    ok = ta.validate_python(
        {"kind": "pretrain", "params": {"hyperparameters": {"start_states": "uniform"}}}
    ).params.config()
    assert ok.start_states == "uniform"
    with pytest.raises(
        ValidationError, match="start_states 'uniform' needs an env that can be reset"
    ):
        ta.validate_python(
            {
                "kind": "pretrain",
                "params": {"env": "fetch_reach", "hyperparameters": {"start_states": "uniform"}},
            }
        )
