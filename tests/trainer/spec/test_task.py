"""Task JSON: models, parse_task errors and locations, goal shorthand, waypoints, hashes."""

from __future__ import annotations

import json

import pytest
import torch
from pydantic import ValidationError

from trainer.spec import (
    CompiledTask,
    GoalSpec,
    GoalTask,
    RewardTask,
    Segment,
    SpecError,
    TaskSpec,
    WaypointsTask,
    compile_expression,
    compile_task,
    goal_to_ast,
    goal_to_source,
    parse_expression,
    parse_task,
    spec_hash,
)
from trainer.spec.limits import MAX_SOURCE_LENGTH, MAX_WAYPOINTS, MIN_WAYPOINTS

from .conftest import FETCH, PLANAR, batch


def invalid(obj, code: str = "invalid_task") -> SpecError:
    with pytest.raises(SpecError) as info:
        parse_task(obj)
    assert info.value.code == code, info.value
    return info.value


def seg(i: int = 0, steps: int = 10) -> dict:
    return {"reward": f"-dist(pos, [{i}, 0])", "steps": steps}


# --- parsing the three task kinds ------------------------------------------------------


def test_parse_each_kind_from_dict_and_json() -> None:
    r = {"reward": "-dist(pos, [50, -30])"}
    g = {"goal": {"feature": "grip", "target": [1.3, 0.75, 0.55]}}
    w = {"waypoints": [seg(0), {"goal": {"feature": "pos", "target": [1, 2]}, "steps": 5}]}
    assert isinstance(parse_task(r), RewardTask)
    assert isinstance(parse_task(json.dumps(r)), RewardTask)
    goal = parse_task(g)
    assert isinstance(goal, GoalTask)
    assert goal.goal.shape == "dense" and goal.goal.tolerance == 0.05
    assert goal.goal.target == (1.3, 0.75, 0.55)
    wp = parse_task(json.dumps(w).encode())
    assert isinstance(wp, WaypointsTask) and len(wp.waypoints) == 2
    assert wp.waypoints[1].goal is not None and wp.waypoints[1].steps == 5
    assert parse_task(goal) is goal
    assert parse_task(TaskSpec.model_validate(r)) == parse_task(r)


def test_integers_are_numbers_but_strings_and_bools_are_not() -> None:
    assert parse_task({"goal": {"feature": "pos", "target": [1, 2]}}).goal.target == (1.0, 2.0)
    e = invalid({"goal": {"feature": "pos", "target": ["1", 2]}})
    assert e.location == "goal.target[0]"
    e = invalid({"goal": {"feature": "pos", "target": [True, 2]}})
    assert e.location == "goal.target[0]"
    e = invalid({"waypoints": [seg(), {"reward": "pos.x", "steps": "3"}]})
    assert e.location == "waypoints[1].steps"
    e = invalid({"waypoints": [seg(), {"reward": "pos.x", "steps": True}]})
    assert e.location == "waypoints[1].steps"
    e = invalid({"reward": 3})
    assert e.location == "reward"


@pytest.mark.parametrize(
    ("obj", "location"),
    [
        ({"goal": {"feature": "pos", "target": [1, float("nan")]}}, "goal.target[1]"),
        ({"goal": {"feature": "pos", "target": [float("inf"), 1]}}, "goal.target[0]"),
        ('{"goal": {"feature": "pos", "target": [1, NaN]}}', "goal.target[1]"),
        ('{"goal": {"feature": "pos", "target": [Infinity, 1]}}', "goal.target[0]"),
        ({"goal": {"feature": "pos", "target": [1, 2], "tolerance": 0}}, "goal.tolerance"),
        ({"goal": {"feature": "pos", "target": [1, 2], "tolerance": -1}}, "goal.tolerance"),
        (
            {"goal": {"feature": "pos", "target": [1, 2], "tolerance": float("inf")}},
            "goal.tolerance",
        ),
        ({"goal": {"feature": "pos", "target": [1, 2], "shape": "smooth"}}, "goal.shape"),
        ({"goal": {"feature": "pos", "target": []}}, "goal.target"),
        ({"goal": {"feature": "pos"}}, "goal.target"),
        ({"goal": {"feature": "p os", "target": [1]}}, "goal.feature"),
        ({"goal": {"feature": "__class__.x", "target": [1]}}, "goal.feature"),
        ({"goal": [1, 2]}, "goal"),
    ],
)
def test_goal_validation(obj, location: str) -> None:
    e = invalid(obj)
    assert e.location == location
    assert e.message.startswith(f"{location}: ")
    assert e.span is None


@pytest.mark.parametrize(
    ("obj", "location"),
    [
        ({"reward": "pos.x", "steps": 3}, "steps"),
        ({"reward": "pos.x", "name": "x"}, "name"),
        ({"goal": {"feature": "pos", "target": [1, 2], "colour": "red"}}, "goal.colour"),
        ({"waypoints": [seg(), {**seg(), "why": 1}]}, "waypoints[1].why"),
        ({"waypoints": [seg(), seg()], "loop": True}, "loop"),
    ],
)
def test_extra_keys_are_forbidden(obj, location: str) -> None:
    e = invalid(obj)
    assert e.location == location
    assert "unknown key" in e.message


def test_task_kind_errors() -> None:
    for obj in ({}, {"rewards": "x"}, {"reward": "x", "goal": {"feature": "x", "target": [1]}}):
        e = invalid(obj)
        assert "exactly one of" in e.message
    assert "JSON object" in invalid([1, 2]).message
    assert "JSON object" in invalid(None).message
    assert "not valid JSON" in invalid("{'reward': 1}").message
    assert "not valid JSON" in invalid('{"reward": ' + "[" * 100_000).message


@pytest.mark.parametrize("n", [0, 1, MAX_WAYPOINTS + 1, 40])
def test_waypoint_count_limits(n: int) -> None:
    e = invalid({"waypoints": [seg(i) for i in range(n)]}, code="limit")
    assert e.location == "waypoints"
    assert f"{MIN_WAYPOINTS} to {MAX_WAYPOINTS}" in e.message and f"got {n}" in e.message


@pytest.mark.parametrize("n", [MIN_WAYPOINTS, MAX_WAYPOINTS])
def test_waypoint_counts_at_the_limits_are_fine(n: int) -> None:
    task = compile_task({"waypoints": [seg(i) for i in range(n)]}, PLANAR)
    assert len(task.segments) == n and task.is_sequence


@pytest.mark.parametrize(
    ("bad", "location"),
    [
        ({"reward": "pos.x", "steps": 0}, "waypoints[2].steps"),
        ({"reward": "pos.x", "steps": -5}, "waypoints[2].steps"),
        ({"reward": "pos.x", "steps": 1.5}, "waypoints[2].steps"),
        ({"reward": "pos.x", "steps": 10**12}, "waypoints[2].steps"),
        ({"reward": "pos.x"}, "waypoints[2].steps"),
        ({"steps": 3}, "waypoints[2]"),
        (
            {"reward": "pos.x", "goal": {"feature": "pos", "target": [1, 2]}, "steps": 3},
            "waypoints[2]",
        ),
        ({"reward": "pos.x", "steps": 3, "extra": 1}, "waypoints[2].extra"),
        ("pos.x", "waypoints[2]"),
    ],
)
def test_bad_segments(bad, location: str) -> None:
    e = invalid({"waypoints": [seg(0), seg(1), bad, seg(3)]})
    assert e.location == location
    assert e.message.startswith(f"{location}: ")
    assert str(e) == e.message  # the location is not repeated


def test_too_long_expression_in_a_task_is_a_limit() -> None:
    e = invalid({"reward": "x" * (MAX_SOURCE_LENGTH + 1)}, code="limit")
    assert e.location == "reward"
    e = invalid(json.dumps({"reward": "x" * 1_000_000}), code="limit")


# --- the goal shorthand --------------------------------------------------------------


@pytest.mark.parametrize(
    ("goal", "expr", "schema"),
    [
        ({"feature": "pos", "target": [50, -30]}, "-dist(pos, [50, -30])", PLANAR),
        (
            {"feature": "pos", "target": [50, -30], "shape": "dense"},
            "-dist(pos,[50.0,-30.0])",
            PLANAR,
        ),
        (
            {"feature": "pos", "target": [1.5, 2], "shape": "sparse"},
            "within(pos, [1.5, 2], 0.05)",
            PLANAR,
        ),
        ({"feature": "grip", "target": [1.3, 0.75, 0.55]}, "-dist(grip, [1.3, 0.75, 0.55])", FETCH),
        (
            {"feature": "block", "target": [1.3, -0.75, 1e-5], "shape": "sparse", "tolerance": 0.1},
            "within(block, [1.3, -0.75, 0.00001], 0.1)",
            FETCH,
        ),
    ],
)
def test_goal_shorthand_equals_expression(goal: dict, expr: str, schema) -> None:
    spec = GoalSpec.model_validate(goal)
    assert goal_to_ast(spec) == parse_expression(expr)
    assert parse_expression(goal_to_source(spec)) == goal_to_ast(spec)
    from_goal = compile_task({"goal": goal}, schema)
    from_expr = compile_task({"reward": expr}, schema)
    assert from_goal.reward.ast == from_expr.reward.ast
    s, n = batch(schema, 64)
    on_target = n[:4].clone()
    on_target[:, schema.slice(spec.feature)] = torch.tensor(spec.target, dtype=n.dtype)
    s, n = torch.cat([s, s[:4]]), torch.cat([n, on_target])
    got = from_goal.reward(s, n)
    torch.testing.assert_close(got, from_expr.reward(s, n))
    if spec.shape == "sparse":
        assert torch.all(got[-4:] == 1) and torch.all(got[:32] == 0)
    else:
        assert torch.all(got[-4:] == 0) and torch.all(got[:-4] < 0)


def test_goal_errors_at_compile_time() -> None:
    with pytest.raises(SpecError) as info:
        compile_task({"goal": {"feature": "grip", "target": [1.3, 0.75]}}, FETCH)
    e = info.value
    assert e.code == "dimension" and e.location == "goal.target"
    assert "2 numbers" in e.message and "3 dimensions" in e.message
    with pytest.raises(SpecError) as info:
        compile_task({"goal": {"feature": "gripper", "target": [1.3, 0.75, 0.5]}}, FETCH)
    e = info.value
    assert e.code == "unknown_name" and e.location == "goal.feature"
    assert "did you mean 'grip'?" in e.message
    wp = {"waypoints": [seg(), {"goal": {"feature": "pos", "target": [1]}, "steps": 3}]}
    with pytest.raises(SpecError) as info:
        compile_task(wp, PLANAR)
    assert info.value.location == "waypoints[1].goal.target"


# --- compiling tasks -----------------------------------------------------------------


def test_compile_single_tasks() -> None:
    task = compile_task({"reward": "-dist(pos, [50, -30])"}, {"pos": 2})
    assert isinstance(task, CompiledTask)
    assert not task.is_sequence and len(task.segments) == 1
    assert task.segments[0].steps is None
    assert task.reward is task.segments[0].reward
    assert (
        task.spec_hash
        == task.reward.spec_hash
        == spec_hash(RewardTask(reward="-dist(pos, [50, -30])"))
    )
    assert task.reward.spec_hash == compile_expression("-dist(pos, [50, -30])", PLANAR).spec_hash


def test_compile_waypoints() -> None:
    wp = {
        "waypoints": [
            {"goal": {"feature": "pos", "target": [10, 0]}, "steps": 50},
            {"reward": "-dist(pos, [10, 10]) + 0 * prev.pos.x", "steps": 70},
        ]
    }
    task = compile_task(wp, PLANAR)
    assert task.is_sequence
    assert [sg.steps for sg in task.segments] == [50, 70]
    assert task.segments[1].reward.uses_prev and not task.segments[0].reward.uses_prev
    assert task.segments[0].reward.source == "-dist(pos, [10.0, 0.0])"
    assert task.segments[0].reward.spec_hash == spec_hash(
        GoalTask(goal=GoalSpec(feature="pos", target=(10, 0)))
    )
    assert task.spec_hash != task.segments[0].reward.spec_hash
    with pytest.raises(ValueError):
        _ = task.reward


def test_expression_errors_carry_task_locations() -> None:
    wp = {"waypoints": [seg(0), {"reward": "-dist(pso, [1, 2])", "steps": 3}, seg(2)]}
    with pytest.raises(SpecError) as info:
        compile_task(wp, PLANAR)
    e = info.value
    assert e.code == "unknown_name" and e.location == "waypoints[1].reward"
    assert e.span == (6, 9)
    assert str(e).startswith("waypoints[1].reward: unknown feature 'pso'")
    with pytest.raises(SpecError) as info:
        compile_task({"reward": "1 +"}, PLANAR)
    assert info.value.location == "reward" and info.value.code == "syntax"
    with pytest.raises(SpecError) as info:
        compile_expression("1 +", PLANAR, location="waypoints[0].reward")
    assert info.value.location == "waypoints[0].reward"


def test_spec_hash_is_canonical() -> None:
    a = compile_task({"goal": {"feature": "pos", "target": [1, 2]}}, PLANAR).spec_hash
    b = compile_task(
        '{"goal": {"tolerance": 0.05, "target": [1.0, 2.0], "shape": "dense", "feature": "pos"}}',
        PLANAR,
    ).spec_hash
    assert a == b
    c = compile_task({"goal": {"feature": "pos", "target": [1, 2.5]}}, PLANAR).spec_hash
    assert c != a
    # Stable across processes and versions: pinned value of the canonical JSON's sha256.
    import hashlib

    canon = '{"goal":{"feature":"pos","shape":"dense","target":[1.0,2.0],"tolerance":0.05}}'
    assert a == hashlib.sha256(canon.encode()).hexdigest()
    w1 = {"waypoints": [seg(0), seg(1)]}
    w2 = {"waypoints": [seg(1), seg(0)]}
    assert compile_task(w1, PLANAR).spec_hash != compile_task(w2, PLANAR).spec_hash


def test_models_are_frozen_and_segments_convert() -> None:
    task = parse_task(
        {"waypoints": [seg(0), {"goal": {"feature": "pos", "target": [1, 2]}, "steps": 2}]}
    )
    assert isinstance(task, WaypointsTask)
    with pytest.raises(ValidationError):
        task.waypoints[0].steps = 3  # type: ignore[misc]
    assert isinstance(task.waypoints[0].as_task(), RewardTask)
    assert isinstance(task.waypoints[1].as_task(), GoalTask)
    assert isinstance(task.waypoints[0], Segment)


def test_openapi_schema_is_clean() -> None:
    schema = TaskSpec.model_json_schema()
    assert [ref["$ref"] for ref in schema["oneOf"]] == [
        "#/$defs/RewardTask",
        "#/$defs/GoalTask",
        "#/$defs/WaypointsTask",
    ]
    defs = schema["$defs"]
    assert set(defs) == {"RewardTask", "GoalTask", "GoalSpec", "WaypointsTask", "Segment"}
    assert all(d.get("additionalProperties") is False for d in defs.values())
    assert defs["WaypointsTask"]["properties"]["waypoints"]["minItems"] == MIN_WAYPOINTS
    assert defs["WaypointsTask"]["properties"]["waypoints"]["maxItems"] == MAX_WAYPOINTS
    assert defs["GoalSpec"]["properties"]["tolerance"]["exclusiveMinimum"] == 0
    assert defs["Segment"]["properties"]["steps"]["minimum"] == 1
    json.dumps(schema)  # serialisable
    for model in (RewardTask, GoalTask, WaypointsTask, Segment, GoalSpec):
        json.dumps(model.model_json_schema())


def test_spec_error_from_framework_validation() -> None:
    from trainer.spec import spec_error_from_validation

    with pytest.raises(ValidationError) as info:
        TaskSpec.model_validate({"waypoints": [seg(0), {"reward": "pos.x", "steps": 0}]})
    err = spec_error_from_validation(info.value)
    assert err.code == "invalid_task" and err.location == "waypoints[1].steps"
