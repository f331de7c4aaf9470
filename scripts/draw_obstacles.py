"""Draw the obstacle layouts (top view of the table): docs/images/fetch-{barrier,tunnel}.png.

    .venv/bin/python scripts/draw_obstacles.py [--library PUSH_LIBRARY] [OUT_DIR]

The push region, the walls, the block's start and the task's waypoints (Easy's in bold). With
a fetch_push library: the block's real path under the sequence the library's imagined metric
picks for the Hard task (CEM, seed 0), one colour per segment.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from trainer.envs.fetch import PUSH_X, PUSH_Y  # noqa: E402
from trainer.envs.fetch_obstacles import BLOCK_HALF, LAYOUTS, Layout  # noqa: E402


def picked_path(layout: Layout, library: Path) -> list[np.ndarray]:
    """Block xy per push of each segment of the imagined metric's pick for the Hard task."""
    from trainer.evaluation.seq_tasks import TASKS, Runner, start_obs
    from trainer.library.format import load_library
    from trainer.library.sampling import sampling_config
    from trainer.selection.matching import Matching, select_for_task

    lib = load_library(library)
    runner = Runner(TASKS[f"{layout.name}_hard"], lib)
    matching = Matching.build(lib, sampling_config(lib, None, seed=0))
    sel = select_for_task(
        matching, runner.compiled, "cem", seed=0, metric="imagined", start=start_obs(runner)
    )
    obs = runner.env.set_state(runner.start()[0])
    paths = []
    for k, seg in enumerate(sel.segments):
        z = torch.tensor([seg.skill], dtype=torch.float32)
        pts = [obs[:2].copy()]
        for _ in range(int(runner.compiled.segments[k].steps or 0)):
            with torch.no_grad():
                a = lib.actor(torch.as_tensor(obs[None, : runner.obs_dim]), z)[0].numpy()
            obs, *_ = runner.env.step(a)
            pts.append(obs[:2].copy())
        paths.append(np.array(pts))
    return paths


def draw(layout: Layout, out: Path, paths: list[np.ndarray] | None = None) -> None:
    fig, ax = plt.subplots(figsize=(4.6, 5.6), dpi=120)
    ax.add_patch(
        Rectangle(
            (PUSH_X[0], PUSH_Y[0]),
            PUSH_X[1] - PUSH_X[0],
            PUSH_Y[1] - PUSH_Y[0],
            fill=False,
            ls="--",
            ec="0.6",
            label="push region",
        )
    )
    for i, w in enumerate(layout.walls):
        ax.add_patch(
            Rectangle(
                (w.centre[0] - w.half[0], w.centre[1] - w.half[1]),
                2 * w.half[0],
                2 * w.half[1],
                color="#8c5a33",
                label="wall" if i == 0 else None,
            )
        )
    bx, by = layout.block_start
    ax.add_patch(
        Rectangle(
            (bx - BLOCK_HALF, by - BLOCK_HALF),
            2 * BLOCK_HALF,
            2 * BLOCK_HALF,
            color="#3b6fb6",
            label="block start",
        )
    )
    xs = [bx] + [p[0] for p in layout.waypoints]
    ys = [by] + [p[1] for p in layout.waypoints]
    ax.plot(xs, ys, ":", color="0.3")
    for i, (x, y) in enumerate(layout.waypoints):
        easy = i in layout.easy
        ax.plot(x, y, "o", ms=9 if easy else 7, color="#d9472b" if easy else "#f0a58f")
        ax.annotate(str(i + 1), (x, y), xytext=(6, 6), textcoords="offset points")
    for k, path in enumerate(paths or []):
        ax.plot(path[:, 0], path[:, 1], "-", lw=1.8, color=f"C{k + 2}", label=f"segment {k + 1}")
    ax.plot([], [], "o", color="#d9472b", label="waypoint (Easy and Hard)")
    ax.plot([], [], "o", color="#f0a58f", label="waypoint (Hard only)")
    ax.set_xlim(0.9, 1.6)
    ax.set_ylim(0.35, 1.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Fetch {layout.name.title()} (top view)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=7)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", nargs="?", default="docs/images")
    ap.add_argument("--library", type=Path, default=None)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    for layout in LAYOUTS.values():
        paths = picked_path(layout, args.library) if args.library else None
        draw(layout, out / f"fetch-{layout.name}.png", paths)


if __name__ == "__main__":
    main()
