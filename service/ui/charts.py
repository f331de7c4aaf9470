"""The figures of the web pages, drawn server-side by matplotlib (Agg) as PNG: the skill atlas,
a selection's path over the workspace, learning curves, and a placeholder. Every figure has
axes with units and a legend where colours mean something; the data comes from
``service.ui.workspace`` and the job's metric events."""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from typing import Any

import torch

from service.ui.workspace import Atlas, Axis, SkillPath, panels
from trainer.envs import EnvSpec

DPI = 100
COLORS = [
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
    "#393b79",
    "#ad494a",
]


def color(i: int) -> str:
    return COLORS[i % len(COLORS)]


def _figure(width: float, height: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def placeholder_png(message: str, width: float = 6.0, height: float = 1.2) -> bytes:
    """A small image that says why there is no figure (so the page never shows a broken one)."""
    fig = _figure(width, height)
    fig.text(0.5, 0.5, message, ha="center", va="center", fontsize=10, color="#555")
    return _png(fig)


def _limits(axis: Axis, data: torch.Tensor | None) -> tuple[float, float]:
    """The box's range with a margin, widened to the data drawn (a model may leave the box),
    but at most by one box width each side."""
    lo, hi = axis.low, axis.high
    if data is not None and data.numel():
        span = hi - lo
        col = data[..., axis.index].float()
        col = col[torch.isfinite(col)]
        if col.numel():
            lo = max(min(lo, float(col.min())), axis.low - span)
            hi = min(max(hi, float(col.max())), axis.high + span)
    pad = 0.04 * (hi - lo)
    return lo - pad, hi + pad


def _workspace(ax: Any, x: Axis, y: Axis, data: torch.Tensor | None = None) -> None:
    """The workspace box, axis labels and limits, equal scale on both axes."""
    from matplotlib.patches import Rectangle

    ax.add_patch(
        Rectangle(
            (x.low, y.low),
            x.high - x.low,
            y.high - y.low,
            fill=False,
            edgecolor="#999",
            linestyle="--",
            linewidth=0.8,
            label="workspace",
        )
    )
    ax.set_xlim(*_limits(x, data))
    ax.set_ylim(*_limits(y, data))
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(x.label)
    ax.set_ylabel(y.label)
    ax.grid(True, linewidth=0.3, alpha=0.5)


def _mark_start(ax: Any, state: torch.Tensor, x: Axis, y: Axis) -> None:
    """The start state as a black cross, labelled for the legend."""
    ax.plot(
        [float(state[x.index])],
        [float(state[y.index])],
        marker="X",
        markersize=11,
        color="black",
        markeredgecolor="white",
        linestyle="none",
        label="start",
    )


def view_title(k: int, x: Axis, y: Axis) -> str:
    """``top view (grip.x, grip.y)``: the projection a panel of a 3-D workspace shows; a view
    across features is named by its axes only."""
    names = (x.label.split(" ")[0], y.label.split(" ")[0])
    same = names[0].split(".")[0] == names[1].split(".")[0]
    name = ("top view", "side view")[k] if k < 2 and same else "view"
    return f"{name} ({names[0]}, {names[1]})"


def _skill_label(z: torch.Tensor) -> str:
    if z.numel() <= 4:
        return "z=(" + ", ".join(f"{v:.2f}" for v in z.tolist()) + ")"
    return "z=(" + ", ".join(f"{v:.2f}" for v in z[:3].tolist()) + ", …)"


def atlas_png(atlas: Atlas, spec: EnvSpec, title: str) -> bytes:
    """Where each atlas skill goes from the start state, one colour per skill."""
    views = panels(spec)
    if not views:
        return placeholder_png("this env's workspace has fewer than two dimensions to draw")
    fig = _figure(5.2 * len(views) + 2.2, 5.0)
    axes = fig.subplots(1, len(views), squeeze=False)[0]
    for ax, (x, y) in zip(axes, views, strict=True):
        _workspace(ax, x, y, atlas.paths if atlas.paths is not None else atlas.points)
        for k in range(atlas.skills.shape[0]):
            label = f"{k + 1}: {_skill_label(atlas.skills[k])}"
            if atlas.paths is not None:
                p = atlas.paths[k]
                ax.plot(p[:, x.index], p[:, y.index], color=color(k), linewidth=1.4, label=label)
                ax.plot(
                    [float(p[-1, x.index])],
                    [float(p[-1, y.index])],
                    marker="o",
                    markersize=5,
                    color=color(k),
                    linestyle="none",
                )
            elif atlas.points is not None and atlas.labels is not None:
                pts = atlas.points[atlas.labels == k]
                ax.scatter(
                    pts[:, x.index], pts[:, y.index], s=3, color=color(k), alpha=0.6, label=label
                )
        if atlas.start is not None:
            _mark_start(ax, atlas.start, x, y)
        if len(views) > 1:
            ax.set_title(view_title(views.index((x, y)), x, y), fontsize=9)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside right center", fontsize=7, title="skill")
    fig.suptitle(f"{title}\nfrom {atlas.source}", fontsize=10)
    return _png(fig)


Target = tuple[int, str, list[float]]  # (segment, feature, point)


def path_png(
    path: SkillPath,
    spec: EnvSpec,
    targets: Sequence[Target],
    slices: Mapping[str, slice],
    title: str,
) -> bytes:
    """The picked skill's path, one colour per segment, with the task's goal or waypoints."""
    views = panels(spec)
    if not views:
        return placeholder_png("this env's workspace has fewer than two dimensions to draw")
    fig = _figure(5.0 * len(views) + 0.6, 5.0)
    axes = fig.subplots(1, len(views), squeeze=False)[0]
    many = len(path.bounds) > 1
    for ax, (x, y) in zip(axes, views, strict=True):
        _workspace(ax, x, y, path.states)
        for k, (a, b) in enumerate(path.bounds):
            seg = path.states[a : b + 1]
            name = f"segment {k + 1}" if many else "path"
            ax.plot(seg[:, x.index], seg[:, y.index], color=color(k), linewidth=2, label=name)
        _mark_start(ax, path.states[0], x, y)
        for seg_k, feature, point in targets:
            sl = slices.get(feature)
            if sl is None:
                continue
            width = sl.stop - sl.start
            full = point * width if len(point) == 1 else point
            if len(full) != width:
                continue
            vec = [math.nan] * (max(s.stop for s in slices.values()))
            vec[sl] = full
            px, py = vec[x.index], vec[y.index]
            if math.isnan(px) or math.isnan(py):
                continue
            label = f"waypoint {seg_k + 1}" if many else "goal"
            ax.plot(
                [px],
                [py],
                marker="*",
                markersize=16,
                color=color(seg_k),
                markeredgecolor="black",
                linestyle="none",
                label=label,
            )
        ax.legend(loc="best", fontsize=8)
        if len(views) > 1:
            ax.set_title(view_title(views.index((x, y)), x, y), fontsize=9)
    fig.suptitle(f"{title}\n{path.source}", fontsize=10)
    return _png(fig)


# Learning-curve panels: (title, y label, which metric keys).
CURVE_GROUPS: list[tuple[str, str, tuple[str, ...]]] = [
    ("Finetuning return", "episode return", ("eval_return",)),
    ("Discriminator loss", "loss (nats)", ("disc_loss", "dads_loss", "dynamics_loss")),
    ("Discriminator accuracy", "accuracy (fraction)", ("disc_acc", "chance_acc")),
    ("Intrinsic reward", "reward per step", ("reward_",)),
    ("Actor and critic", "loss", ("actor_loss", "critic_loss")),
]
_NOT_CURVES = {"step", "env_steps", "updates", "wall_s"}
Series = dict[str, list[tuple[float, float]]]


def metric_series(points: Sequence[Mapping[str, Any]]) -> Series:
    """The numeric metrics of a job's metric events: name -> [(step, value)]."""
    out: Series = {}
    for p in points:
        step = p.get("step")
        if not isinstance(step, int | float):
            continue
        for k, v in p.items():
            if k in _NOT_CURVES or isinstance(v, bool) or not isinstance(v, int | float):
                continue
            if math.isfinite(float(v)):
                out.setdefault(k, []).append((float(step), float(v)))
    return out


def _group_of(key: str) -> int:
    for i, (_, _, keys) in enumerate(CURVE_GROUPS):
        if any(key == k or (k.endswith("_") and key.startswith(k)) for k in keys):
            return i
    return len(CURVE_GROUPS)


def curves_png(series: Series, title: str, xlabel: str = "step (env steps)") -> bytes:
    """One panel per group of metrics (CURVE_GROUPS, then the rest), two per row."""
    groups: dict[int, list[str]] = {}
    for key in sorted(series):
        groups.setdefault(_group_of(key), []).append(key)
    if not groups:
        return placeholder_png("no metric points recorded yet")
    order = sorted(groups)
    cols = 1 if len(order) == 1 else 2
    rows = math.ceil(len(order) / cols)
    fig = _figure(5.0 * cols + 0.4, 3.1 * rows + 0.5)
    axes = fig.subplots(rows, cols, squeeze=False)
    for i, g in enumerate(order):
        ax = axes[i // cols][i % cols]
        name, ylabel = (
            (CURVE_GROUPS[g][0], CURVE_GROUPS[g][1]) if g < len(CURVE_GROUPS) else ("Other", "")
        )
        for j, key in enumerate(groups[g]):
            xs, ys = zip(*series[key], strict=True)
            ax.plot(xs, ys, color=color(j), linewidth=1.3, marker="." if len(xs) < 30 else None)
            ax.lines[-1].set_label(key)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel or "value")
        ax.grid(True, linewidth=0.3, alpha=0.5)
        ax.legend(fontsize=7, loc="best")
    for i in range(len(order), rows * cols):
        axes[i // cols][i % cols].set_visible(False)
    fig.suptitle(title, fontsize=10)
    return _png(fig)
