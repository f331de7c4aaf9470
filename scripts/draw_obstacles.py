"""Draw the obstacle layouts (top view of the table): docs/images/fetch-{barrier,tunnel}.png.

    .venv/bin/python scripts/draw_obstacles.py [OUT_DIR]

The push region, the walls, the block's start and the task's waypoints (Easy's in bold).
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from trainer.envs.fetch import PUSH_X, PUSH_Y  # noqa: E402
from trainer.envs.fetch_obstacles import BLOCK_HALF, LAYOUTS, Layout  # noqa: E402


def draw(layout: Layout, out: Path) -> None:
    fig, ax = plt.subplots(figsize=(4.2, 4.2), dpi=120)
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
    ax.plot([], [], "o", color="#d9472b", label="waypoint (Easy and Hard)")
    ax.plot([], [], "o", color="#f0a58f", label="waypoint (Hard only)")
    ax.set_xlim(0.9, 1.6)
    ax.set_ylim(0.35, 1.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Fetch {layout.name.title()} (top view)")
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/images")
    out.mkdir(parents=True, exist_ok=True)
    for layout in LAYOUTS.values():
        draw(layout, out / f"fetch-{layout.name}.png")


if __name__ == "__main__":
    main()
