"""Franka Kitchen (gymnasium-robotics FrankaKitchen-v1, MuJoCo) with end-effector control and a
flat, named observation.

The model, its objects and its start state are FrankaKitchen-v1's; only the controller and the
observation are ours:

- **Action (4-D)**: an end-effector velocity (dx, dy, dz) in [-1, 1]^3, times ``EE_STEP`` metres
  per env step, plus a gripper command (< 0 closes, > 0 opens). The paper's Kitchen uses
  end-effector translation, rotation and gripper; we hold the hand's start orientation, because
  the four tasks need none and random wrist turns swamp exploration. A damped least-squares IK
  step turns the Cartesian move into joint-position targets for FrankaKitchen's own position
  actuators, with a null-space pull back to the start posture so the arm does not drift into
  its joint limits. Commands that would leave the workspace box ``ee`` are clipped (a safety
  box, as on Fetch Reach). FrankaKitchen's joint-velocity action (9-D) and its observation noise
  are not used: a skill's outcome depends on the skill only.
- **Step**: ``SUBSTEPS`` MuJoCo steps of 2 ms (80 ms, FrankaKitchen's own step). An episode is
  ``KITCHEN_HORIZON`` steps (8 s of simulated time): long enough for a scripted hand to do each
  of the four tasks (bench/science/kitchen_reach.py); the paper's 1,000-step episodes are out of
  reach of this machine's budget (docs/benchmarks.md).
- **Observation**: the features below, read straight from MuJoCo's state.
- **Start**: FrankaKitchen's. Pretraining with ``start_states="uniform"`` asks for a start at a
  random point of the hand's box: the arm is placed there by inverse kinematics without
  simulating (the objects stay where they start), and where it cannot be placed without going
  through something (inside a cabinet, below the counter top) the episode starts as usual.

Each step is a real MuJoCo simulation of the kitchen; nothing is faked.
"""

from __future__ import annotations

import contextlib
import io
from typing import Any

import gymnasium as gym
import numpy as np

from trainer.envs.base import EnvSpec, Feature, TaskReward
from trainer.envs.batched import LockstepEnvs
from trainer.envs.mujoco_state import MujocoStateMixin

KITCHEN_HORIZON = 100
# FrankaKitchen's 80 ms. At 40 ms the light switch and the hinged door were out of a 100-step
# episode's reach (docs/decisions.md, "Franka Kitchen", measured).
SUBSTEPS = 40
# Metres per env step commanded at full action; the damped joints reach about 1.2-2 cm per step
# (docs/decisions.md, "Franka Kitchen").
EE_STEP = 0.03
_DAMPING = 0.05  # damped least squares: bounded joint moves near singular poses
_NULL_GAIN = 0.1  # null-space pull towards the start posture, per step
_ORIENT_GAIN = 0.5
_MAX_LEAD = 3 * EE_STEP  # the commanded point leads the hand by at most this much
FINGER_OPEN = 0.04
# Placing the hand at a given start (reset options "start_obs"): IK iterations, how close it must get,
# and how deep the arm may sink into another body (resting contacts are about 2 mm).
PLACE_ITERATIONS = 60
PLACE_TOLERANCE = 0.05
PLACE_CLEARANCE = 0.003
# FrankaKitchen-v1's goals for the four tasks' objects (its OBS_ELEMENT_GOALS) and its completion
# radius (BONUS_THRESH).
TASK_GOALS = {
    "kettle": (-0.23, 0.75, 1.62),
    "slide": (0.37,),
    "hinge": (0.0, 1.45),
    "light": (-0.69, -0.05),
}
COMPLETION_RADIUS = 0.3


def _completion(feature: str) -> dict[str, Any]:
    target = list(TASK_GOALS[feature])
    return {
        "goal": {
            "feature": feature,
            "target": target,
            "shape": "sparse",
            "tolerance": COMPLETION_RADIUS,
        }
    }


# The paper's four Kitchen tasks as specs: FrankaKitchen's own sparse completion reward (1 per
# step while the object is within 0.3 of its goal), so a return is the steps spent done. The
# kettle's is over its position (FrankaKitchen's adds the quaternion).
KITCHEN_TASKS: dict[str, dict[str, Any]] = {
    "kettle": _completion("kettle"),
    "slide_cabinet": _completion("slide"),
    "hinge_cabinet": _completion("hinge"),
    "light_switch": _completion("light"),
}
# Where each object feature sits in MuJoCo's qpos (FrankaKitchen's OBS_ELEMENT_INDICES).
_QPOS = {
    "kettle": slice(23, 26),
    "kettle_rot": slice(26, 30),
    "slide": slice(19, 20),
    "hinge": slice(20, 22),
    "light": slice(17, 19),
    "microwave": slice(22, 23),
    "bottom_burner": slice(11, 13),
    "top_burner": slice(15, 17),
}
# The end effector's safety box: the front of the counter, from the stove to the slide cabinet,
# from just above the counter top (z 1.6) to the top of the cabinets.
EE_LOW = (-0.9, -0.05, 1.65)
EE_HIGH = (0.4, 0.85, 2.75)


def _batched_kitchen(n: int) -> LockstepEnvs:
    return LockstepEnvs(FRANKA_KITCHEN.name, FrankaKitchenEnv, n)


FRANKA_KITCHEN = EnvSpec(
    name="franka_kitchen",
    gym_id="skillmatch/FrankaKitchen-v0",
    features=(
        Feature("ee", 0, 3, EE_LOW, EE_HIGH, unit="m"),
        Feature("fingers", 3, 2, (0.0, 0.0), (0.04, 0.04), unit="m"),
        Feature("arm", 5, 7, (-2.9,) * 7, (2.9,) * 7, unit="rad"),
        Feature("kettle", 12, 3, (-0.75, 0.0, 1.45), (0.35, 0.95, 2.0), unit="m"),
        Feature("kettle_rot", 15, 4, (-1.0,) * 4, (1.0,) * 4),
        Feature("slide", 19, 1, (0.0,), (0.44,), unit="m"),
        Feature("hinge", 20, 2, (-1.57, 0.0), (0.0, 1.57), unit="rad"),
        Feature("light", 22, 2, (-0.7, -0.05), (0.0, 0.0)),
        Feature("microwave", 24, 1, (-2.094,), (0.0,), unit="rad"),
        Feature("bottom_burner", 25, 2, (-1.57, -0.009), (0.0, 0.0)),
        Feature("top_burner", 27, 2, (-1.57, -0.009), (0.0, 0.0)),
    ),
    # The four tasks' objects, not the hand: a discriminator that sees the hand tells skills
    # apart by where the hand goes, and few of them touch anything (docs/decisions.md,
    # "Franka Kitchen", measured).
    disc_features=("kettle", "slide", "hinge", "light"),
    # Exploration rewards the hand's reach and each task object's motion apart: over the
    # discriminator's input alone, the kettle's large motions drowned the rest and no skill
    # found the switch or the hinge (docs/decisions.md, "Franka Kitchen").
    explore_groups=(("ee",), ("kettle",), ("slide",), ("hinge",), ("light",)),
    horizon=KITCHEN_HORIZON,
    action_dim=4,
    skill_steps=KITCHEN_HORIZON,
    step_scale=EE_STEP,
    notes="FrankaKitchen-v1, end-effector control (4-D), 100 steps of 80 ms",
    make_batched=_batched_kitchen,
    # Pretraining may start the hand anywhere it can be placed (start_states="uniform").
    can_reset_to=True,
    batch_limit=LockstepEnvs.max_batch,
    # The paper's Kitchen setup (skill dim 2, hidden 64, alpha 0.1), sized for a 2-core CPU.
    pretrain_defaults={
        "skill_dim": 2,
        "disc_hidden": 64,
        "apt_weight": 0.1,
        # As on Fetch: the positive logit rewards transitions every skill makes.
        "logit_reward": "contrastive",
        # 200k steps (27-60 min a seed, two side by side, by machine): at 60k no seed's skills
        # turned the switch or opened the hinged door; at 200k two of three seeds cover three
        # objects each (docs/decisions.md, "Franka Kitchen"). The paper spends 2M.
        "steps": 200_000,
        "n_envs": 8,
        "batch_size": 256,
        "buffer_size": 60_000,
        "learning_starts": 2_048,
        "expl_decay_steps": 30_000,
        "updates_per_iter": 2.0,
        # Episodes start with the hand anywhere it can be placed: over 3 seeds, 146-147 of 200
        # skills open the slide in two, against none from the fixed start (docs/decisions.md,
        # "Franka Kitchen", task-free counts).
        "start_states": "uniform",
    },
    # The kettle from above, the two cabinets' doors, and the light switch against the hinge.
    views=(("kettle.x", "kettle.y"), ("slide", "hinge.y"), ("light.x", "hinge.x")),
    # One rollout is 100 kitchen steps (~0.3 s): the env-sample baselines are sized down.
    eval_budget={"oracle_skills": 200, "env_cem_samples": 16, "env_cem_elites": 4},
)

_EE = slice(FRANKA_KITCHEN.feature("ee").start, FRANKA_KITCHEN.feature("ee").stop)
_EE_LOW = np.array(EE_LOW)
_EE_HIGH = np.array(EE_HIGH)


def _make_kitchen_model() -> tuple[Any, np.ndarray]:
    """FrankaKitchen-v1's MuJoCo model and its start qpos."""
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    inner: Any = gym.make("FrankaKitchen-v1").unwrapped
    return inner, np.array(inner.robot_env.init_qpos, dtype=np.float64)


class FrankaKitchenEnv(MujocoStateMixin, gym.Env[np.ndarray, np.ndarray]):
    """FrankaKitchen-v1 under end-effector control (see the module docstring)."""

    spec_ = FRANKA_KITCHEN
    metadata = {"render_modes": []}

    def __init__(
        self,
        task: TaskReward | None = None,
        horizon: int = KITCHEN_HORIZON,
        substeps: int = SUBSTEPS,  # another step length, for bench/science/kitchen_reach.py only
    ) -> None:
        import mujoco  # here: a process without MuJoCo envs (a planar server) never loads it

        self._mujoco = mujoco
        self.inner, self.start_qpos = _make_kitchen_model()
        self.model, self.data = self.inner.model, self.inner.data
        self.task = task
        self.horizon = horizon
        self.substeps = substeps
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(self.spec_.obs_dim,), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._site = self.model.site("end_effector").id
        self._jac_pos = np.zeros((3, self.model.nv))
        self._jac_rot = np.zeros((3, self.model.nv))
        self._ctrl_low = self.model.actuator_ctrlrange[:, 0].copy()
        self._ctrl_high = self.model.actuator_ctrlrange[:, 1].copy()
        self._robot_bodies = {
            i
            for i in range(self.model.nbody)
            if (self.model.body(i).name or "").startswith("panda")
        }
        self._t = 0
        self._home_rot = np.eye(3)
        self._target = np.zeros(3)
        self._obs = np.zeros(self.spec_.obs_dim, dtype=np.float32)

    def _ee(self) -> np.ndarray:
        return np.array(self.data.site_xpos[self._site], dtype=np.float64)

    def _observe(self) -> np.ndarray:
        qpos = self.data.qpos
        robot = {"ee": self._ee(), "fingers": qpos[7:9], "arm": qpos[:7]}
        parts = [
            robot[f.name] if f.name in robot else qpos[_QPOS[f.name]] for f in self.spec_.features
        ]
        return np.concatenate(parts).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """FrankaKitchen's start; ``options={"start_obs": obs}`` starts the hand at that
        observation's ``ee`` instead (the arm placed by inverse kinematics, the objects at their
        start), where the arm reaches it without going through anything, else at the usual
        start (``info["placed"]`` says which; pretraining's ``start_states="uniform"``)."""
        super().reset(seed=seed)
        self._start_pose()
        self._home_rot = self.data.site_xmat[self._site].reshape(3, 3).copy()
        start = (options or {}).get("start_obs")
        placed = start is not None and self._place_hand(np.asarray(start)[_EE])
        self._target = self._ee()
        self._t = 0
        self._obs = self._observe()
        return self._obs.copy(), {"placed": placed}

    def _start_pose(self) -> None:
        self._mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self.start_qpos
        self.data.qvel[:] = 0.0
        self.data.ctrl[:] = self.start_qpos[: self.model.nu]
        self._mujoco.mj_forward(self.model, self.data)

    def _place_hand(self, ee: Any) -> bool:
        """Move the arm kinematically (no simulation, so nothing else moves) until the hand is
        at ``ee`` (clipped to its box); False, with the start pose restored, where it cannot
        get within PLACE_TOLERANCE or the arm would go through something."""
        m, d = self.model, self.data
        goal = np.clip(np.asarray(ee, dtype=np.float64), _EE_LOW, _EE_HIGH)
        for _ in range(PLACE_ITERATIONS):
            move = np.clip(goal - self._ee(), -_MAX_LEAD, _MAX_LEAD)
            d.qpos[:7] = np.clip(self._joint_targets(move), m.jnt_range[:7, 0], m.jnt_range[:7, 1])
            self._mujoco.mj_forward(m, d)
        if np.linalg.norm(goal - self._ee()) > PLACE_TOLERANCE or self._arm_penetrates():
            self._start_pose()
            return False
        d.ctrl[:7] = d.qpos[:7]  # the position actuators hold the new pose
        return True

    def _arm_penetrates(self) -> bool:
        robot = self._robot_bodies
        for c in self.data.contact[: self.data.ncon]:
            bodies = (self.model.geom_bodyid[c.geom1], self.model.geom_bodyid[c.geom2])
            if c.dist < -PLACE_CLEARANCE and (bodies[0] in robot or bodies[1] in robot):
                return True
        return False

    @property
    def mj(self) -> tuple[Any, Any]:
        return self.model, self.data

    def _controller_state(self) -> np.ndarray:
        return self._target.copy()  # the commanded point

    def _restore_controller(self, saved: np.ndarray) -> None:
        self._target = saved.copy()

    def _joint_targets(self, move: np.ndarray) -> np.ndarray:
        """Arm joint targets that move the hand by ``move`` (towards the commanded point) and keep
        its start orientation."""
        m, d = self.model, self.data
        self._mujoco.mj_jacSite(m, d, self._jac_pos, self._jac_rot, self._site)
        jac = np.vstack([self._jac_pos[:, :7], self._jac_rot[:, :7]])
        rot = d.site_xmat[self._site].reshape(3, 3)
        # Axis-angle error from the current to the start orientation (small-angle form).
        orient = 0.5 * sum(np.cross(rot[:, i], self._home_rot[:, i]) for i in range(3))
        err = np.concatenate([move, _ORIENT_GAIN * orient])
        jjt = jac @ jac.T + _DAMPING**2 * np.eye(6)
        pinv = jac.T @ np.linalg.solve(jjt, np.eye(6))
        q = d.qpos[:7]
        null = (np.eye(7) - pinv @ jac) @ (_NULL_GAIN * (self.start_qpos[:7] - q))
        return q + pinv @ err + null

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        prev = self._obs
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        ee = self._ee()
        # The commanded point integrates the actions, so the hand does not sag or lag behind
        # (closed loop); it stays in the box and within a few steps of the hand (no wind-up
        # against an obstacle).
        target = np.clip(self._target + a[:3] * EE_STEP, _EE_LOW, _EE_HIGH)
        self._target = ee + np.clip(target - ee, -_MAX_LEAD, _MAX_LEAD)
        ctrl = np.empty(self.model.nu)
        ctrl[:7] = self._joint_targets(self._target - ee)
        ctrl[7:] = FINGER_OPEN if a[3] > 0 else 0.0
        self.data.ctrl[:] = np.clip(ctrl, self._ctrl_low, self._ctrl_high)
        self._mujoco.mj_step(self.model, self.data, nstep=self.substeps)
        # mj_step leaves positions one integration ahead of the derived quantities (the hand's
        # site): recompute them, so the observation is the state's and a restored state steps
        # exactly as the original.
        self._mujoco.mj_forward(self.model, self.data)
        self._obs = self._observe()
        self._t += 1
        return self._obs.copy(), self._reward(prev, self._obs), False, self._t >= self.horizon, {}


def register() -> None:
    if FRANKA_KITCHEN.gym_id not in gym.registry:
        gym.register(id=FRANKA_KITCHEN.gym_id, entry_point="trainer.envs.kitchen:FrankaKitchenEnv")
