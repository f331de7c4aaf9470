"""Plots the service renders: the loss landscape of a stored selection, as a PNG."""

from __future__ import annotations

import io

import torch

from trainer.common.losses import LossFn


def landscape_png(
    loss_fn: LossFn,
    z_star: torch.Tensor,
    low: torch.Tensor,
    high: torch.Tensor,
    resolution: int,
    title: str,
    metric: str,
) -> bytes:
    """``loss_fn`` over a 2-D slice of skill space through ``z_star`` (dims 0 and 1 swept over
    [low, high] on a ``resolution``-point grid, the others fixed at ``z_star``); a line over
    dim 0 for one-dimensional skills."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    d = z_star.shape[0]
    fig = Figure(figsize=(5.4, 4.4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    with torch.no_grad():
        if d >= 2:
            xs = torch.linspace(float(low[0]), float(high[0]), resolution)
            ys = torch.linspace(float(low[1]), float(high[1]), resolution)
            gy, gx = torch.meshgrid(ys, xs, indexing="ij")
            z = z_star.repeat(resolution * resolution, 1)
            z[:, 0], z[:, 1] = gx.flatten(), gy.flatten()
            loss = loss_fn(z).reshape(resolution, resolution).double().numpy()
            im = ax.imshow(
                loss,
                origin="lower",
                aspect="auto",
                cmap="viridis",
                extent=(float(low[0]), float(high[0]), float(low[1]), float(high[1])),
            )
            fig.colorbar(im, ax=ax, label=f"{metric} loss")
            ax.plot(
                [float(z_star[0])],
                [float(z_star[1])],
                marker="*",
                markersize=14,
                color="red",
                markeredgecolor="white",
                linestyle="none",
                label="z*",
            )
            ax.set_xlabel("z[0]")
            ax.set_ylabel("z[1]")
            if d > 2:
                rest = ", ".join(f"{v:.2f}" for v in z_star[2:].tolist())
                ax.set_title(f"{title}\nz[2:] fixed at ({rest})", fontsize=9)
            else:
                ax.set_title(title, fontsize=9)
        else:
            xs = torch.linspace(float(low[0]), float(high[0]), resolution)
            loss = loss_fn(xs[:, None]).double().numpy()
            ax.plot(xs.numpy(), loss)
            ax.axvline(float(z_star[0]), color="red", label="z*")
            ax.set_xlabel("z[0]")
            ax.set_ylabel(f"{metric} loss")
            ax.set_title(title, fontsize=9)
        ax.legend(loc="upper right", fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
