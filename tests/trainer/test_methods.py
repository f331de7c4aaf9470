"""The registry of selection methods: what it declares is what runs and what is served."""

from __future__ import annotations

import inspect
import subprocess
import sys

import pytest
import torch

from trainer.epic import ABLATION_METRICS
from trainer.evaluation.harness import ALL_METHODS, DEFAULT_METHODS, IRM
from trainer.selection.methods import METHOD_NAMES, METHODS, BudgetError, budget_params, get_method
from trainer.selection.metrics import METRICS
from trainer.selection.search import select


def _bowl(z: torch.Tensor) -> torch.Tensor:
    return ((z - 0.3) ** 2).sum(dim=-1)


@pytest.mark.parametrize("name", METHOD_NAMES)
def test_every_method_runs_by_name_and_stays_in_the_support(name: str) -> None:
    res = select(name, _bowl, 3, low=0.0, high=1.0, seed=0)
    assert res.method == name and res.env_samples == 0
    assert all(0.0 <= x <= 1.0 for x in res.skill)
    assert res.loss == pytest.approx(float(_bowl(torch.tensor([res.skill]))[0]), abs=1e-9)


@pytest.mark.parametrize("name", METHOD_NAMES)
def test_budget_names_are_keywords_of_the_search_function(name: str) -> None:
    m = METHODS[name]
    params = inspect.signature(m.search).parameters
    assert set(m.budget_names) <= set(params)
    assert m.defaults() == {n: params[n].default for n in m.budget_names}


def test_defaults_are_the_papers() -> None:
    assert METHODS["cem"].defaults() == {"iterations": 5, "samples": 1000, "elites": 100}
    assert METHODS["gd"].defaults()["lr"] == 5e-3


def test_budget_checks_name_the_fields() -> None:
    with pytest.raises(BudgetError, match="do not apply to method 'cem'") as e:
        METHODS["cem"].check_budget({"n_points": 3})
    assert e.value.fields == ["n_points"]
    with pytest.raises(BudgetError, match="must not exceed") as e:
        METHODS["cem"].check_budget({"samples": 10})  # the default 100 elites > 10 samples
    assert e.value.fields == ["elites", "samples"]
    with pytest.raises(BudgetError, match="at most"):
        METHODS["gd"].check_budget({"steps": 5000, "restarts": 64})
    with pytest.raises(BudgetError, match="must be int"):
        METHODS["random"].check_budget({"n_candidates": 2.5})
    with pytest.raises(BudgetError, match=r">= 1 and <= 100000"):
        METHODS["random"].check_budget({"n_candidates": 0})
    assert METHODS["gd"].check_budget({"lr": 1}) == {"lr": 1}
    with pytest.raises(ValueError, match=f"valid: {', '.join(METHOD_NAMES)}"):
        get_method("annealing")


def test_everything_else_derives_from_the_registry() -> None:
    from service.jobs.schemas import EvaluateParams, FinetuneParams
    from service.schemas import Budget, SelectRequest

    assert set(ABLATION_METRICS) < set(METRICS)
    assert set(IRM) == {m.eval_name for m in METHODS.values()} <= set(ALL_METHODS)
    assert {m.eval_name for m in METHODS.values() if m.in_default_eval} <= set(DEFAULT_METHODS)
    req = SelectRequest.model_json_schema()["properties"]
    assert tuple(req["method"]["enum"]) == METHOD_NAMES
    assert tuple(req["metric"]["anyOf"][0]["enum"]) == METRICS  # optional: the library's
    fin_metric = FinetuneParams.model_json_schema()["properties"]["metric"]["anyOf"][0]
    assert tuple(fin_metric["enum"]) == METRICS
    assert set(Budget.model_fields) == set(budget_params())
    fin = FinetuneParams.model_json_schema()["properties"]["method"]["anyOf"][0]
    assert tuple(fin["enum"]) == METHOD_NAMES
    ev = EvaluateParams.model_json_schema()["properties"]["methods"]["items"]
    from trainer.evaluation.long_horizon import SEQUENCE_METHODS

    assert set(ev["enum"]) == set(ALL_METHODS) | set(SEQUENCE_METHODS)  # single, waypoint tasks


def test_the_registry_imports_no_torch() -> None:
    code = "import sys, trainer.selection.methods; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_metrics_and_eval_budget_come_from_the_entry() -> None:
    from trainer.evaluation.harness import EvalBudget

    with pytest.raises(ValueError, match="cannot score metric 'imagined'"):
        METHODS["gd"].check_metric("imagined")  # not differentiated through the model
    METHODS["cem"].check_metric("imagined")
    gd = METHODS["gd"]
    assert {k: getattr(EvalBudget(gd_steps=7), f) for k, f in gd.eval_budget} == {"steps": 7}
    assert all(not m.eval_budget for m in METHODS.values() if m.name != "gd")


def test_model_metrics_default_to_the_model_budget() -> None:
    cem = METHODS["cem"]
    assert cem.defaults_for("epic") == cem.defaults()
    small = cem.defaults_for("imagined")
    assert small == cem.defaults_for("epic+imagined") == {**cem.defaults(), **cem.model_budget}
    assert cem.full_budget("imagined", {"samples": 80}) == {**small, "samples": 80}
    assert small["samples"] * small["iterations"] < cem.defaults()["samples"]
    cem.check_budget(dict(cem.model_budget))  # within the request bounds
    assert "no env samples" in METHODS["random"].describe()


def test_methods_sharing_a_budget_keyword_must_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    import trainer.selection.methods as tm

    clash = dataclasses.replace(
        METHODS["grid"], name="grid2", budget=(tm.BudgetParam("n_points", int, ge=1, le=3),)
    )
    monkeypatch.setattr(tm, "_REGISTERED", (*tm._REGISTERED, clash))
    with pytest.raises(TypeError, match="disagree on budget 'n_points'"):
        tm.budget_params()
