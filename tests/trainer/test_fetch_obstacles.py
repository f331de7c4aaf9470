"""Fetch Barrier and Fetch Tunnel: fetch_push with walls in the MuJoCo model. The envs pass
gymnasium's checker; a wall stops the block (the same pushes without it carry the block on);
the tunnel is entered only from its open side; the tasks compile on fetch_push's features."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from trainer.envs import FETCH_PUSH
from trainer.envs.fetch_obstacles import (
    BARRIER,
    BLOCK_HALF,
    LAYOUTS,
    SPECS,
    TUNNEL,
    FetchPushObstaclesEnv,
    Layout,
    Wall,
    register,
)
from trainer.spec import compile_task

PLUS_X, MINUS_X, PLUS_Y = (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0)


def pushes(layout: str | Layout, actions: list[tuple[float, float]]) -> np.ndarray:
    env = FetchPushObstaclesEnv(layout)
    obs, _ = env.reset(seed=0)
    for a in actions:
        obs, *_ = env.step(np.asarray(a, dtype=np.float32))
    return obs


def far_away(layout: Layout) -> Layout:
    """The same layout with its walls moved off the table's push region (a control)."""
    return dataclasses.replace(layout, walls=(Wall((0.8, 0.3), (0.01, 0.01)),))


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_env_passes_gymnasium_checker(name: str) -> None:
    check_env(FetchPushObstaclesEnv(name), skip_render_check=True)


def test_observation_is_fetch_push_then_the_wall_gap() -> None:
    env = FetchPushObstaclesEnv("barrier")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (FETCH_PUSH.obs_dim + 1,) == (SPECS["barrier"].obs_dim,)
    np.testing.assert_allclose(obs[:2], BARRIER.block_start, atol=1e-3)
    # start (1.25, 0.53): 0.21 m below the wall face, and 0.05 m east of its end
    assert obs[-1] == pytest.approx(BARRIER.wall_gap(obs[:2]), abs=1e-6) and 0.15 < obs[-1] < 0.25
    assert SPECS["barrier"].feature("wall_gap").start == FETCH_PUSH.obs_dim


def test_the_barrier_stops_a_push_that_would_cross_it() -> None:
    actions = [MINUS_X, PLUS_Y, PLUS_Y, PLUS_Y]  # under the wall, then north into it
    blocked = pushes("barrier", actions)
    wall_face = 0.75 - 0.01 - BLOCK_HALF
    assert blocked[1] <= wall_face + 0.005  # held south of the wall ...
    assert abs(blocked[2] - 0.425) < 0.01  # ... on the table, not lifted over it
    assert blocked[-1] < 0.005  # touching
    free = pushes(far_away(BARRIER), actions)
    assert free[1] > 0.9  # the same pushes, without the wall, carry the block on
    around = pushes("barrier", [PLUS_Y, PLUS_Y])  # east of the wall's end: it passes
    assert around[1] > 0.8


def test_the_tunnel_is_entered_only_from_the_south() -> None:
    inside = pushes("tunnel", [PLUS_X, PLUS_Y, PLUS_Y])
    assert inside[0] - BLOCK_HALF > 1.355 and inside[0] + BLOCK_HALF < 1.465
    assert inside[1] > 0.9  # deep in the pocket, near the goal (1.41, 0.95)
    west = pushes("tunnel", [PLUS_Y, PLUS_Y, PLUS_X, PLUS_X])  # north-west, then east
    assert west[0] <= 1.345 - 0.01 - BLOCK_HALF + 0.005  # stopped by the west wall
    free = pushes(far_away(TUNNEL), [PLUS_Y, PLUS_Y, PLUS_X, PLUS_X])
    assert free[0] > 1.4


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_tasks_compile_on_fetch_push_features(name: str) -> None:
    layout = LAYOUTS[name]
    hard = compile_task(layout.task("hard"), FETCH_PUSH.matching_schema)
    easy = compile_task(layout.task("easy"), FETCH_PUSH.matching_schema)
    assert hard.is_sequence and len(hard.segments) == 3 and len(easy.segments) == 2
    assert [s.steps for s in hard.segments] == [30, 30, 30]
    with pytest.raises(ValueError, match="easy"):
        layout.task("medium")


def test_registered_gym_ids_make_the_envs() -> None:
    import gymnasium as gym

    register()
    for name, spec in SPECS.items():
        env = gym.make(spec.gym_id)
        assert isinstance(env.unwrapped, FetchPushObstaclesEnv)
        assert env.unwrapped.layout.name == name
        assert env.observation_space.shape == (spec.obs_dim,)
