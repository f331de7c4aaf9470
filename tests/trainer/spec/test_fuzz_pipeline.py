"""Fuzz of the whole spec pipeline as selection runs it: task JSON -> parser -> type checker ->
compiler -> evaluation on a batch of states -> the reward check. Only typed errors come out
(a SpecError with its code and position, or a DegenerateReward saying which states), or
finite rewards; never another exception. Short here; bench/robustness/fuzz_spec.py runs it long."""

from __future__ import annotations

import json
from typing import Any

import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trainer.epic.degenerate import DegenerateReward, check_values
from trainer.spec import ERROR_CODES, SpecError, compile_task

from .conftest import FETCH, PLANAR, batch
from .test_property import sources, typed_rewards

B = 64
STATES = {
    "planar": batch(PLANAR, B, dtype=torch.float32),
    "fetch": batch(FETCH, B, dtype=torch.float32),
}
SCHEMAS = {"planar": PLANAR, "fetch": FETCH}

# Random text, token soup and grammar trees, and well-typed rewards (which reach evaluation).
rewards = st.one_of(sources, typed_rewards, typed_rewards)
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**30), 10**30),
    st.sampled_from([0, 1, -1, 1e308, -1e308, 1e-320, 500, 128]),
)
junk = st.one_of(st.none(), st.booleans(), st.text(max_size=10), numbers)
goals = st.fixed_dictionaries(
    {
        "feature": st.sampled_from(["pos", "pos", "grip", "block", "nope"]) | junk,
        "target": st.lists(numbers, min_size=2, max_size=3) | st.lists(numbers | junk) | junk,
    },
    optional={"shape": st.sampled_from(["dense", "sparse", "x"]), "tolerance": numbers},
)
segments = st.one_of(
    st.fixed_dictionaries({"reward": rewards, "steps": st.integers(-2, 20) | junk}),
    st.fixed_dictionaries({"goal": goals, "steps": st.integers(1, 20)}),
    junk,
)
tasks = st.one_of(
    st.builds(lambda r: {"reward": r}, rewards),
    st.builds(lambda g: {"goal": g}, goals),
    st.builds(lambda w: {"waypoints": w}, st.lists(segments, max_size=4)),
    st.dictionaries(st.sampled_from(["reward", "goal", "waypoints", "x"]), junk, max_size=2),
)


def _expression_of(task: Any, location: str | None) -> str | None:
    """The expression text a SpecError's span indexes into, when the task names one."""
    if not isinstance(task, dict) or location is None:
        return None
    if location == "reward":
        src = task.get("reward")
        return src if isinstance(src, str) else None
    if location.startswith("waypoints[") and location.endswith("].reward"):
        i = int(location[len("waypoints[") : -len("].reward")])
        seg = task.get("waypoints", [])[i]
        return seg.get("reward") if isinstance(seg, dict) else None
    return None


def run_pipeline(task: Any, env: str, as_text: bool) -> str:
    """One input through the pipeline: its outcome, or an AssertionError (or any other
    exception) for a crash."""
    doc = json.dumps(task, allow_nan=True) if as_text else task
    try:
        compiled = compile_task(doc, SCHEMAS[env])
    except SpecError as err:
        assert err.code in ERROR_CODES and isinstance(err.message, str) and err.message
        json.dumps(err.to_dict(), allow_nan=False)
        if err.span is not None:
            start, end = err.span
            src = _expression_of(task, err.location)
            assert src is not None, (err, task)
            assert 0 <= start <= end <= len(src), (err, src)
        return "spec_error"
    s, sn = STATES[env]
    for seg in compiled.segments:
        out = seg.reward(s, sn)
        assert out.shape == (B,) and out.dtype == torch.float32
        try:
            check_values(out)
        except DegenerateReward as err:
            assert err.kind in ("non_finite", "constant") and err.total == B
            assert err.bad is not None and 0 < err.bad <= B
            return err.kind
        assert bool(torch.isfinite(out).all())
    return "finite"


@settings(
    max_examples=500,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(task=tasks, env=st.sampled_from(["planar", "fetch"]), as_text=st.booleans())
def test_pipeline_yields_only_typed_errors_or_finite_rewards(
    task: Any, env: str, as_text: bool
) -> None:
    assert run_pipeline(task, env, as_text) in ("spec_error", "non_finite", "constant", "finite")


def test_pipeline_outcomes_on_known_inputs() -> None:
    cases = {
        "spec_error": {"reward": "9**9**9**9"},
        "non_finite": {"reward": "log(-abs(pos.x) - 1)"},
        "constant": {"reward": "2 + 0 * pos.x"},
        "finite": {"goal": {"feature": "pos", "target": [500, 500]}},
    }
    for outcome, task in cases.items():
        assert run_pipeline(task, "planar", False) == outcome, task
        assert run_pipeline(task, "planar", True) == outcome, task
