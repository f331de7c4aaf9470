"""Long-horizon waypoint tasks on the Fetch robots, and the harness of the paper's Table 3
(issue 19): which skill sequence each method picks, and what it returns in the real env.

Tasks (fixed before any result was seen; nothing was chosen on them):
- **Reach Seq** on ``fetch_reach``, 25 steps per waypoint. Easy: (1.15, 0.55, 0.55) then
  (1.45, 0.95, 0.75). Hard: a third waypoint, (1.05, 1.05, 0.5), at the same 25 steps: a
  longer chain rather than a tighter clock. A skill moves the gripper at most 1.25 m in 25
  steps, so every segment is feasible and the difficulty is in chaining.
- **Barrier** and **Tunnel** Easy / Hard on ``fetch_push`` libraries, run in
  ``trainer.envs.fetch_obstacles``'s envs (walls at task time only), 30 pushes per waypoint.

Methods, each returning one skill per segment:
- ``irm_seq`` (the paper's IRM Seq with EPIC, CEM): every segment matched offline, no env
  samples (``select_for_task``, variant ``offline``); ``irm_seq_random`` and ``irm_seq_gd``
  the same with random search and gradient descent.
- ``irm_seq_rollout`` (the paper's IRM Seq scheme): the first segment matched offline; each
  later one on the latter half of the states of the segment before it, the chosen skills
  replayed in the task env (env samples, counted).
- ``imagined`` and ``epic+imagined`` (the imagined re-ranking of EPIC's shortlist): the model
  metrics, chaining the segments through the model from the
  task's start state (no env samples; the model has never seen a wall).
- ``env_seq`` (the paper's Env Seq): per segment, N = 10 / n_segments random skills rolled out
  in the task env from the current state (MuJoCo state restored exactly), the best committed.
- ``hrl`` (the paper's HRL): a TD3 manager over the skill space acting once per segment
  (``trainer.evaluation.hrl``), randomly initialised, trained for ``hrl_episodes`` episodes of the task
  in the real env (its env steps are reported), scored by its greedy sequence.
- ``random``: one random skill per segment (the mean over many sequences is the floor).
- The oracle, for normalisation: ``env_seq`` with ``oracle_per_segment`` candidates per
  segment, a dense greedy search in the real env.

Scores: 100 (R - R_random) / (R_oracle - R_random), R the summed task reward of the sequence.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from trainer.envs import FETCH_PUSH, FETCH_REACH
from trainer.envs.fetch import FetchPushPrimitivesEnv, FetchReachEnv, _FetchBase
from trainer.envs.fetch_obstacles import LAYOUTS, FetchPushObstaclesEnv, scene_start
from trainer.library.format import SkillLibrary
from trainer.selection.matching import Matching, sampling_config, select_for_task
from trainer.spec import CompiledTask, compile_task

REACH_STEPS = 25
REACH_WAYPOINTS = ((1.15, 0.55, 0.55), (1.45, 0.95, 0.75), (1.05, 1.05, 0.5))
ENV_SEQ_BUDGET = 10  # skills rolled out per task by Env Seq, split over the segments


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


# The selections from the library alone: (search, metric, sequencing variant).
ZERO_SHOT = {
    "irm_seq": ("cem", "epic", "offline"),
    "irm_seq_random": ("random", "epic", "offline"),
    "irm_seq_gd": ("gd", "epic", "offline"),
    "irm_seq_rollout": ("cem", "epic", "rollout"),
    "imagined": ("cem", "imagined", "offline"),
    "epic+imagined": ("cem", "epic+imagined", "offline"),
}
SEQUENCE_METHODS = (*ZERO_SHOT, "env_seq", "hrl", "random")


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


def evaluate_sequence_task(
    lib: SkillLibrary,
    task: SeqTask,
    seeds: int = 3,
    random_sequences: int = 20,
    oracle_per_segment: int = 20,
    methods: tuple[str, ...] = SEQUENCE_METHODS,
    hrl_episodes: int = 40,
    floor: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """Every method's return on ``task`` (mean over ``seeds`` selection seeds), env steps
    per selection, and the normalised scores. ``floor``: (R_random, R_oracle) of an earlier
    run of the same task and library (both are deterministic), not measured again."""
    runner = Runner(task, lib)
    gen = torch.Generator().manual_seed(0)
    n_seg = task.segments
    t0 = time.perf_counter()

    def uniform(g: torch.Generator) -> list[list[float]]:
        return runner.random_skills(n_seg, g)

    if floor is None:
        r_random = float(np.mean([runner.returns(uniform(gen)) for _ in range(random_sequences)]))
        oracle_seq = runner.greedy(oracle_per_segment, torch.Generator().manual_seed(1))
        r_oracle = runner.returns(oracle_seq)
    else:
        r_random, r_oracle = floor
    out: dict[str, Any] = {
        "task": task.name,
        "segments": n_seg,
        "random_return": r_random,
        "oracle_return": r_oracle,
        "oracle_env_steps": oracle_per_segment * runner.task_steps if floor is None else None,
        "methods": {},
    }
    start = start_obs(runner)
    for method in methods:
        rets, steps = [], 0
        for seed in range(seeds):
            before = runner.env_steps
            if method in ZERO_SHOT:
                search, metric, variant = ZERO_SHOT[method]
                matching = Matching.build(lib, sampling_config(lib, None, seed=seed))
                sel = select_for_task(
                    matching,
                    runner.compiled,
                    search,
                    seed=seed,
                    metric=metric,
                    variant=variant,
                    start=start,
                    rollout=runner.last_segment_states,
                )
                skills = [list(map(float, r.skill)) for r in sel.segments]
                picked = runner.env_steps - before
            elif method == "env_seq":
                per = max(1, ENV_SEQ_BUDGET // n_seg)
                skills = runner.greedy(per, torch.Generator().manual_seed(100 + seed))
                picked = runner.env_steps - before
            elif method == "hrl":
                from trainer.evaluation.hrl import ManagerConfig, train_manager

                budget = hrl_episodes * runner.task_steps
                skills, _ = train_manager(runner, ManagerConfig(env_steps=budget, seed=seed))
                picked = runner.env_steps - before
            elif method == "random":
                skills = uniform(torch.Generator().manual_seed(200 + seed))
                picked = 0
            else:
                raise ValueError(f"unknown method {method!r}")
            rets.append(runner.returns(skills))
            steps = picked
        mean = float(np.mean(rets))
        span = r_oracle - r_random
        out["methods"][method] = {
            "return_mean": mean,
            "return_se": float(np.std(rets, ddof=1) / np.sqrt(len(rets))) if len(rets) > 1 else 0.0,
            "normalized": 100.0 * (mean - r_random) / span if span > 1e-9 else float("nan"),
            "env_steps": steps,
        }
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    return out
