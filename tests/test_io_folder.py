"""Folders of PCD or BIN scans, the format detection, and the errors for unknown layouts."""

from __future__ import annotations

import numpy as np
import pytest

from msotq.errors import DataError
from msotq.io import detect_format, open_dataset
from msotq.io.pcd import write_pcd


def _pts(k: int) -> np.ndarray:
    return np.random.default_rng(k).normal(0, 5, (50, 3))


def test_pcd_folder_with_times_and_nan_points(tmp_path):
    for k in range(4):
        p = _pts(k)
        if k == 1:
            p[:2] = np.nan
        write_pcd(tmp_path / f"{k:04d}.pcd", p, np.full(50, k, np.float32))
    (tmp_path / "times.txt").write_text("0.5\n0.6\n0.55\n0.8\n")  # the third goes back in time
    assert detect_format(tmp_path) == "scan_folder"
    ds = open_dataset(tmp_path)
    assert ds.sensors == {"lidar"} and len(ds) == 3 and ds.stats["backwards_skipped"] == 1
    scans = list(ds.lidar_scans())
    assert [s.stamp_s for s in scans] == [0.5, 0.6, 0.8]
    assert len(scans[1]) == 48 and ds.stats["nan_points_dropped"] == 2
    np.testing.assert_allclose(scans[2].points_m, _pts(3).astype(np.float32), atol=0)
    assert scans[2].intensity[0] == 3.0
    pts, t = ds[0]
    assert pts.shape == (50, 3) and np.all(t == 0.0)


def test_bin_folder_without_times(tmp_path):
    for k in range(3):
        np.column_stack([_pts(k), np.ones(50)]).astype(np.float32).tofile(tmp_path / f"{k:06d}.bin")
    ds = open_dataset(tmp_path)
    assert [s.stamp_s for s in ds.lidar_scans()] == pytest.approx([0.0, 0.1, 0.2])


def test_unknown_or_missing_paths_name_what_was_expected(tmp_path):
    with pytest.raises(DataError, match="no such file or folder"):
        open_dataset(tmp_path / "nothing")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(DataError, match="unrecognised dataset layout; expected a sim recording"):
        open_dataset(tmp_path)
    with pytest.raises(DataError, match="unknown file type"):
        open_dataset(tmp_path / "notes.txt")
    (tmp_path / "times.txt").write_text("0.1\n")
    write_pcd(tmp_path / "a.pcd", _pts(0))
    write_pcd(tmp_path / "b.pcd", _pts(1))
    with pytest.raises(DataError, match="1 times for 2 scans"):
        open_dataset(tmp_path)
