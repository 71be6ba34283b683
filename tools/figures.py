"""PNG figures in the spirit of the paper's Fig. 5 (fields side by side) and Fig. 6 (learning curve)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hfnav.planner.policy import descent_directions

__all__ = ["drives_figure", "fields_figure", "learning_figure"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=110, format="png")
    return path


UNKNOWN_COLOUR = "#96aacd"  # a map's unknown cells, as in the Rerun map image


def _draw_unknown(ax, grid, extent) -> None:
    """Overlay a map's unknown cells (``grid.meta["unknown"]``) in their own colour."""
    unknown = grid.meta.get("unknown")
    if unknown is None or not np.any(unknown):
        return
    from matplotlib.colors import ListedColormap

    ax.imshow(
        np.where(unknown, 1.0, np.nan), origin="lower", extent=extent, cmap=ListedColormap([UNKNOWN_COLOUR]),
        interpolation="nearest",
    )  # fmt: skip
    ax.plot(
        [],
        [],
        "s",
        color=UNKNOWN_COLOUR,
        label="unknown (blocked)" if grid.meta.get("unknown_is_obstacle") else "unknown",
    )


def fields_figure(path, grid, panels: list[dict], *, title: str = "") -> Path:
    """Fig. 5-like: one panel per field.

    Each panel dict has ``label``, ``field`` (HarmonicField), and optionally ``demos``
    (list of (n, 2) metre polylines) and ``driven`` ((n, 2) metres).
    """
    plt = _plt()
    n = len(panels)
    rows, cols = grid.shape
    aspect = rows / cols
    fig, axes = plt.subplots(1, n, figsize=(5.6 * n, 4.6 * aspect + 0.7), squeeze=False, layout="constrained")
    x0, y0 = grid.origin_xy_m
    x1, y1 = x0 + grid.size_xy_m[0], y0 + grid.size_xy_m[1]
    stride = max(1, int(np.ceil(max(rows, cols) / 32)))
    for ax, panel in zip(axes[0], panels, strict=True):
        f = panel["field"]
        log10u = np.where(f.reachable, f.log_u / np.log(10), np.nan)
        im = ax.imshow(log10u, origin="lower", extent=(x0, x1, y0, y1), cmap="viridis", interpolation="nearest")
        ax.imshow(
            np.where(grid.occupied, 1.0, np.nan),
            origin="lower",
            extent=(x0, x1, y0, y1),
            cmap="gray_r",
            vmin=0,
            vmax=1.5,
        )
        _draw_unknown(ax, grid, (x0, x1, y0, y1))
        d = descent_directions(f)
        ii, jj = np.mgrid[stride // 2 : rows : stride, stride // 2 : cols : stride]
        keep = f.reachable[ii, jj] & ~f.goal[ii, jj]
        xy = grid.ij_to_xy_m(np.stack([ii[keep], jj[keep]], axis=1))
        ax.quiver(
            xy[:, 0],
            xy[:, 1],
            d[0][ii, jj][keep],
            d[1][ii, jj][keep],
            color="white",
            scale=1.1 / (stride * grid.resolution_m),
            scale_units="xy",
            width=0.003,
            alpha=0.8,
        )
        for k, demo in enumerate(panel.get("demos", [])):
            ax.plot(demo[:, 0], demo[:, 1], color="#ff4fa0", lw=2.0, label="demonstration" if k == 0 else None)
        if panel.get("driven") is not None:
            drv = panel["driven"]
            ax.plot(drv[:, 0], drv[:, 1], color="#ffb000", lw=2.0, ls="--", label="chair, driven")
        gxy = grid.ij_to_xy_m(np.argwhere(f.goal))
        ax.plot(gxy[:, 0], gxy[:, 1], "r*", ms=12, label="goal")
        ax.set_title(panel["label"])
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        fig.colorbar(im, ax=ax, fraction=0.046, label="log10 u  (u = 1 - phi)")
    axes[0][0].legend(loc="upper left", fontsize=8, framealpha=0.8)
    if title:
        fig.suptitle(title)
    out = _save(fig, Path(path))
    plt.close(fig)
    return out


def learning_figure(path, curves: dict, *, title: str = "") -> Path:
    """Fig. 6-like: error (log scale) and angle errors against evaluations, one line per curve."""
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    for name, c in curves.items():
        if len(c.get("evaluation", ())) == 0:
            continue
        ax1.semilogy(c["evaluation"], np.maximum(c["error"], 1e-300), label=name)
        ax2.plot(c["evaluation"], c["mean_angle_rad"], label=f"{name}: mean")
        ax2.plot(c["evaluation"], c["max_angle_rad"], ls=":", label=f"{name}: max")
    ax1.set_xlabel("objective evaluation")
    ax1.set_ylabel("error e (eq. 3)")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    ax2.set_xlabel("objective evaluation")
    ax2.set_ylabel("angle error [rad]")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    out = _save(fig, Path(path))
    plt.close(fig)
    return out


def drives_figure(path, panels: list[dict], *, title: str = "") -> Path:
    """Driven paths of several methods beside a held-out demonstration, one panel per case.

    Each panel dict has ``title``, ``problem`` (its C-space and grid are drawn), ``demo`` (n, 2)
    and ``drives``: a dict of method label -> driven path (m, 2), in world metres; optionally
    ``demo_label`` (default "held-out demonstration") and ``notes``: label -> legend suffix.
    """
    plt = _plt()
    n = len(panels)
    fig, axes = plt.subplots(1, n, figsize=(6.2 * n, 5.2), squeeze=False, layout="constrained")
    colours = {
        "generic": "#3c78d8",
        "transfer_axis": "#e69138",
        "transfer": "#cc0000",
        "cells": "#8e44ad",
        "cells_axis": "#7f8c8d",
        "unassisted": "#7f8c8d",
        "safety": "#e69138",
        "blend-generic": "#3c78d8",
        "blend-learned": "#cc0000",
    }
    for ax, panel in zip(axes[0], panels, strict=True):
        problem = panel["problem"]
        grid, cspace = problem.grid, problem.cspace
        x0, y0 = grid.origin_xy_m
        extent = (x0, x0 + grid.size_xy_m[0], y0, y0 + grid.size_xy_m[1])
        shade = np.where(grid.occupied, 2.0, np.where(cspace.occupied, 1.0, 0.0))
        ax.imshow(shade, origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=2.4, interpolation="nearest")
        _draw_unknown(ax, grid, extent)
        demo = panel["demo"]
        demo_label = panel.get("demo_label", "held-out demonstration")
        ax.plot(demo[:, 0], demo[:, 1], color="#2ca02c", lw=3.0, ls="--", label=demo_label)
        notes = panel.get("notes", {})
        for label, xy in panel["drives"].items():
            ax.plot(xy[:, 0], xy[:, 1], color=colours.get(label, "k"), lw=1.8, label=label + notes.get(label, ""))
        ax.plot(*problem.goal_xy_m.T, "k*", ms=12)
        ax.plot(*demo[0], "ko", ms=6)
        ax.set_title(panel["title"])
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal")
        ax.legend(loc="best", fontsize=8, framealpha=0.85)
    if title:
        fig.suptitle(title)
    out = _save(fig, Path(path))
    plt.close(fig)
    return out
