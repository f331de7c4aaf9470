"""Draw one selected Kitchen skill's real trajectory: docs/images/kitchen-<task>.png.

    .venv/bin/python scripts/draw_kitchen.py LIBRARY [--task kettle] [--metric imagined] [OUT_DIR]

The skill is the one the library picks for the task zero-shot (CEM, seed 0, the given metric
or the library's default), rolled out once in the real env. Top view (x, y) and side view
(x, z) of the hand's path, the kettle's path, the objects' handles and the kettle's goal; and the
task object's distance to its goal at each step, against the completion radius.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from trainer.envs.kitchen import KITCHEN_TASKS, FrankaKitchenEnv  # noqa: E402

HANDLES = {
    "kettle": "kettle_site",
    "slide": "slide_site",
    "hinge (right)": "hinge_site2",
    "light switch": "light_site",
    "microwave": "microhandle_site",
}


def rollout(library: Path, task_name: str, metric: str | None) -> dict:
    from trainer.agents.rollout import episode_returns, rollout_skills
    from trainer.library.format import load_library
    from trainer.library.sampling import sampling_config
    from trainer.selection.default_metric import resolve_metric
    from trainer.selection.matching import Matching, select_for_task
    from trainer.spec import compile_task, parse_task

    lib = load_library(library)
    task = compile_task(parse_task(KITCHEN_TASKS[task_name]), lib.env.matching_schema)
    matching = Matching.build(lib, sampling_config(lib, None, seed=0))
    metric = resolve_metric(lib.manifest, metric).metric
    sel = select_for_task(matching, task, "cem", seed=0, metric=metric)
    z = torch.tensor([sel.segments[0].skill], dtype=torch.float32)
    states = rollout_skills(lib.actor, lib.env, z)
    ret = episode_returns(states, [task.segments[0].reward], [lib.env.horizon], spec=lib.env)
    env = FrankaKitchenEnv()
    env.reset()
    obs = states[0].numpy()
    ee, kettle = (lib.env.feature(n) for n in ("ee", "kettle"))
    goal = KITCHEN_TASKS[task_name]["goal"]
    f = lib.env.feature(goal["feature"])
    to_goal = np.linalg.norm(obs[:, f.start : f.stop] - np.array(goal["target"]), axis=1)
    return {
        "ee": obs[:, ee.start : ee.stop],
        "kettle": obs[:, kettle.start : kettle.stop],
        "handles": {k: env.data.site(s).xpos.copy() for k, s in HANDLES.items()},
        "skill": sel.segments[0].skill,
        "metric": metric,
        "to_goal": to_goal,
        "feature": goal["feature"],
        "tolerance": goal["tolerance"],
        "return": float(ret[0]),
    }


def draw(run: dict, task_name: str, out: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    for ax, (i, j, view) in zip(axes[:2], [(0, 1, "top view"), (0, 2, "side view")], strict=True):
        ax.plot(run["ee"][:, i], run["ee"][:, j], color="tab:blue", lw=1.6, label="hand")
        ax.plot(run["ee"][-1, i], run["ee"][-1, j], "o", color="tab:blue")
        ax.plot(
            run["kettle"][:, i], run["kettle"][:, j], color="tab:orange", lw=2.2, label="kettle"
        )
        for name, p in run["handles"].items():
            ax.plot(p[i], p[j], "s", color="gray")
            ax.annotate(name, (p[i], p[j]), fontsize=7, xytext=(3, 3), textcoords="offset points")
        if task_name == "kettle":
            goal = KITCHEN_TASKS["kettle"]["goal"]["target"]
            ax.plot(goal[i], goal[j], "*", color="tab:red", ms=14, label="kettle goal")
        ax.plot(run["ee"][0, i], run["ee"][0, j], "X", color="black", ms=10, label="start")
        ax.set_xlabel("x (m)")
        ax.set_ylabel(("y", "y", "z")[j] + " (m)")
        ax.set_title(view, fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(fontsize=7, loc="lower right")
    ax = axes[2]
    ax.plot(run["to_goal"], color="tab:green", lw=1.8)
    ax.axhline(run["tolerance"], color="tab:red", ls="--", lw=1, label="done below this")
    ax.set_xlabel("step")
    ax.set_ylabel(f"distance of {run['feature']} to its goal")
    ax.set_title("the task's object", fontsize=9)
    ax.legend(fontsize=7)
    skill = ", ".join(f"{v:.2f}" for v in run["skill"])
    fig.suptitle(
        f"Franka Kitchen, task {task_name}: the {run['metric']} pick z=({skill}), rolled out once"
        f" (return {run['return']:.0f} of 100 steps)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("library", type=Path)
    ap.add_argument("out_dir", type=Path, nargs="?", default=Path("docs/images"))
    ap.add_argument("--task", default="kettle", choices=sorted(KITCHEN_TASKS))
    ap.add_argument("--metric", default=None)
    args = ap.parse_args()
    run = rollout(args.library, args.task, args.metric)
    out = args.out_dir / f"kitchen-{args.task.replace('_', '-')}.png"
    draw(run, args.task, out)
    print(out, f"return {run['return']:.0f}", "skill", run["skill"])


if __name__ == "__main__":
    main()
