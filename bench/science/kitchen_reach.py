"""Can the Kitchen env's hand do the paper's tasks at all? Scripted hand paths, no learning.

    python -m bench.science.kitchen_reach                 # the env's step (80 ms)
    python -m bench.science.kitchen_reach --substeps 20   # the first design's 40 ms step

Each path is a list of (point, steps): the hand is steered at the point (full speed, clipped)
for that many steps, gripper closed. Paths were written from the object sites' positions in
the model, not from any library or evaluation. One JSON line: per path, the task it aims at,
the step at which that task is first solved (its FrankaKitchen goal within tolerance; null if
never), the largest movement of the object and where the hand ended. It says what a skill of
``KITCHEN_HORIZON`` steps could reach, and why a library may have no skill for a task
(docs/decisions.md, "Franka Kitchen").
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from trainer.envs.kitchen import (
    EE_STEP,
    FRANKA_KITCHEN,
    KITCHEN_HORIZON,
    KITCHEN_TASKS,
    SUBSTEPS,
    FrankaKitchenEnv,
)
from trainer.spec import compile_task, parse_task

Path = list[tuple[tuple[float, float, float], int]]

# The right hinged door turns about a vertical axis at its right edge (the model's
# right_hinge_cabinet joint anchor, x -0.224, y 0.71); opening swings its handle toward the robot.
HINGE_AXIS = (-0.224, 0.71)


def door_arc(hand: tuple[float, float, float], turn: float, points: int, steps: int) -> Path:
    """Points that carry ``hand`` around the door's axis by ``turn`` radians."""
    ax, ay = HINGE_AXIS
    rx, ry = hand[0] - ax, hand[1] - ay
    return [
        (
            (ax + np.cos(a) * rx - np.sin(a) * ry, ay + np.sin(a) * rx + np.cos(a) * ry, hand[2]),
            steps,
        )
        for a in np.linspace(0.0, turn, points)
    ]


PATHS: dict[str, tuple[str, Path]] = {
    # in front of the light switch at its height, then sweep left across it
    "light_sweep": ("light_switch", [((-0.25, 0.55, 2.26), 50), ((-0.25, 0.66, 2.26), 20),
                                     ((-0.7, 0.66, 2.26), 60)]),
    "light_sweep_low": ("light_switch", [((-0.25, 0.55, 2.22), 50), ((-0.25, 0.64, 2.22), 20),
                                         ((-0.7, 0.64, 2.22), 60)]),
    # to the right door's handle, then pull back and right
    "hinge_pull": ("hinge_cabinet", [((-0.45, 0.45, 2.6), 60), ((-0.53, 0.55, 2.6), 30),
                                     ((-0.53, 0.58, 2.6), 10), ((-0.35, 0.35, 2.6), 60),
                                     ((-0.1, 0.3, 2.6), 60)]),
    # left of the right door's handle, into the gap between handle and door, hook it from
    # behind, then carry it round the door's axis
    "hinge_hook": ("hinge_cabinet", [((-0.62, 0.50, 2.6), 35), ((-0.62, 0.63, 2.6), 8),
                                     ((-0.55, 0.63, 2.6), 6)]
                   + door_arc((-0.55, 0.63, 2.6), 1.8, 15, 3)),
    # behind the door's edge, then sweep it open from inside
    "hinge_sweep": ("hinge_cabinet", [((-0.45, 0.45, 2.6), 60), ((-0.40, 0.62, 2.6), 30),
                                      ((-0.40, 0.70, 2.6), 20), ((-0.15, 0.70, 2.6), 40),
                                      ((0.0, 0.5, 2.6), 40)]),
    # to the slide door's handle, then right
    "slide_push": ("slide_cabinet", [((-0.2, 0.5, 2.6), 50), ((-0.15, 0.6, 2.6), 20),
                                     ((0.3, 0.6, 2.6), 60)]),
}  # fmt: skip


def follow(task: str, path: Path, substeps: int = SUBSTEPS) -> dict:
    """Steer the hand along ``path`` in an env scoring ``task`` by its own spec (sparse: the
    reward is positive exactly while the task is done)."""
    spec = KITCHEN_TASKS[task]
    reward = compile_task(parse_task(spec), FRANKA_KITCHEN.matching_schema).segments[0].reward
    obj, ee = FRANKA_KITCHEN.feature(spec["goal"]["feature"]), FRANKA_KITCHEN.feature("ee")
    env = FrankaKitchenEnv(task=reward, horizon=sum(n for _, n in path), substeps=substeps)
    obs, _ = env.reset(seed=0)
    start = obs[obj.start : obj.stop].copy()
    first, moved, t = None, 0.0, 0
    for point, steps in path:
        for _ in range(steps):
            hand = obs[ee.start : ee.stop]
            action = np.zeros(4)
            action[:3] = np.clip((np.array(point) - hand) / EE_STEP, -1.0, 1.0)
            action[3] = -1.0
            obs, r, *_ = env.step(action)
            t += 1
            moved = max(moved, float(np.linalg.norm(obs[obj.start : obj.stop] - start)))
            if first is None and r > 0:
                first = t
    return {
        "task": task,
        "steps": t,
        "solved_at_step": first,
        "object_moved": round(moved, 3),
        "hand_end": [round(float(x), 3) for x in obs[ee.start : ee.stop]],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--substeps", type=int, default=SUBSTEPS, help="2 ms MuJoCo steps per step")
    args = ap.parse_args()
    out = {name: follow(task, path, args.substeps) for name, (task, path) in PATHS.items()}
    print(
        json.dumps(
            {
                "bench": "kitchen_reach",
                "horizon": KITCHEN_HORIZON,
                "step_ms": 2 * args.substeps,
                "paths": out,
            }
        )
    )


if __name__ == "__main__":
    main()
