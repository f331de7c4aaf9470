"""The examples in docs/spec.md compile, and the documented errors are the real ones."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from trainer.spec import SpecError, compile_task

from .conftest import FETCH, PLANAR, batch

DOC = (Path(__file__).parents[3] / "docs" / "spec.md").read_text()

PLANAR_EXAMPLES = [
    '{"goal": {"feature": "pos", "target": [50, -30]}}',
    '{"reward": "-dist(pos, [50, -30])"}',
    '{"goal": {"feature": "pos", "target": [50, -30], "shape": "sparse", "tolerance": 5}}',
    '{"reward": "pos.x - prev.pos.x"}',
    '{"reward": "norm(pos)"}',
    '{"reward": "(pos.y > 0) * dist(pos, prev.pos)"}',
    '{"reward": "-min(dist1(pos, [128, 128]), 100)"}',
    '{"reward": "exp(-dist(pos, [0, 100]) / 20)"}',
    '{"reward": "where(pos.x < 0, -abs(pos.y), -dist(pos, [64, 0]))"}',
    '{"reward": "pos.x > 10 and pos.x < 20 and abs(pos.y) <= 5"}',
]
FETCH_EXAMPLES = [
    '{"goal": {"feature": "grip", "target": [1.3, 0.75, 0.55]}}',
    '{"reward": "-dist(block, [1.3, 0.75, 0.42]) - 0.5 * norm(block_rel)"}',
    '{"reward": "within(block.x, 1.3, 0.02) * within(block.y, 0.75, 0.02) - 0.1 * dot(grip_vel, grip_vel)"}',
    '{"reward": "clip(block.z - prev.block.z, -0.01, 0.01) * 100"}',
]
WAYPOINTS = """{"waypoints": [
      {"goal": {"feature": "pos", "target": [60, 0]}, "steps": 100},
      {"reward": "-dist(pos, [60, 60])", "steps": 100}
    ]}"""


@pytest.mark.parametrize(
    ("doc", "schema"),
    [(d, PLANAR) for d in PLANAR_EXAMPLES]
    + [(d, FETCH) for d in FETCH_EXAMPLES]
    + [(WAYPOINTS, PLANAR)],
)
def test_documented_examples_compile(doc: str, schema) -> None:
    assert doc in DOC
    task = compile_task(doc, schema)
    s, n = batch(schema, 8)
    for seg in task.segments:
        assert seg.reward(s, n).shape == (8,)


def test_dense_goal_example_is_the_expression() -> None:
    a = compile_task(PLANAR_EXAMPLES[0], PLANAR).reward
    b = compile_task(PLANAR_EXAMPLES[1], PLANAR).reward
    assert a.ast == b.ast
    s, n = batch(PLANAR, 8)
    assert torch.equal(a(s, n), b(s, n))


@pytest.mark.parametrize(
    ("task", "schema"),
    [
        ({"reward": "-dist(pso, [50, -30])"}, PLANAR),
        ({"goal": {"feature": "grip", "target": [1.3, 0.75]}}, FETCH),
        ({"waypoints": [{"reward": "pos.x", "steps": 1}, {"reward": "pos.y", "steps": 0}]}, PLANAR),
    ],
)
def test_documented_errors(task: dict, schema) -> None:
    with pytest.raises(SpecError) as info:
        compile_task(task, schema)
    assert json.dumps(task) in DOC
    assert json.dumps(info.value.to_dict()) in DOC
