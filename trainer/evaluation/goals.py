"""The held-out protocol of zero-shot evaluation: its goal sets, per env family a dev set and a
held-out evaluation set, disjoint.

- **Dev** sets are for developing: the only goals design choices may be made on (pair mode,
  sampling, the metric a library recommends, the Kitchen metric variants). Tune on these.
- **Held-out evaluation** sets give the reported figures (the acceptance tables of
  docs/benchmarks.md). They were fixed before any library of their family was trained and are
  never tuned on: no design, no hyperparameter, no "best method" is picked after looking at
  them.

The values are the ones the benches (``bench.science.*``) have always evaluated on, copied,
never regenerated: a change here changes every reported figure, and tests/trainer/test_goals.py
pins each set's hash to the values the benches held before they moved here (a9cc708). A goal is
a point of one feature of the env's observation (planar ``pos``, Fetch Reach ``grip``, Fetch
Push ``block_xy``); Kitchen's are task specs over its object features. The same test keeps
every goal inside its env's declared feature box and the two sets of a family apart.

The long-horizon Fetch tasks (``trainer.evaluation.seq_tasks.TASKS``, the paper's Table 3) are
evaluation tasks defined with their scenes; they have no dev set.
"""

from __future__ import annotations

from typing import Any

from trainer.envs.kitchen import COMPLETION_RADIUS, KITCHEN_TASKS

Goal = tuple[float, ...]

# --- planar (env ``planar``, feature ``pos``; the arena is [-128, 128]^2) ----------------------

# Held-out evaluation: the 4 corners and the 4 edge midpoints at ±100.
PLANAR_HELD_OUT_GOALS: tuple[Goal, ...] = (
    (100, 100),
    (100, -100),
    (-100, 100),
    (-100, -100),
    (100, 0),
    (-100, 0),
    (0, 100),
    (0, -100),
)
# Dev: the goals the discriminator pairs, EPIC sampling and metrics were chosen on.
PLANAR_DEV_GOALS: tuple[Goal, ...] = (
    (60, 25),
    (-75, 45),
    (25, -85),
    (-45, -55),
    (115, -35),
    (-115, 75),
    (85, 115),
    (-20, 120),
)
# Dev: waypoint tasks over the dev goals (bench.science.planar_waypoints), each visiting 2-3
# of them in order.
PLANAR_DEV_WAYPOINT_TASKS: tuple[tuple[Goal, ...], ...] = (
    ((60, 25), (-45, -55), (85, 115)),
    ((-75, 45), (25, -85)),
    ((115, -35), (-20, 120), (-115, 75)),
)

# --- Fetch Reach (env ``fetch_reach``, feature ``grip``: the gripper's xyz, metres) -----------

# The paper's 4 reference goals as the paper gives them; (0, 0, 0.5) lies outside the workspace
# box (what the arm reaches above the table), so the held-out set has them clipped to it.
FETCH_REACH_PAPER_GOALS: tuple[Goal, ...] = (
    (1.0, 1.2, 1.0),
    (0.0, 0.0, 0.5),
    (1.5, 0.3, 0.45),
    (1.0, 1.0, 0.5),
)
# Held-out evaluation: the paper's 4 clipped to the ``grip`` box (to 3 decimals), then 4 of
# ours inside it.
FETCH_REACH_HELD_OUT_GOALS: tuple[Goal, ...] = (
    (1.0, 1.2, 1.0),
    (0.9, 0.3, 0.5),
    (1.5, 0.3, 0.45),
    (1.0, 1.0, 0.5),
    (1.2, 0.6, 0.6),
    (1.5, 0.9, 0.8),
    (1.1, 1.0, 0.45),
    (1.6, 0.5, 0.7),
)
# Dev: fixed before the format-2 libraries were trained, inside the same box, none equal to an
# evaluation goal.
FETCH_REACH_DEV_GOALS: tuple[Goal, ...] = (
    (1.3, 0.75, 0.55),
    (1.05, 0.45, 0.8),
    (1.55, 1.05, 0.6),
    (1.25, 0.95, 0.95),
)

# --- Fetch Push (env ``fetch_push``, feature ``block_xy``: the block on the table, metres) -----

# Held-out evaluation: 4 block goals on the table.
FETCH_PUSH_HELD_OUT_GOALS: tuple[Goal, ...] = ((1.2, 0.55), (1.4, 0.55), (1.2, 0.9), (1.42, 0.88))
# Dev: as Fetch Reach's, fixed before the format-2 libraries were trained, inside the same box.
FETCH_PUSH_DEV_GOALS: tuple[Goal, ...] = ((1.3, 0.7), (1.25, 0.8), (1.38, 0.65), (1.32, 0.95))

# --- Franka Kitchen (env ``franka_kitchen``: task specs over its object features) ------------


def _sparse(feature: str, target: list[float], tolerance: float) -> dict[str, Any]:
    return {
        "goal": {"feature": feature, "target": target, "shape": "sparse", "tolerance": tolerance}
    }


# Held-out evaluation: the paper's four tasks, FrankaKitchen's own sparse completion rewards
# (defined with the env, ``trainer.envs.kitchen.KITCHEN_TASKS``; the same dict).
KITCHEN_HELD_OUT_TASKS: dict[str, dict[str, Any]] = KITCHEN_TASKS
# Dev: other targets over the same features, fixed before any Kitchen library was trained;
# none is an evaluation task.
KITCHEN_DEV_TASKS: dict[str, dict[str, Any]] = {
    "kettle_right": _sparse("kettle", [0.0, 0.35, 1.62], 0.15),
    "slide_half": _sparse("slide", [0.2], 0.1),
    "hinge_left": _sparse("hinge", [-1.2, 0.0], COMPLETION_RADIUS),
    "light_half": _sparse("light", [-0.35, -0.05], 0.15),
}
