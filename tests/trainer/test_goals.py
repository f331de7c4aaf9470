"""The evaluation protocol's goal sets (trainer.evaluation.goals): the values the benches have
always evaluated on, the dev and held-out sets of a family apart, every goal in its env's box."""

from __future__ import annotations

import ast
import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

from trainer.envs import get_env_spec
from trainer.evaluation import goals
from trainer.spec import compile_task, parse_task

# sha256 of json.dumps(set) as the benches defined each set at a9cc708, before the sets moved
# here (bench/planar_eval.py GOALS, bench/planar_waypoints.py TASKS, bench/fetch_eval.py
# REACH_REFERENCE and goals_for(...) on the env's box, bench/kitchen_eval.py DEV_TASKS,
# trainer/envs/kitchen.py KITCHEN_TASKS). json.dumps keeps the order (the order the benches run
# and print the goals in) and ints apart from floats (the per-goal lines print them): either
# changes a bench's output, so either fails here. A held-out set is never edited; if a dev set
# really must change, the new hash goes here with the reason in the commit.
PINNED = {
    "PLANAR_HELD_OUT_GOALS": "aa7d3d150dd17ab015f3a84e07a054f27e820796061920d21775255a52005eb6",
    "PLANAR_DEV_GOALS": "52401b8c0e52de288b8130b2d59797819a0f9142861dffd1175dcd560205d2b4",
    "PLANAR_DEV_WAYPOINT_TASKS": "8995f1e774d33baf5a02f5eeb2e957a9e730b69d45b9fcbdf1c6fcab3c2b7561",
    "FETCH_REACH_PAPER_GOALS": "542637655990bbafebc2fe6a6b5e429113dd184d1f7b29f50e12d7ecaa163d99",
    "FETCH_REACH_HELD_OUT_GOALS": "bef2ac834790ead3e206b5affef445bab1dd53f01ef61545ebc790e86cc562e0",
    "FETCH_REACH_DEV_GOALS": "9a1112b7d0e7c77e1c30d2f26d080a323315eaff00f238e786ac24cc22f2ad8c",
    "FETCH_PUSH_HELD_OUT_GOALS": "e86c93c8179781de54a3643b5aa3ef45281864c9d3e861ace61a2c7454fd188b",
    "FETCH_PUSH_DEV_GOALS": "0bf2fe1e90e9965c20b233b6b8ef59a248a8e71ac5eb33bb0e7d256f70f0f498",
    "KITCHEN_HELD_OUT_TASKS": "821bdd918f614f4492b53211db328b9d1e3f4312a9fa644c192ef173bad51819",
    "KITCHEN_DEV_TASKS": "b2c5307ee96535fc1835352f2f58591fe1524d87e7f6170a2160dd54f0ce4a6d",
}

# (dev set, held-out set, env, feature) per point-goal family.
POINT_FAMILIES = [
    ("PLANAR_DEV_GOALS", "PLANAR_HELD_OUT_GOALS", "planar", "pos"),
    ("FETCH_REACH_DEV_GOALS", "FETCH_REACH_HELD_OUT_GOALS", "fetch_reach", "grip"),
    ("FETCH_PUSH_DEV_GOALS", "FETCH_PUSH_HELD_OUT_GOALS", "fetch_push", "block_xy"),
]


def _goal_task(feature: str, target: Any) -> dict[str, Any]:
    return {"goal": {"feature": feature, "target": list(target)}}


def _in_box(env: str, feature: str, target: Any) -> bool:
    f = get_env_spec(env).feature(feature)
    return len(target) == f.dim and all(
        lo <= x <= hi for x, lo, hi in zip(target, f.low, f.high, strict=True)
    )


@pytest.mark.parametrize("name", sorted(PINNED))
def test_every_set_holds_the_values_the_benches_evaluated_on(name: str) -> None:
    digest = hashlib.sha256(json.dumps(getattr(goals, name)).encode()).hexdigest()
    assert digest == PINNED[name], f"{name} differs from the goals every reported figure used"


def test_every_set_is_pinned() -> None:
    """A set added to the module gets its hash here too (names bound at its top level)."""
    tree = ast.parse(Path(goals.__file__).read_text())
    targets = [t for n in tree.body if isinstance(n, ast.Assign) for t in n.targets]
    targets += [n.target for n in tree.body if isinstance(n, ast.AnnAssign)]
    sets = {
        t.id for t in targets if isinstance(t, ast.Name) and t.id.endswith(("_GOALS", "_TASKS"))
    }
    assert sets == set(PINNED)


@pytest.mark.parametrize(("dev", "held_out", "env", "feature"), POINT_FAMILIES)
def test_dev_and_held_out_point_goals_are_disjoint_and_distinct(
    dev: str, held_out: str, env: str, feature: str
) -> None:
    d, h = getattr(goals, dev), getattr(goals, held_out)
    assert len(set(d)) == len(d) and len(set(h)) == len(h)
    assert not set(map(tuple, d)) & set(map(tuple, h))


def test_reach_dev_goals_are_none_of_the_papers() -> None:
    assert not set(goals.FETCH_REACH_DEV_GOALS) & set(goals.FETCH_REACH_PAPER_GOALS)


def test_kitchen_dev_and_held_out_tasks_are_disjoint() -> None:
    dev, held_out = goals.KITCHEN_DEV_TASKS, goals.KITCHEN_HELD_OUT_TASKS
    assert not set(dev) & set(held_out)
    specs = [{json.dumps(t, sort_keys=True) for t in tasks.values()} for tasks in (dev, held_out)]
    assert not specs[0] & specs[1]


def test_waypoint_tasks_visit_dev_goals_only() -> None:
    dev = set(goals.PLANAR_DEV_GOALS)
    for task in goals.PLANAR_DEV_WAYPOINT_TASKS:
        assert 2 <= len(task) <= 3 and set(task) <= dev


@pytest.mark.parametrize(("dev", "held_out", "env", "feature"), POINT_FAMILIES)
def test_every_point_goal_lies_in_its_feature_box_and_compiles(
    dev: str, held_out: str, env: str, feature: str
) -> None:
    schema = get_env_spec(env).matching_schema
    for name in (dev, held_out):
        for g in getattr(goals, name):
            assert _in_box(env, feature, g), f"{name}: {g} outside {env}'s {feature} box"
            compile_task(parse_task(_goal_task(feature, g)), schema)


def test_every_kitchen_target_lies_in_its_feature_box_and_compiles() -> None:
    schema = get_env_spec("franka_kitchen").matching_schema
    for tasks in (goals.KITCHEN_DEV_TASKS, goals.KITCHEN_HELD_OUT_TASKS):
        for name, task in tasks.items():
            goal = task["goal"]
            assert _in_box("franka_kitchen", goal["feature"], goal["target"]), name
            compile_task(parse_task(task), schema)


def test_reach_held_out_is_the_papers_clipped_to_the_box_then_ours() -> None:
    f = get_env_spec("fetch_reach").feature("grip")
    clipped = [
        tuple(round(min(max(x, lo), hi), 3) for x, lo, hi in zip(g, f.low, f.high, strict=True))
        for g in goals.FETCH_REACH_PAPER_GOALS
    ]
    assert list(goals.FETCH_REACH_HELD_OUT_GOALS[:4]) == clipped
    # the one the paper gives outside the workspace is the reason for the clipping
    assert not _in_box("fetch_reach", "grip", goals.FETCH_REACH_PAPER_GOALS[1])
