"""The long-horizon waypoint tasks on the Fetch robots, and how a skill sequence runs in them.

Tasks (fixed before any result was seen; nothing was chosen on them):
- **Reach Seq** on ``fetch_reach``, 25 steps per waypoint. Easy: (1.15, 0.55, 0.55) then
  (1.45, 0.95, 0.75). Hard: a third waypoint, (1.05, 1.05, 0.5), at the same 25 steps: a
  longer chain rather than a tighter clock. A skill moves the gripper at most 1.25 m in 25
  steps, so every segment is feasible and the difficulty is in chaining.
- **Barrier** and **Tunnel** Easy / Hard on ``fetch_push`` libraries, run in
  ``trainer.envs.fetch_obstacles``'s envs (walls at task time only), 30 pushes per waypoint.

``Runner`` rolls sequences out in a task's env (from its start or a saved MuJoCo state); the
harness (``trainer.evaluation.long_horizon``) and HRL's manager (``trainer.evaluation.hrl``)
both drive it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from trainer.envs import FETCH_PUSH, FETCH_REACH
from trainer.envs.fetch import FetchPushPrimitivesEnv, FetchReachEnv, _FetchBase
from trainer.envs.fetch_obstacles import LAYOUTS, FetchPushObstaclesEnv, scene_start
from trainer.library.format import SkillLibrary
from trainer.spec import CompiledTask, compile_task

REACH_STEPS = 25
REACH_WAYPOINTS = ((1.15, 0.55, 0.55), (1.45, 0.95, 0.75), (1.05, 1.05, 0.5))


@dataclass(frozen=True)
class SeqTask:
    name: str
    env: str  # the library's env
    spec: dict[str, Any]
    make_env: Callable[[], _FetchBase]

    @property
    def segments(self) -> int:
        return len(self.spec["waypoints"])


def _reach(level: str) -> SeqTask:
    points = REACH_WAYPOINTS[: 2 if level == "easy" else 3]
    spec = {
        "waypoints": [
            {"goal": {"feature": "grip", "target": list(p)}, "steps": REACH_STEPS} for p in points
        ]
    }
    return SeqTask(f"reach_seq_{level}", FETCH_REACH.name, spec, FetchReachEnv)


def _obstacle(layout: str, level: str) -> SeqTask:
    return SeqTask(
        f"{layout}_{level}",
        FETCH_PUSH.name,
        LAYOUTS[layout].task(level),
        lambda: FetchPushObstaclesEnv(layout),
    )


def task_env_factory(env: str, scene: str | None) -> Callable[[], _FetchBase]:
    """The env a sequence task of a library of ``env`` runs in: the scene's, or the library's
    own; ValueError when sequences cannot be evaluated there (Env Seq and the oracle restore
    MuJoCo states: the Fetch envs only)."""
    if scene is not None:
        scene_start(env, scene)  # ValueError for a scene of another env
        return lambda: FetchPushObstaclesEnv(scene)
    own = {FETCH_REACH.name: FetchReachEnv, FETCH_PUSH.name: FetchPushPrimitivesEnv}
    if env not in own:
        raise ValueError(
            f"waypoint tasks are evaluated on the Fetch envs ({', '.join(own)}), not on {env}"
        )
    return own[env]


TASKS = {
    t.name: t
    for t in (
        _reach("easy"),
        _reach("hard"),
        *(_obstacle(name, level) for name in LAYOUTS for level in ("easy", "hard")),
    )
}


@dataclass
class Runner:
    """Rolls skill sequences out in one task env, from its start or a saved state."""

    task: SeqTask
    lib: SkillLibrary
    compiled: CompiledTask = field(init=False)
    env: _FetchBase = field(init=False)
    env_steps: int = 0

    def __post_init__(self) -> None:
        self.compiled = compile_task(self.task.spec, self.lib.env.matching_schema)
        self.env = self.task.make_env()
        self.obs_dim = self.lib.env.obs_dim  # the library's policy sees its own env's part
        self.task_steps = sum(int(s.steps or self.lib.env.horizon) for s in self.compiled.segments)

    def start(self) -> tuple[Any, np.ndarray]:
        obs, _ = self.env.reset(seed=0)
        return self.env.get_state(), obs

    def segment(self, saved: Any, k: int, skill: list[float]) -> tuple[float, Any]:
        """Run segment k's skill from ``saved``: its reward sum and the state it ends in."""
        total, end, _ = self._segment(saved, k, skill)
        return total, end

    def _segment(self, saved: Any, k: int, skill: list[float]) -> tuple[float, Any, np.ndarray]:
        """``segment``, and its states as the library's env sees them (after each step)."""
        obs = self.env.set_state(saved)
        z = torch.tensor([skill], dtype=torch.float32)
        seg = self.compiled.segments[k]
        states = [obs[: self.obs_dim]]
        with torch.no_grad():
            for _ in range(int(seg.steps or self.lib.env.horizon)):
                x = torch.as_tensor(states[-1][None])
                obs, *_ = self.env.step(self.lib.actor(x, z)[0].numpy())
                states.append(obs[: self.obs_dim].copy())
        self.env_steps += len(states) - 1
        visited = torch.as_tensor(np.stack(states))
        s = self.lib.env.disc_state(visited)
        total = float(seg.reward(s[:-1], s[1:]).sum())  # one batched call over the segment
        return total, self.env.get_state(), visited[1:].numpy()

    def last_segment_states(self, skills: list[list[float]], steps: list[int]) -> torch.Tensor:
        """The chosen skills replayed from the start in the task env: the last segment's
        states, as the library's env sees them (the rollout variant's Pearson states).
        ``steps`` are the task's own segment lengths."""
        saved, _ = self.start()
        states = np.zeros((0, self.obs_dim))
        for k, skill in enumerate(skills):
            _, saved, states = self._segment(saved, k, skill)
        return torch.as_tensor(states, dtype=torch.float32)

    def random_skills(self, n: int, gen: torch.Generator) -> list[list[float]]:
        """``n`` skills uniform over the library's support."""
        low, high = (torch.as_tensor(b, dtype=torch.float32) for b in self.lib.support)
        zs = low + (high - low) * torch.rand(n, self.lib.skill_dim, generator=gen)
        return [[float(x) for x in z] for z in zs]

    def returns(self, skills: list[list[float]]) -> float:
        saved, _ = self.start()
        total = 0.0
        for k, z in enumerate(skills):
            r, saved = self.segment(saved, k, z)
            total += r
        return total

    def greedy(self, per_segment: int, gen: torch.Generator) -> list[list[float]]:
        """Env Seq: per segment, ``per_segment`` random skills from the current state, the
        best committed (its end state saved, not rolled out again)."""
        saved, _ = self.start()
        chosen = []
        for k in range(len(self.compiled.segments)):
            zs = self.random_skills(per_segment, gen)
            tried = [self.segment(saved, k, z) for z in zs]
            best = int(np.argmax([r for r, _ in tried]))
            chosen.append(zs[best])
            saved = tried[best][1]
        return chosen


def start_obs(runner: Runner) -> torch.Tensor:
    """The task's start observation as the library's env sees it (for the model metrics)."""
    _, obs = runner.start()
    return torch.as_tensor(obs[None, : runner.obs_dim], dtype=torch.float32)
