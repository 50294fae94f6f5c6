"""Folders of PCD or BIN scans, the format detection, and the errors for unknown layouts."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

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


# --- per-point time in scan files, and files without it --------------------------------------------

_PCD_TYPE = {"f": "F", "u": "U", "i": "I"}


def write_pcd_record(path, rec: np.ndarray) -> None:
    """A binary PCD with every field of the structured array `rec` (as PCL writes a driver's point type)."""
    names = rec.dtype.names
    size = [str(rec.dtype[n].itemsize) for n in names]
    typ = [_PCD_TYPE[rec.dtype[n].kind] for n in names]
    header = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS {' '.join(names)}\nSIZE {' '.join(size)}\nTYPE {' '.join(typ)}\n"
              f"COUNT {' '.join('1' for _ in names)}\nWIDTH {rec.shape[0]}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
              f"POINTS {rec.shape[0]}\nDATA binary\n")
    path.write_bytes(header.encode("ascii") + rec.astype(rec.dtype.newbyteorder("<")).tobytes())


def write_ply_record(path, rec: np.ndarray) -> None:
    ply_type = {"f4": "float", "f8": "double", "u4": "uint", "u2": "ushort", "u1": "uchar", "i4": "int"}
    props = "".join(f"property {ply_type[rec.dtype[n].str[1:]]} {n}\n" for n in rec.dtype.names)
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {rec.shape[0]}\n{props}end_header\n"
    path.write_bytes(header.encode("ascii") + rec.tobytes())


SWEEP_S, N = 0.1, 50  # N: the points of `_pts`


def _scan_record(k: int, time_field: str, dtype: str, unit_s: float, absolute: bool, t0_s: float) -> np.ndarray:
    rec = np.zeros(N, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), (time_field, dtype),
                             ("ring", "<u2")])
    p = _pts(k)
    rec["x"], rec["y"], rec["z"] = p[:, 0], p[:, 1], p[:, 2]
    rec["ring"] = np.arange(N) % 16
    t = _offsets() + (t0_s + k * SWEEP_S if absolute else 0.0)
    rec[time_field] = np.round(t / unit_s) if dtype[1] == "u" else t / unit_s
    return rec


def _offsets() -> np.ndarray:
    return np.linspace(0.0, SWEEP_S * (N - 1) / N, N)


# (field, stored dtype, unit in s, absolute), as the drivers' point types carry them into PCD/PLY files.
FILE_TIME_VARIANTS = [
    ("t", "<u4", 1e-9, False),            # Ouster (ouster-ros PointOS): uint32 ns since the scan stamp
    ("offset_time", "<u4", 1e-9, False),  # Livox (CustomPoint): uint32 ns since the packet base time
    ("timestamp", "<f8", 1.0, True),      # Hesai (PointXYZIT): absolute float64 s
    ("time", "<f4", 1.0, False),          # Velodyne (PointXYZIRT): float32 s
]


@pytest.mark.parametrize("suffix", [".pcd", ".ply"])
@pytest.mark.parametrize("field,dtype,unit,absolute", FILE_TIME_VARIANTS)
def test_scan_files_give_per_point_seconds_from_each_drivers_time_field(tmp_path, suffix, field, dtype, unit,
                                                                        absolute):
    t0 = 1.7e9 if absolute else 0.0
    for k in range(3):
        rec = _scan_record(k, field, dtype, unit, absolute, t0)
        (write_pcd_record if suffix == ".pcd" else write_ply_record)(tmp_path / f"{k:06d}{suffix}", rec)
    ds = open_dataset(tmp_path)
    assert ds.stats["lidar_time"] == {"field": field, "per_point_time": True, "unit_s": unit, "absolute": absolute}
    for k, scan in enumerate(ds.lidar_scans()):
        # float32 s keep ~1e-8 s at 0.1 s; absolute float64 s at 1.7e9 keep ~2e-7 s
        np.testing.assert_allclose(scan.time_offset_s, _offsets(), atol=1e-6)
        assert scan.stamp_s == pytest.approx(t0 + k * SWEEP_S, abs=1e-6)  # times.txt absent: index x 0.1 s
        np.testing.assert_allclose(scan.points_m, _pts(k).astype(np.float32), atol=0)
    if suffix == ".pcd":
        assert list(ds.scan(0).ring[:3]) == [0, 1, 2]


def test_folder_without_per_point_time_warns_once_and_says_so_in_stats(tmp_path, caplog):
    for k in range(3):
        write_pcd(tmp_path / f"{k:06d}.pcd", _pts(k), np.ones(N, np.float32))
    with caplog.at_level(logging.WARNING, logger="msotq.io"):
        ds = open_dataset(tmp_path)
        scans = list(ds.lidar_scans())
    warned = [r.getMessage() for r in caplog.records if "no per-point time" in r.getMessage()]
    assert len(warned) == 1 and str(tmp_path) in warned[0] and "x, y, z, intensity" in warned[0]
    assert ds.stats["lidar_time"] == {"field": None, "per_point_time": False,
                                      "deskew": "none: every point at the scan stamp"}
    assert all(len(s) == N and np.all(s.time_offset_s == 0.0) for s in scans)


def test_a_given_time_field_the_files_lack_names_the_file(tmp_path):
    write_pcd(tmp_path / "000000.pcd", _pts(0))
    with pytest.raises(DataError, match="no field 'stamp'") as e:
        open_dataset(tmp_path, time_field="stamp")
    assert "000000.pcd" in str(e.value)


def test_ply_folder_like_small_gicp_reads_its_intensity(tmp_path):
    """CloudCompare's PLY (small_gicp's data/): x, y, z and `scalar_intensity`, no time."""
    rec = np.zeros(N, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("scalar_intensity", "<f4")])
    rec["x"], rec["y"], rec["z"] = _pts(0).T
    rec["scalar_intensity"] = np.arange(N)
    write_ply_record(tmp_path / "000000.ply", rec)
    write_ply_record(tmp_path / "000001.ply", rec)
    assert detect_format(tmp_path) == "scan_folder"
    ds = open_dataset(tmp_path)
    assert len(ds) == 2 and ds.scan(1).intensity[5] == 5.0 and ds.stats["lidar_time"]["per_point_time"] is False


def test_pcd_with_nan_points_through_the_cli_warns_counts_and_keeps_every_scan(tmp_path, caplog):
    """Organised PCDs mark missing returns with NaN: dropped with a warning, counted in stats.json."""
    sys.path.insert(0, str(Path(__file__).parent))
    from lio_synth import Motion, make_scan, room_boxes

    from msotq.cli import main

    data, boxes, motion = tmp_path / "scans", room_boxes(), Motion(rest_s=0.0, speed_scale=0.5)
    data.mkdir()
    n_nan = 0
    for k in range(5):
        scan, _ = make_scan(motion, 0.1 * k, boxes, n_azimuth=180)
        rec = np.zeros(len(scan), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("t", "<f4")])
        rec["x"], rec["y"], rec["z"] = scan.points_m.T
        rec["t"] = scan.time_offset_s
        rec["x"][k::7] = np.nan
        n_nan += int(np.isnan(rec["x"]).sum())
        write_pcd_record(data / f"{k:06d}.pcd", rec)
    (data / "times.txt").write_text("".join(f"{0.1 * k:.1f}\n" for k in range(5)))
    with caplog.at_level(logging.WARNING):
        assert main(["slam", str(data), "--mode", "lo", "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    warned = [r.getMessage() for r in caplog.records if "non-finite" in r.getMessage()]
    assert len(warned) == 1 and "000000.pcd" in warned[0]
    stats = json.loads((tmp_path / "out" / "stats.json").read_text())
    assert stats["nan_points_dropped"] == n_nan and stats["n_poses"] == 5
    assert stats["lidar_time"]["field"] == "t" and stats["lidar_time"]["per_point_time"] is True
