"""Fetch Reach and Fetch Push (gymnasium-robotics, MuJoCo) with flat, named observations.

Both wrap the v4 envs of gymnasium-robotics 1.4.2 (mujoco 3.11.0; later mujoco releases break
their ``set_joint_qpos``). The goal-conditioned dict observation is replaced by one flat vector
whose slices are named features, and the env's own goal and reward are ignored: rewards come
from a compiled task spec (reward-free by default, as skill pretraining needs).

- ``fetch_reach``: the arm's native 4-D action (gripper dx, dy, dz, finger), 50 steps (the
  gymnasium default episode; the gripper moves at most 5 cm per step, so 50 steps reach anywhere
  in the workspace box). Commands that would take the gripper out of the workspace box are
  clipped (a safety box). The discriminator sees the gripper position ``grip``.
- ``fetch_push``: Fetch Push with 4 scripted push primitives (the paper's discretisation). The
  2-D action picks one: the axis of its larger component and that component's sign (+x, -x, +y,
  -y). One env step = one push: the gripper (fingers blocked closed, as in FetchPush) lifts,
  moves over a point 10 cm before the block, descends to block height and pushes through to
  10 cm past it; both points are clipped to x in [1.1, 1.5], y in [0.4, 1.0]. A skill episode is
  10 pushes. The block starts at a fixed spot (the table centre of that region), not at
  FetchPush's random one, so a skill's outcome depends on the skill only. The discriminator sees
  the block's table position ``block_xy``.

Each low-level step of the arm is a real MuJoCo step of the wrapped env; nothing is faked.
"""

from __future__ import annotations

import contextlib
import io
import math
from typing import Any

import gymnasium as gym
import numpy as np

from trainer.envs.base import EnvSpec, Feature, ShippedLibrary, TaskReward
from trainer.envs.batched import LockstepEnvs
from trainer.envs.mujoco_state import MujocoStateMixin

REACH_HORIZON = 50
PUSH_HORIZON = 10
# Push primitive geometry (the paper's reference code).
PUSH_X = (1.1, 1.5)
PUSH_Y = (0.4, 1.0)
PUSH_OFFSET = 0.10  # a push starts this far before the block and ends this far past it
PUSH_TRAVEL_HEIGHT = 0.10  # above the block's centre while moving between pushes
BLOCK_START = (1.30, 0.70)
_LOW_STEP = 0.05  # metres per unit action per low-level step (FetchEnv's mocap scale)
_PUSH_SPEED = 0.03  # metres per low-level step while in contact: slow enough not to fling the block
_CONTACT = 0.035  # gripper centre to block centre when touching (block half-size + finger)


def _batched_reach(n: int) -> LockstepEnvs:
    return LockstepEnvs(FETCH_REACH.name, FetchReachEnv, n)


def _batched_push(n: int) -> LockstepEnvs:
    return LockstepEnvs(FETCH_PUSH.name, FetchPushPrimitivesEnv, n)


# Pretraining defaults are sized for a 2-core CPU (docs/benchmarks.md has the wall times). MuJoCo
# steps are dear, so the Fetch envs run fewer copies and more updates per iteration. Local EPIC
# sampling keeps the uniform cube it was measured with (no local_matching entries).
FETCH_REACH = EnvSpec(
    name="fetch_reach",
    gym_id="skillmatch/FetchReach-v0",
    features=(
        # The workspace box EPIC samples in: reachable by the arm, above the table.
        Feature("grip", 0, 3, (0.9, 0.3, 0.42), (1.7, 1.2, 1.1), unit="m"),
        Feature("fingers", 3, 2, (0.0, 0.0), (0.06, 0.06), unit="m"),
        Feature("grip_vel", 5, 3, (-0.05, -0.05, -0.05), (0.05, 0.05, 0.05)),
        Feature("finger_vel", 8, 2, (-0.01, -0.01), (0.01, 0.01)),
    ),
    disc_features=("grip",),
    horizon=REACH_HORIZON,
    action_dim=4,
    skill_steps=REACH_HORIZON,
    step_scale=_LOW_STEP,
    notes="FetchReach-v4, native 4-D action, 50 steps, discriminator on gripper xyz",
    make_batched=_batched_reach,
    batch_limit=LockstepEnvs.max_batch,
    # At these budgets the APT term, and the positive logit on 2 of 3 seeds, drove every Reach
    # skill into one corner of the box; the contrastive logit alone spreads them
    # (docs/decisions.md, "No APT on Fetch; the contrastive logit").
    pretrain_defaults={
        "skill_dim": 8,
        "steps": 160_000,
        "n_envs": 16,
        "batch_size": 256,
        "buffer_size": 160_000,
        "learning_starts": 4_096,
        "expl_decay_steps": 60_000,
        "apt_weight": 0.0,
        "logit_reward": "contrastive",
    },
    # One rollout is MuJoCo: ~1000x dearer than planar's.
    eval_budget={"oracle_skills": 1000, "env_cem_samples": 20, "env_cem_elites": 5},
    shipped_library=ShippedLibrary(dir="fetch-reach-cic", name="fetch-reach-default"),
)

_REACH_LOW = np.array(FETCH_REACH.feature("grip").low)
_REACH_HIGH = np.array(FETCH_REACH.feature("grip").high)

FETCH_PUSH = EnvSpec(
    name="fetch_push",
    gym_id="skillmatch/FetchPushPrimitives-v0",
    features=(
        Feature("block_xy", 0, 2, (PUSH_X[0], PUSH_Y[0]), (PUSH_X[1], PUSH_Y[1]), unit="m"),
        Feature("block_z", 2, 1, (0.35,), (0.5,), unit="m"),
        Feature("grip", 3, 3, (1.0, 0.3, 0.4), (1.6, 1.1, 0.6), unit="m"),
        Feature("block_rel", 6, 3, (-0.3, -0.3, -0.2), (0.3, 0.3, 0.2), unit="m"),
        Feature("block_rot", 9, 3, (-math.pi,) * 3, (math.pi,) * 3, unit="rad"),
        Feature("block_vel", 12, 3, (-0.05,) * 3, (0.05,) * 3),
    ),
    disc_features=("block_xy",),
    horizon=PUSH_HORIZON,
    action_dim=2,
    skill_steps=PUSH_HORIZON,
    step_scale=PUSH_OFFSET + _CONTACT + 0.015,  # one push moves the block ~0.14 m
    notes="FetchPush-v4 with 4 scripted pushes (+-x, +-y), 10 pushes, discriminator on block xy",
    make_batched=_batched_push,
    batch_limit=LockstepEnvs.max_batch,
    pretrain_defaults={
        "skill_dim": 4,
        "steps": 8_000,
        "n_envs": 8,
        "batch_size": 256,
        "buffer_size": 20_000,
        "learning_starts": 1_024,
        "expl_decay_steps": 4_000,
        "updates_per_iter": 8.0,
        "disc_hidden": 16,
        "apt_weight": 0.0,
        "logit_reward": "contrastive",
    },
    # One push is ~20 arm steps; the sweep is halved (documented).
    eval_budget={"oracle_skills": 500, "env_cem_samples": 16, "env_cem_elites": 4},
)


def _make_inner(gym_id: str) -> Any:
    # Its import prints a notice about the Adroit envs (unused here) to stderr: keep logs clean.
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    # The unwrapped env: no TimeLimit (we count steps ourselves) and no passive checker per step.
    return gym.make(gym_id).unwrapped


class _FetchBase(MujocoStateMixin, gym.Env[np.ndarray, np.ndarray]):
    spec_: EnvSpec
    metadata = {"render_modes": []}

    def __init__(self, inner_id: str, task: TaskReward | None, horizon: int) -> None:
        self.inner = self._create_inner(inner_id)
        self.task = task
        self.horizon = horizon
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(self.spec_.obs_dim,), dtype=np.float32
        )
        self._t = 0
        self._obs = np.zeros(self.spec_.obs_dim, dtype=np.float32)

    def _create_inner(self, inner_id: str) -> Any:
        return _make_inner(inner_id)

    @property
    def mj(self) -> tuple[Any, Any]:
        return self.inner.model, self.inner.data

    def _observe(self) -> np.ndarray:
        raise NotImplementedError


class FetchReachEnv(_FetchBase):
    """FetchReach-v4 with a flat observation: grip (3), fingers (2), grip_vel (3), finger_vel (2)."""

    spec_ = FETCH_REACH

    def __init__(self, task: TaskReward | None = None, horizon: int = REACH_HORIZON) -> None:
        super().__init__("FetchReach-v4", task, horizon)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)

    def _observe(self) -> np.ndarray:
        # FetchReach's observation is already [grip_pos, gripper_state, grip_velp, gripper_vel].
        return np.asarray(self.inner._get_obs()["observation"], dtype=np.float32).copy()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.inner.reset(seed=seed)
        self._t = 0
        self._obs = self._observe()
        return self._obs.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        prev = self._obs
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        # A safety box, like planar's walls: the commanded move never leaves the workspace. The
        # arm itself can reach far outside it (even through the table, which Reach does not
        # collide with), and unconfined skills all fly off to the same far corner (measured).
        grip = prev[:3].astype(np.float64)
        a[:3] = np.clip(a[:3], (_REACH_LOW - grip) / _LOW_STEP, (_REACH_HIGH - grip) / _LOW_STEP)
        self.inner.step(a)
        self._obs = self._observe()
        self._t += 1
        return self._obs.copy(), self._reward(prev, self._obs), False, self._t >= self.horizon, {}


def push_direction(action: np.ndarray) -> tuple[int, float]:
    """(axis, sign) of the push an action picks: its larger component's axis and sign."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    axis = 0 if abs(a[0]) >= abs(a[1]) else 1
    return axis, 1.0 if a[axis] >= 0 else -1.0


class FetchPushPrimitivesEnv(_FetchBase):
    """FetchPush-v4 driven by 4 scripted pushes; one step = one push (see the module docstring)."""

    spec_ = FETCH_PUSH
    stall_m: float | None = None  # no obstacles: a push never stalls

    def __init__(self, task: TaskReward | None = None, horizon: int = PUSH_HORIZON) -> None:
        super().__init__("FetchPush-v4", task, horizon)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.low_level_steps = 0  # MuJoCo env steps taken, for reporting costs

    def _observe(self) -> np.ndarray:
        o = self.inner._get_obs()["observation"]
        # FetchPush: grip 0:3, object 3:6, rel 6:9, gripper_state 9:11, rot 11:14, velp 14:17.
        flat = np.concatenate([o[3:5], o[5:6], o[0:3], o[6:9], o[11:14], o[14:17]])
        return flat.astype(np.float32)

    def _start_block(self) -> tuple[float, float]:
        return BLOCK_START

    def _site(self, name: str) -> np.ndarray:
        inner = self.inner
        return np.array(inner._utils.get_site_xpos(inner.model, inner.data, name), dtype=np.float64)

    def _grip(self) -> np.ndarray:
        return self._site("robot0:grip")

    def _block(self) -> np.ndarray:
        return self._site("object0")

    def _move_to(
        self,
        target: np.ndarray,
        speed: float,
        max_steps: int,
        tol: float = 0.01,
        stall: bool = True,
    ) -> None:
        """Drive the gripper towards target with a capped proportional controller; with
        ``stall_m`` set (envs with obstacles) and ``stall``, stop once a step moves it less
        than that, and back off."""
        grip = self._grip()
        for _ in range(max_steps):
            err = target - grip
            if float(np.abs(err).max()) < tol:
                return
            step = np.clip(err, -speed, speed) / _LOW_STEP
            self.inner.step(np.concatenate([np.clip(step, -1.0, 1.0), [-1.0]]))
            self.low_level_steps += 1
            before, grip = grip, self._grip()
            if stall and self.stall_m is not None and np.linalg.norm(grip - before) < self.stall_m:
                # Blocked (by a wall): pressing on, or lifting with the block squeezed between
                # the fingers, would carry it over the wall. Back off first (never stalling:
                # a back-off that meets a wall too just ends).
                away = -err / max(float(np.linalg.norm(err)), 1e-9)
                self._move_to(grip + 0.03 * away, _LOW_STEP, 3, stall=False)
                return

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        inner = self.inner
        inner.reset(seed=seed)
        qpos = inner._utils.get_joint_qpos(inner.model, inner.data, "object0:joint").copy()
        qpos[:2] = self._start_block()
        inner._utils.set_joint_qpos(inner.model, inner.data, "object0:joint", qpos)
        inner._mujoco.mj_forward(inner.model, inner.data)
        self._t = 0
        self._obs = self._observe()
        return self._obs.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        prev = self._obs
        axis, sign = push_direction(action)
        block = self._block()
        d = np.zeros(2)
        d[axis] = sign
        lo, hi = np.array([PUSH_X[0], PUSH_Y[0]]), np.array([PUSH_X[1], PUSH_Y[1]])
        # The block ends about _CONTACT ahead of the gripper: stop early enough that its centre
        # stays inside the push region (and on the table). The start point may lie outside it.
        start = block[:2] - PUSH_OFFSET * d
        end = np.clip(block[:2] + PUSH_OFFSET * d, lo + _CONTACT, hi - _CONTACT)
        end[1 - axis] = block[1 - axis]
        if (end[axis] - block[axis]) * sign <= 0:  # already at the edge: nothing to push
            end = block[:2].copy() - _CONTACT * d
        z_push, z_travel = block[2], block[2] + PUSH_TRAVEL_HEIGHT
        grip = self._grip()
        self._move_to(np.array([grip[0], grip[1], z_travel]), _LOW_STEP, 6)
        self._move_to(np.array([start[0], start[1], z_travel]), _LOW_STEP, 12)
        self._move_to(np.array([start[0], start[1], z_push]), _LOW_STEP, 6)
        self._move_to(np.array([end[0], end[1], z_push]), _PUSH_SPEED, 12)
        grip = self._grip()
        self._move_to(np.array([grip[0], grip[1], z_travel]), _LOW_STEP, 6)  # lets the block settle
        self._obs = self._observe()
        self._t += 1
        return self._obs.copy(), self._reward(prev, self._obs), False, self._t >= self.horizon, {}


def register() -> None:
    for spec, entry in ((FETCH_REACH, "FetchReachEnv"), (FETCH_PUSH, "FetchPushPrimitivesEnv")):
        if spec.gym_id not in gym.registry:
            gym.register(id=spec.gym_id, entry_point=f"trainer.envs.fetch:{entry}")
