"""Figures of a recording: top view with trajectories, one LiDAR scan, one camera frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from msotq.sim.world_spec import WorldSpec


def plot_top_view(spec: WorldSpec, base_xy: np.ndarray, target_xy: np.ndarray, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    fig, ax = plt.subplots(figsize=(7, 7))
    for b in spec.walls:
        ax.add_patch(Polygon(b.footprint_xy(), closed=True, color="0.35"))
    for b in spec.blocks:
        ax.add_patch(Polygon(b.footprint_xy(), closed=True, color="tab:brown", alpha=0.8))
    for xy, name, col in ((base_xy, "A1 (ground truth)", "tab:blue"), (target_xy, "target (ground truth)", "tab:red")):
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], color=col, lw=1.5, label=name)
            ax.plot(*xy[0], "o", color=col, ms=8)
            ax.annotate("S", xy[0], xytext=(4, 4), textcoords="offset points", color=col)
            ax.plot(*xy[-1], "s", color=col, ms=8)
            ax.annotate("E", xy[-1], xytext=(4, 4), textcoords="offset points", color=col)
    h = spec.arena_size_m / 2 + 0.5
    ax.set_xlim(-h, h)
    ax.set_ylim(-h, h)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"world '{spec.scenario}' seed {spec.seed}: top view")
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_scan(points_m: np.ndarray, path: Path, title: str = "one LiDAR sweep (lidar frame)") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    sc = ax.scatter(points_m[:, 0], points_m[:, 1], c=points_m[:, 2], s=0.5, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="z [m]")
    ax.plot(0, 0, "r^", ms=8)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_camera(rgb: np.ndarray, depth_m: np.ndarray, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    axs[0].imshow(rgb)
    axs[0].set_title("colour")
    im = axs[1].imshow(depth_m, cmap="magma")
    axs[1].set_title("depth [m] (NaN: no return)")
    fig.colorbar(im, ax=axs[1])
    for a in axs:
        a.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
