"""Absolute pose error (translation part), as `evo_ape tum GT EST -a` computes it.

Stamps are associated nearest-in-time within `max_time_diff_s` (evo's own association, so
that the matched pairs are identical), then the estimate is aligned to the ground truth by
the SE(3) Umeyama fit (no scale) and the per-pose position errors are summarised.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from msotq.errors import InputError
from msotq.types import Trajectory


@dataclass(frozen=True)
class ApeResult:
    mean: float
    median: float
    min: float
    rmse: float
    max: float
    std: float
    n: int  # associated pose pairs

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def associate(gt: Trajectory, est: Trajectory, max_time_diff_s: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i_gt, i_est) of pose pairs whose stamps differ by at most `max_time_diff_s`: each pose
    of the shorter trajectory takes the nearest of the other, as evo's `associate_trajectories` does."""
    from evo.core.sync import matching_time_indices

    est_longer = len(est) > len(gt)
    short, long_ = (gt, est) if est_longer else (est, gt)
    i_short, i_long = matching_time_indices(short.stamps_s, long_.stamps_s.copy(), max_time_diff_s)
    i_short_a = np.asarray(i_short, dtype=np.int64)
    i_long_a = np.asarray(i_long, dtype=np.int64)
    return (i_short_a, i_long_a) if est_longer else (i_long_a, i_short_a)


def umeyama_se3(src_m: np.ndarray, dst_m: np.ndarray) -> np.ndarray:
    """The rigid T (4x4) minimising sum ||dst - T src||^2 over N x 3 point pairs (Umeyama 1991, no scale)."""
    mu_s, mu_d = src_m.mean(axis=0), dst_m.mean(axis=0)
    cov = (dst_m - mu_d).T @ (src_m - mu_s) / src_m.shape[0]
    U, _, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    # A reflection is never a valid rotation: flip the smallest singular direction instead.
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = mu_d - R @ mu_s
    return T


def ape(gt: Trajectory, est: Trajectory, align: bool = True, max_time_diff_s: float = 0.01) -> ApeResult:
    """Translation APE of `est` against `gt` in metres."""
    if len(gt) == 0 or len(est) == 0:
        raise InputError(f"APE: both trajectories need poses (ground truth {len(gt)}, estimate {len(est)})")
    i_gt, i_est = associate(gt, est, max_time_diff_s)
    if i_gt.shape[0] == 0:
        raise InputError(
            f"APE: no stamps match within {max_time_diff_s} s (ground truth {gt.stamps_s[0]:.3f}.."
            f"{gt.stamps_s[-1]:.3f} s, estimate {est.stamps_s[0]:.3f}..{est.stamps_s[-1]:.3f} s)")
    p_gt = gt.positions[i_gt]
    p_est = est.positions[i_est]
    if align:
        if i_gt.shape[0] < 3:
            raise InputError(f"APE: alignment needs at least 3 associated poses, got {i_gt.shape[0]}")
        T_gt_est = umeyama_se3(p_est, p_gt)
        p_est = p_est @ T_gt_est[:3, :3].T + T_gt_est[:3, 3]
    err = np.linalg.norm(p_gt - p_est, axis=1)
    return ApeResult(mean=float(np.mean(err)), median=float(np.median(err)), min=float(np.min(err)),
                     rmse=float(np.sqrt(np.mean(err**2))), max=float(np.max(err)), std=float(np.std(err)),
                     n=int(err.shape[0]))


def ape_in_gt_frame(gt: Trajectory, est: Trajectory, T_base_gt: np.ndarray | None = None, align: bool = True,
                    max_time_diff_s: float = 0.01) -> ApeResult:
    """APE of the estimated base poses taken to the frame the ground truth tracks
    (`T_base_gt`: a dataset's, e.g. EuRoC's Leica prism in the body), positions only."""
    if T_base_gt is not None and len(est):
        est = Trajectory(est.stamps_s, est.poses @ np.asarray(T_base_gt, dtype=np.float64))
    return ape(gt, est, align=align, max_time_diff_s=max_time_diff_s)


@dataclass(frozen=True)
class ClockOffsetApe:
    """APE with the ground-truth clock shifted by the offset that fits best (gt(t + offset_s))."""

    offset_s: float
    result: ApeResult


def _interp_ape(gt: Trajectory, p_est: np.ndarray, stamps_s: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    m = (stamps_s >= gt.stamps_s[0]) & (stamps_s <= gt.stamps_s[-1])
    if m.sum() < 3:
        return np.inf, m, np.zeros(0)
    p_gt = np.stack([np.interp(stamps_s[m], gt.stamps_s, gt.positions[:, k]) for k in range(3)], axis=1)
    T = umeyama_se3(p_est[m], p_gt)
    err = np.linalg.norm(p_gt - (p_est[m] @ T[:3, :3].T + T[:3, 3]), axis=1)
    return float(np.sqrt(np.mean(err**2))), m, err


def ape_clock_offset(gt: Trajectory, est: Trajectory, T_base_gt: np.ndarray | None = None,
                     max_offset_s: float = 0.5) -> ClockOffsetApe:
    """APE for a tracker on its own clock (EuRoC's Leica): the offset within +-max_offset_s that
    minimises the aligned RMSE (1 ms grid, then 0.1 ms), ground truth interpolated in position."""
    if len(gt) < 2 or len(est) < 3:
        raise InputError(f"APE: clock offset needs poses (ground truth {len(gt)}, estimate {len(est)})")
    T = np.eye(4) if T_base_gt is None else np.asarray(T_base_gt, dtype=np.float64)
    p_est = (est.poses @ T)[:, :3, 3]
    best = 0.0
    for step, half in ((1e-3, max_offset_s), (1e-4, 1e-3)):
        grid = best + np.arange(-half, half + step / 2, step)
        best = float(grid[int(np.argmin([_interp_ape(gt, p_est, est.stamps_s + d)[0] for d in grid]))])
    rmse, _, err = _interp_ape(gt, p_est, est.stamps_s + best)
    if not np.isfinite(rmse):
        raise InputError("APE: the estimate and the ground truth do not overlap in time")
    res = ApeResult(mean=float(np.mean(err)), median=float(np.median(err)), min=float(np.min(err)), rmse=rmse,
                    max=float(np.max(err)), std=float(np.std(err)), n=int(err.shape[0]))
    return ClockOffsetApe(best, res)
