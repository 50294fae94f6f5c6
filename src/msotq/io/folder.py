"""A folder of LiDAR scans, one `.pcd`, `.ply` or KITTI `.bin` file each, sorted by name; stamps
from `times.txt`, else the index at `lidar_sweep_s`. The per-point time field and unit come from the
first scan (`msotq.io.point_time`); without one, offsets are 0 with a warning. `calibration.yaml` is used.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from msotq.calibration import Calibration
from msotq.errors import DataError
from msotq.io.base import Dataset, MonotonicFilter, finite_points
from msotq.io.kitti import read_velodyne_bin
from msotq.io.pcd import read_pcd_record
from msotq.io.ply import read_ply
from msotq.io.point_time import (NO_TIME, SWEEP_SPAN_S, TIME_FIELD_NAMES, TimeEncoding, absolute_times_s,
                                 encoding_from_times, time_field_of)
from msotq.io.tum import read_times
from msotq.types import LidarScan

log = logging.getLogger(__name__)

SCAN_SUFFIXES = (".pcd", ".ply", ".bin")
_RING_FIELDS = ("ring", "line", "channel")


@dataclass(frozen=True)
class _ScanFile:
    points: np.ndarray  # (N, 3)
    intensity: np.ndarray  # (N,) float32
    ring: np.ndarray  # (N,) uint16
    fields: tuple[str, ...]
    columns: dict  # name -> (N,) array, for the time field

    def time(self, field: str) -> tuple[np.ndarray, bool]:
        col = self.columns[field]
        return col, bool(np.issubdtype(col.dtype, np.floating))


def read_scan_file(path: Path) -> _ScanFile:
    """One scan file of any supported kind, with its fields."""
    if path.suffix == ".bin":
        pts, inten = read_velodyne_bin(path)
        return _ScanFile(pts, inten, np.zeros(pts.shape[0], np.uint16), ("x", "y", "z", "intensity"), {})
    if path.suffix == ".ply":
        cloud = read_ply(path)
        n = cloud.points.shape[0]
        inten = cloud.intensity if cloud.intensity is not None else np.zeros(n, np.float32)
        cols = {}
        if cloud.time_field is not None:
            cols[cloud.time_field] = cloud.time if cloud.time_is_float else cloud.time.astype(np.int64)
        return _ScanFile(cloud.points, inten, np.zeros(n, np.uint16), cloud.fields, cols)
    rec = read_pcd_record(path)
    names = rec.dtype.names or ()
    pts = np.column_stack([rec["x"], rec["y"], rec["z"]]).astype(np.float64)
    n = pts.shape[0]
    inten = rec["intensity"].astype(np.float32) if "intensity" in names else np.zeros(n, np.float32)
    ring_name = next((r for r in _RING_FIELDS if r in names), None)
    ring = rec[ring_name].astype(np.uint16) if ring_name else np.zeros(n, np.uint16)
    cols = {f: rec[f] for f in TIME_FIELD_NAMES if f in names}
    return _ScanFile(pts, inten, ring, tuple(names), cols)


class ScanFolder(Dataset):
    format_name = "scan_folder"

    def __init__(self, path: str | Path, *, time_field: str | None = None, time_unit: str | None = None,
                 deskew: bool = True) -> None:
        root = Path(path)
        files = sorted(p for p in root.iterdir() if p.suffix in SCAN_SUFFIXES and p.is_file())
        if not files:
            raise DataError(f"{root}: no .pcd, .ply or .bin scans in the folder")
        kinds = {p.suffix for p in files}
        if len(kinds) > 1:
            raise DataError(f"{root}: {' and '.join(sorted(kinds))} files together; expected scans of one kind")
        cal_path = root / "calibration.yaml"
        calibration = Calibration.load_yaml(cal_path) if cal_path.is_file() else Calibration()
        super().__init__(root, calibration, {"lidar"})
        if (root / "times.txt").is_file():
            stamps = read_times(root / "times.txt")
            if stamps.shape[0] != len(files):
                raise DataError(f"{root / 'times.txt'}: {stamps.shape[0]} times for {len(files)} scans; "
                                f"expected one per scan")
        else:
            stamps = np.arange(len(files)) * calibration.lidar_sweep_s
        self._stamps_given = (root / "times.txt").is_file()
        mono = MonotonicFilter(self.stats)
        keep = [i for i in range(len(files)) if mono.accept("lidar", float(stamps[i]))]
        self._files = [files[i] for i in keep]
        self._stamps_s = stamps[keep]
        self._nan_warned = False
        self._enc = self._probe_time_encoding(time_field, time_unit, deskew)

    def _probe_time_encoding(self, time_field: str | None, time_unit: str | None, deskew: bool) -> TimeEncoding:
        """Decide the per-point time field and unit on the first scan."""
        first = self._files[0]
        sf = read_scan_file(first)
        field = time_field_of(sf.fields, time_field, str(first))
        if field is None:
            enc = NO_TIME
            if deskew:
                log.warning(f"{self.path}: the scans carry no per-point time ({first.name} has fields "
                            f"{', '.join(sf.fields)}; looked for {', '.join(TIME_FIELD_NAMES)}); every point is "
                            f"taken at the scan stamp and nothing is de-skewed")
        else:
            raw, is_float = sf.time(field)
            enc = encoding_from_times(field, raw, is_float, float(self._stamps_s[0]), time_unit)
            if not self._stamps_given:  # index stamps say nothing; an offset within a sweep stays under 2 s
                med_s = float(np.nanmedian(np.asarray(raw, dtype=np.float64))) * enc.unit_s if raw.size else 0.0
                enc = TimeEncoding(field, enc.unit_s, abs(med_s) > SWEEP_SPAN_S[1])
        self.stats["lidar_time"] = enc.as_stats()
        return enc

    def __len__(self) -> int:
        return len(self._files)

    def scan(self, i: int) -> LidarScan:
        f = self._files[i]
        sf = read_scan_file(f)
        n = sf.points.shape[0]
        stamp = float(self._stamps_s[i])
        raw = None
        if self._enc.field is not None:
            if self._enc.field not in sf.columns:
                raise DataError(f"{f}: no per-point time field '{self._enc.field}' (fields: {', '.join(sf.fields)}); "
                                f"expected the field the folder's first scan has")
            raw = sf.time(self._enc.field)[0]
        t_abs = absolute_times_s(raw, self._enc, stamp, n)
        pts, (inten, ring, t_abs), dropped = finite_points(sf.points, sf.intensity, sf.ring, t_abs)
        bad_t = ~np.isfinite(t_abs)
        if bad_t.any():
            dropped += int(bad_t.sum())
            pts, inten, ring, t_abs = pts[~bad_t], inten[~bad_t], ring[~bad_t], t_abs[~bad_t]
        if dropped:
            self.stats["nan_points_dropped"] += dropped
            if not self._nan_warned:
                self._nan_warned = True
                log.warning(f"{f}: {dropped} of {n} points have a non-finite coordinate or time; dropped "
                            f"(this and later scans' drops are counted in stats nan_points_dropped)")
        start = float(t_abs.min()) if t_abs.size else stamp
        return LidarScan(start, pts, inten, t_abs - start, ring, "lidar")

    def lidar_scans(self) -> Iterator[LidarScan]:
        for i in range(len(self)):
            yield self.scan(i)
