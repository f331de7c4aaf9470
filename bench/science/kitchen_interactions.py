"""Task-free diagnostic of a Kitchen library: of 200 random skills, how many move each object.

    python -m bench.science.kitchen_interactions runs/kitchen/obj-s0 [...]

One JSON line per library: per object, the skills whose rollout moves it by more than a
threshold (kettle 5 cm, slide 2 cm, hinge 0.1 rad, light switch and microwave 0.1) at any point
of the 100 steps, and the largest movement; and the spread of the hand's final position. It
reads no task, so design choices may be made on it (docs/decisions.md, "Franka Kitchen").
"""

from __future__ import annotations

import argparse
import json

import torch

from trainer.agents.rollout import rollout_skills
from trainer.library.format import load_library

THRESHOLDS = {"kettle": 0.05, "slide": 0.02, "hinge": 0.1, "light": 0.1, "microwave": 0.1}


def interactions(path: str, n_skills: int = 200) -> dict:
    lib = load_library(path)
    z = torch.rand(n_skills, lib.skill_dim, generator=torch.Generator().manual_seed(7))
    states = rollout_skills(lib.actor, lib.env, z)
    span = states.max(dim=1).values - states.min(dim=1).values
    out: dict = {"library": path, "skills": n_skills}
    for name, threshold in THRESHOLDS.items():
        f = lib.env.feature(name)
        moved = span[:, f.start : f.stop].norm(dim=1)
        out[name] = {
            "skills_moving": int((moved > threshold).sum()),
            "max": round(float(moved.max()), 3),
        }
    ee = lib.env.feature("ee")
    out["ee_final_std"] = [round(float(x), 3) for x in states[:, -1, ee.start : ee.stop].std(0)]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("libraries", nargs="+")
    ap.add_argument("--skills", type=int, default=200)
    args = ap.parse_args()
    for path in args.libraries:
        print(json.dumps(interactions(path, args.skills)), flush=True)


if __name__ == "__main__":
    main()
