"""The paper's figures, drawn headless (Agg) from a run's logged arrays.

Each function takes plain arrays and a path, writes one PNG and returns the path, so
that reports, benchmarks and notebooks can share them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402


def _box_corners_xy(center_xy: Sequence[float], half_xy: Sequence[float], yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * np.asarray(half_xy)
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(center_xy)


def top_view(path: str | Path, robot_xy: np.ndarray, target_xy: np.ndarray,
             obstacles: Sequence[tuple[Sequence[float], Sequence[float], float]] = (),
             robot_est_xy: np.ndarray | None = None, title: str = "Top view") -> Path:
    """Robot and target trajectories with obstacles and S/E marks (the paper's Fig. 6).
    obstacles: (center_xy, half_extents_xy, yaw_rad) boxes."""
    fig, ax = plt.subplots(figsize=(7, 7))
    for center, half, yaw in obstacles:
        ax.add_patch(Polygon(_box_corners_xy(center, half, yaw), closed=True, color="0.55"))
    ax.plot(target_xy[:, 0], target_xy[:, 1], "-", color="tab:red", lw=1.5, label="target (ground truth)")
    ax.plot(robot_xy[:, 0], robot_xy[:, 1], "-", color="tab:blue", lw=1.5, label="A1 (ground truth)")
    if robot_est_xy is not None and len(robot_est_xy):
        ax.plot(robot_est_xy[:, 0], robot_est_xy[:, 1], "--", color="tab:cyan", lw=1, label="A1 (estimate)")
    for xy, color in ((robot_xy, "tab:blue"), (target_xy, "tab:red")):
        if len(xy):
            ax.annotate("S", xy[0], color=color, fontsize=12, weight="bold")
            ax.annotate("E", xy[-1], color=color, fontsize=12, weight="bold")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def map_with_trajectories(path: str | Path, map_points: np.ndarray, est_xyz: np.ndarray,
                          gt_xyz: np.ndarray | None = None, max_points: int = 60000) -> Path:
    """The built map's point cloud (top view, coloured by height) with trajectories (Figs. 9-10)."""
    fig, ax = plt.subplots(figsize=(7, 7))
    pts = map_points
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
    if len(pts):
        sc = ax.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=0.3, cmap="viridis")
        fig.colorbar(sc, ax=ax, label="z [m]", shrink=0.7)
    if gt_xyz is not None and len(gt_xyz):
        ax.plot(gt_xyz[:, 0], gt_xyz[:, 1], "-", color="k", lw=1.5, label="ground truth")
    if len(est_xyz):
        ax.plot(est_xyz[:, 0], est_xyz[:, 1], "--", color="tab:red", lw=1.5, label="estimate")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Map and trajectories")
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def distance_and_visibility(path: str | Path, stamps_s: np.ndarray, distance_m: np.ndarray,
                            visible: np.ndarray, follow_distance_m: float | None = None) -> Path:
    """Robot-target distance and target visibility over time."""
    fig, (a0, a1) = plt.subplots(2, 1, figsize=(9, 5), sharex=True, height_ratios=[3, 1])
    a0.plot(stamps_s, distance_m, color="tab:blue")
    if follow_distance_m is not None:
        a0.axhline(follow_distance_m, color="0.4", ls="--", lw=1, label="following distance")
        a0.legend(fontsize=8)
    a0.set_ylabel("distance [m]")
    a0.grid(alpha=0.3)
    a1.fill_between(stamps_s, 0, np.asarray(visible, dtype=float), step="post", color="tab:green", alpha=0.6)
    a1.set_ylabel("visible")
    a1.set_yticks([0, 1])
    a1.set_xlabel("time [s]")
    return _save(fig, path)


def ape_table(path: str | Path, rows: dict[str, dict[str, float]]) -> Path:
    """APE statistics as a table figure, as in the paper's Table 1 (metres)."""
    cols = ["mean", "median", "min", "rmse"]
    fig, ax = plt.subplots(figsize=(6, 0.6 + 0.4 * len(rows)))
    ax.axis("off")
    cells = [[f"{r.get(c, float('nan')):.3f}" for c in cols] for r in rows.values()]
    table = ax.table(cellText=cells, rowLabels=list(rows), colLabels=[c.upper() for c in cols], loc="center")
    table.scale(1, 1.4)
    ax.set_title("APE [m]")
    return _save(fig, path)


def _save(fig: plt.Figure, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
