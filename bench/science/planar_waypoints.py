"""Waypoint tasks on planar libraries: IRM CEM (offline, one skill per segment) vs random skills.

    python -m bench.science.planar_waypoints runs/u-s0 runs/u-s1 runs/u-s2 [--sampling JSON]

Each task visits 2-3 of the dev goals (``trainer.evaluation.goals.PLANAR_DEV_WAYPOINT_TASKS``),
100 steps per segment, dense reward -dist(pos, g) of the current segment. The selected skill
sequence is rolled out from the origin; its return is compared with the mean return of 500
random skill sequences. One JSON line per library.
"""

from __future__ import annotations

import argparse
import json
import logging

import torch

from trainer.agents.rollout import episode_returns, rollout_sequence
from trainer.evaluation.goals import PLANAR_DEV_WAYPOINT_TASKS
from trainer.library.format import SkillLibrary, load_library
from trainer.library.sampling import sampling_config
from trainer.selection.matching import Matching, select_for_task
from trainer.spec import CompiledTask, compile_task, parse_task

SEGMENT_STEPS = 100
TASKS = PLANAR_DEV_WAYPOINT_TASKS


def sequence_returns(lib: SkillLibrary, task: CompiledTask, skills: torch.Tensor) -> torch.Tensor:
    """Returns of skill sequences (K, segments, skill_dim) rolled out from the start state."""
    steps = [SEGMENT_STEPS] * skills.shape[1]
    states = rollout_sequence(lib.actor, lib.env, skills, steps)
    return episode_returns(states, [seg.reward for seg in task.segments], steps, lib.env)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("libraries", nargs="+")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--sampling", default=None, help="JSON overrides of the library's sampling")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    overrides = json.loads(args.sampling) if args.sampling else None
    for path in args.libraries:
        lib = load_library(path)
        picked, random_mean = [], []
        for goals in TASKS:
            spec = {
                "waypoints": [
                    {"goal": {"feature": "pos", "target": list(g)}, "steps": SEGMENT_STEPS}
                    for g in goals
                ]
            }
            task = compile_task(parse_task(spec), lib.env.matching_schema)
            for seed in range(args.seeds):
                m = Matching.build(lib, sampling_config(lib, overrides, seed=seed))
                sel = select_for_task(m, task, "cem", seed=seed).to_dict()
                z = torch.tensor([s["skill"] for s in sel["skills"]], dtype=torch.float32)[None]
                picked.append(float(sequence_returns(lib, task, z)[0]))
            gen = torch.Generator().manual_seed(0)
            rand = torch.rand(500, len(goals), lib.skill_dim, generator=gen)
            random_mean.append(float(sequence_returns(lib, task, rand).mean()))
        print(
            json.dumps(
                {
                    "bench": "planar_waypoints",
                    "library": path,
                    "sampling": overrides,
                    "irm_cem_return_mean": round(sum(picked) / len(picked), 1),
                    "random_return_mean": round(sum(random_mean) / len(random_mean), 1),
                    "tasks": len(TASKS),
                    "seeds": args.seeds,
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
