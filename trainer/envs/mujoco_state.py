"""What the MuJoCo adapters share: saving and restoring the exact simulation state (Env Seq and
the oracle roll candidates out from the current state) and the compiled task's reward."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from trainer.envs.base import EnvSpec, TaskReward

SavedState = tuple[np.ndarray, int, np.ndarray]


class MujocoStateMixin:
    """For a gymnasium env over one MuJoCo ``model`` / ``data`` pair that counts its steps in
    ``_t``, keeps its last observation in ``_obs`` and scores transitions with ``task``."""

    spec_: EnvSpec
    task: TaskReward | None
    _t: int
    _obs: np.ndarray

    @property
    def mj(self) -> tuple[Any, Any]:
        """(model, data) of the simulation."""
        raise NotImplementedError

    def _controller_state(self) -> np.ndarray:
        """Controller memory outside MuJoCo's state (none by default)."""
        return np.empty(0)

    def _restore_controller(self, saved: np.ndarray) -> None:
        """Restore what ``_controller_state`` returned."""

    def get_state(self) -> SavedState:
        """Everything a later ``set_state`` needs to continue from here exactly: MuJoCo's
        integration state (positions, velocities, controls, mocap targets, time...) and the
        controller's memory, the step count and the last observation."""
        import mujoco  # here, not at the top: a process without MuJoCo envs never loads it

        model, data = self.mj
        what = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(model, what))
        mujoco.mj_getState(model, data, state, what)
        return np.concatenate([state, self._controller_state()]), self._t, self._obs.copy()

    def set_state(self, saved: SavedState) -> np.ndarray:
        import mujoco

        model, data = self.mj
        state, self._t, obs = saved
        what = mujoco.mjtState.mjSTATE_INTEGRATION
        size = mujoco.mj_stateSize(model, what)
        mujoco.mj_setState(model, data, state[:size], what)
        self._restore_controller(state[size:])
        mujoco.mj_forward(model, data)
        self._obs = obs.copy()
        return self._obs.copy()

    def _reward(self, prev: np.ndarray, obs: np.ndarray) -> float:
        if self.task is None:
            return 0.0
        s = self.spec_.disc_state(torch.as_tensor(prev)[None])
        s_next = self.spec_.disc_state(torch.as_tensor(obs)[None])
        return float(self.task(s, s_next)[0])
