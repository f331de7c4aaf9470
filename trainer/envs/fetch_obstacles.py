"""Fetch Push with obstacles: the paper's long-horizon tabletop tasks, Fetch Barrier and Fetch
Tunnel (issue 19; ``docs/images/fetch-{barrier,tunnel}.png`` draw them).

Obstacles exist only when a task is run, as in the paper: a library is pretrained on
``fetch_push`` without them, and these envs are that env with walls added to the MuJoCo model
(boxes on the table, built with ``mujoco.MjSpec`` from gymnasium-robotics' own push model, so the
arm, the block and the table are exactly FetchPush-v4's) and the block starting where the task
says. The observation is ``fetch_push``'s, so a fetch_push library's policy reads it unchanged,
followed by one obstacle feature, ``wall_gap``: the distance (m) from the block's edge to the
nearest wall face, 0 when touching, so that a task can penalise contact.

- **Barrier**: one wall centred (1.08, 0.75), half-size 0.12 x 0.01 (x 0.96-1.20 at y 0.75); the
  block starts at (1.25, 0.53); waypoints (1.31, 0.6), (1.31, 0.9), (1.16, 0.9), 30 pushes
  each. Easy: the first two (an L around the wall's end); Hard: all three (a U, ending behind
  the wall).
- **Tunnel**: a pocket around the goal (1.41, 0.95), open only to the south: side walls at
  x = 1.345 and 1.475 (inner faces 0.11 m apart: the 5 cm block and the gripper fit between
  them) from y = 0.80 to 1.02, and a back wall at y = 1.02. The block can enter only moving
  +y from below y = 0.80. It starts at fetch_push's start (1.30, 0.70); waypoints (1.21, 0.65),
  (1.41, 0.65), (1.41, 0.95), 30 pushes each. Easy: the last two (line up under the tunnel,
  then push in); Hard: all three.

Walls are 6 cm tall (the block is 5 cm): the gripper travels above them between pushes (10 cm
above the block's centre) and is stopped by them when it pushes into one.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from trainer.envs.base import EnvSpec, Feature, TaskReward
from trainer.envs.fetch import FETCH_PUSH, FetchPushPrimitivesEnv, _make_inner

WALL_HALF_HEIGHT = 0.03
TABLE_TOP = 0.4  # FetchPush's table surface (m)
BLOCK_HALF = 0.025
PUSHES_PER_WAYPOINT = 30


@dataclass(frozen=True)
class Wall:
    centre: tuple[float, float]
    half: tuple[float, float]  # half-sizes along x and y


@dataclass(frozen=True)
class Layout:
    name: str
    walls: tuple[Wall, ...]
    block_start: tuple[float, float]
    waypoints: tuple[tuple[float, float], ...]
    easy: tuple[int, ...]  # the waypoints of the Easy task (Hard: all)
    pushes_per_waypoint: int = PUSHES_PER_WAYPOINT

    def task(self, level: str = "hard", feature: str = "block_xy") -> dict[str, Any]:
        """The waypoint task in the spec language: one segment per waypoint, each rewarding
        closeness of the block to it for ``pushes_per_waypoint`` pushes."""
        if level not in ("easy", "hard"):
            raise ValueError(f"level is 'easy' or 'hard', not {level!r}")
        idx = self.easy if level == "easy" else tuple(range(len(self.waypoints)))
        return {
            "waypoints": [
                {
                    "goal": {"feature": feature, "target": list(self.waypoints[i])},
                    "steps": self.pushes_per_waypoint,
                }
                for i in idx
            ]
        }

    def wall_gap(self, block_xy: np.ndarray) -> float:
        """Distance from the block's edge to the nearest wall face (0: touching or inside)."""
        gaps = []
        for w in self.walls:
            dx = max(abs(block_xy[0] - w.centre[0]) - w.half[0] - BLOCK_HALF, 0.0)
            dy = max(abs(block_xy[1] - w.centre[1]) - w.half[1] - BLOCK_HALF, 0.0)
            gaps.append(math.hypot(dx, dy))
        return float(min(gaps))


BARRIER = Layout(
    name="barrier",
    walls=(Wall((1.08, 0.75), (0.12, 0.01)),),
    block_start=(1.25, 0.53),
    waypoints=((1.31, 0.6), (1.31, 0.9), (1.16, 0.9)),
    easy=(0, 1),
)
TUNNEL = Layout(
    name="tunnel",
    walls=(
        Wall((1.345, 0.91), (0.01, 0.11)),  # west side
        Wall((1.475, 0.91), (0.01, 0.11)),  # east side
        Wall((1.41, 1.02), (0.075, 0.01)),  # back (north)
    ),
    block_start=(1.30, 0.70),
    waypoints=((1.21, 0.65), (1.41, 0.65), (1.41, 0.95)),
    easy=(1, 2),
)
LAYOUTS = {layout.name: layout for layout in (BARRIER, TUNNEL)}


def _spec(layout: Layout) -> EnvSpec:
    o = FETCH_PUSH.obs_dim
    return EnvSpec(
        name=f"fetch_{layout.name}",
        gym_id=f"skillmatch/Fetch{layout.name.title()}-v0",
        features=(*FETCH_PUSH.features, Feature("wall_gap", o, 1, (0.0,), (0.6,), unit="m")),
        disc_features=FETCH_PUSH.disc_features,
        horizon=layout.pushes_per_waypoint * len(layout.waypoints),
        action_dim=FETCH_PUSH.action_dim,
        skill_steps=FETCH_PUSH.skill_steps,
        step_scale=FETCH_PUSH.step_scale,
        notes=f"fetch_push with the {layout.name} walls (selection and finetuning time only)",
    )


SPECS = {layout.name: _spec(layout) for layout in LAYOUTS.values()}


class FetchPushObstaclesEnv(FetchPushPrimitivesEnv):
    """``FetchPushPrimitivesEnv`` with a layout's walls in the MuJoCo model and its block start;
    observation: fetch_push's, then ``wall_gap``. A push that a wall stops ends there (the
    gripper stalls), as a real arm's controller would, instead of pressing on."""

    stall_m = 0.002

    def __init__(
        self,
        layout: str | Layout = "barrier",
        task: TaskReward | None = None,
        horizon: int | None = None,
    ) -> None:
        self.layout = LAYOUTS[layout] if isinstance(layout, str) else layout
        self.spec_ = SPECS.get(self.layout.name) or _spec(self.layout)
        super().__init__(task, horizon or self.spec_.horizon)
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(self.spec_.obs_dim,), dtype=np.float32
        )
        self._obs = np.zeros(self.spec_.obs_dim, dtype=np.float32)

    def _create_inner(self, inner_id: str) -> Any:
        return _walled_push(self.layout.walls)

    def _observe(self) -> np.ndarray:
        push = super()._observe()
        return np.append(push, np.float32(self.layout.wall_gap(push[:2]))).astype(np.float32)

    def _start_block(self) -> tuple[float, float]:
        return self.layout.block_start


def _walled_push(walls: tuple[Wall, ...]) -> Any:
    """gymnasium-robotics' FetchPush-v4 whose model is its own XML with ``walls`` added
    (static boxes that collide with the block and the gripper)."""
    import mujoco
    from gymnasium_robotics.envs.fetch.push import MujocoFetchPushEnv

    _make_inner("FetchPush-v4")  # registers gymnasium-robotics quietly

    class WalledFetchPush(MujocoFetchPushEnv):
        initial_qpos: Any

        def _initialize_simulation(self) -> None:
            spec = mujoco.MjSpec.from_file(self.fullpath)
            for i, w in enumerate(walls):
                spec.worldbody.add_geom(
                    name=f"obstacle{i}",
                    type=mujoco.mjtGeom.mjGEOM_BOX,
                    pos=[w.centre[0], w.centre[1], TABLE_TOP + WALL_HALF_HEIGHT],
                    size=[w.half[0], w.half[1], WALL_HALF_HEIGHT],
                    rgba=[0.55, 0.35, 0.2, 1.0],
                    # Stiff and hard: the mocap-driven gripper presses the block into a wall
                    # with great force, and MuJoCo's default soft contact lets a 2 cm wall be
                    # pushed through (measured).
                    solref=[0.004, 1.0],
                    solimp=[0.99, 0.999, 0.001, 0.5, 2.0],
                    priority=1,
                )
            # The rest as MujocoRobotEnv._initialize_simulation (gymnasium-robotics 1.4.2)
            # does it, on the compiled spec instead of the XML file.
            self.model = spec.compile()
            self.data = mujoco.MjData(self.model)
            self._model_names = self._utils.MujocoModelNames(self.model)
            self.model.vis.global_.offwidth = self.width
            self.model.vis.global_.offheight = self.height
            self._env_setup(initial_qpos=self.initial_qpos)  # still the joint -> value dict
            self.initial_time = self.data.time
            self.initial_qpos = np.copy(self.data.qpos)
            self.initial_qvel = np.copy(self.data.qvel)

    return WalledFetchPush()


@functools.cache
def _start_obs(layout: str) -> tuple[float, ...]:
    env = FetchPushObstaclesEnv(layout)
    obs, _ = env.reset(seed=0)
    env.close()
    return tuple(float(x) for x in obs[: FETCH_PUSH.obs_dim])


def scene_start(env: str, scene: str) -> torch.Tensor:
    """Where a task in ``scene`` starts, as a library of ``env`` sees it: (1, obs_dim). The
    model metrics imagine from there (the walls are not in any model)."""
    if scene not in LAYOUTS:
        raise ValueError(f"unknown scene {scene!r}; known: {', '.join(sorted(LAYOUTS))}")
    if env != FETCH_PUSH.name:
        raise ValueError(f"scene {scene!r} is a layout of {FETCH_PUSH.name}, not of {env}")
    return torch.tensor([_start_obs(scene)], dtype=torch.float32)


def scene_segment_steps(scene: str) -> int:
    """How long a waypoint segment of ``scene``'s tasks runs (above the pretraining horizon)."""
    return LAYOUTS[scene].pushes_per_waypoint


def register() -> None:
    for layout in LAYOUTS.values():
        gym_id = SPECS[layout.name].gym_id
        if gym_id not in gym.registry:
            gym.register(
                id=gym_id,
                entry_point="trainer.envs.fetch_obstacles:FetchPushObstaclesEnv",
                kwargs={"layout": layout.name},
            )
