"""Trajectory files: TUM (`t x y z qx qy qz qw`, quaternion w-last) and KITTI (3x4 row-major)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from msotq.errors import DataError
from msotq.types import Trajectory


def _load_table(path: Path, ncols: int, what: str) -> np.ndarray:
    """Numeric rows of `ncols` values; blank lines and lines starting with '#' are skipped."""
    try:
        text = path.read_text()
    except OSError as e:
        raise DataError(f"{path}: cannot read {what} file ({e.strerror or e})") from e
    rows: list[list[float]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != ncols:
            raise DataError(f"{path}: line {lineno}: expected {ncols} numbers ({what}), got {len(parts)}")
        try:
            rows.append([float(x) for x in parts])
        except ValueError as e:
            raise DataError(f"{path}: line {lineno}: expected {ncols} numbers ({what}), got {s!r}") from e
    return np.array(rows, dtype=np.float64).reshape(-1, ncols)


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory; quaternions are normalised (files often carry rounding)."""
    p = Path(path)
    a = _load_table(p, 8, "TUM: t x y z qx qy qz qw")
    if a.shape[0] == 0:
        return Trajectory.empty()
    q = a[:, 4:8]
    norms = np.linalg.norm(q, axis=1)
    if np.any(~np.isfinite(a)) or np.any(norms < 1e-9):
        bad = int(np.flatnonzero(~np.isfinite(a).all(axis=1) | (norms < 1e-9))[0])
        raise DataError(f"{p}: pose {bad}: expected finite values and a non-zero quaternion")
    P = np.tile(np.eye(4), (a.shape[0], 1, 1))
    P[:, :3, :3] = Rotation.from_quat(q / norms[:, None]).as_matrix()
    P[:, :3, 3] = a[:, 1:4]
    return Trajectory(a[:, 0], P)


def write_tum(path: str | Path, traj: Trajectory) -> Path:
    """Write `traj` as TUM; stamps with 9 decimals (ns), positions and quaternions with 9."""
    p = Path(path)
    q = Rotation.from_matrix(traj.poses[:, :3, :3]).as_quat() if len(traj) else np.zeros((0, 4))
    rows = np.column_stack([traj.stamps_s, traj.positions, q]) if len(traj) else np.zeros((0, 8))
    p.write_text("".join(" ".join(f"{v:.9f}" for v in r) + "\n" for r in rows))
    return p


def read_kitti_poses(path: str | Path, stamps: "np.ndarray | list[float] | None" = None) -> Trajectory:
    """Read a KITTI pose file (12 values per line, the top 3x4 of each pose, row-major), stamped with
    `stamps` (one per line, e.g. from `times.txt`) or else the line index."""
    p = Path(path)
    a = _load_table(p, 12, "KITTI: 3x4 row-major pose")
    n = a.shape[0]
    if stamps is None:
        t = np.arange(n, dtype=np.float64)
    else:
        t = np.asarray(stamps, dtype=np.float64).reshape(-1)
        if t.shape[0] != n:
            raise DataError(f"{p}: {n} poses but {t.shape[0]} stamps were given; expected one stamp per pose")
    if not np.all(np.isfinite(a)):
        raise DataError(f"{p}: expected finite pose values")
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, :3, :] = a.reshape(n, 3, 4)
    return Trajectory(t, P)


def write_kitti(path: str | Path, traj: Trajectory) -> Path:
    """Write the top 3x4 of each pose, row-major, 12 values per line (no stamps)."""
    p = Path(path)
    rows = traj.poses[:, :3, :].reshape(-1, 12)
    p.write_text("".join(" ".join(f"{v:.9e}" for v in r) + "\n" for r in rows))
    return p


def read_times(path: str | Path) -> np.ndarray:
    """A KITTI-style `times.txt`: one time in seconds per line."""
    return _load_table(Path(path), 1, "one time in seconds per line")[:, 0]
