"""Job bodies map onto the trainer's configs, and their limits hold."""

from __future__ import annotations

import dataclasses

import pytest
from pydantic import TypeAdapter, ValidationError

from service.jobs.params import (
    MAX_FINETUNE_STEPS,
    MAX_PRETRAIN_STEPS,
    EvalBudgetBody,
    FinetuneHyperparameters,
    PretrainHyperparameters,
)
from service.jobs.schemas import JobCreate
from trainer.evaluation.finetune import FinetuneConfig
from trainer.evaluation.harness import EvalBudget
from trainer.pretrain.cic import CICConfig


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
