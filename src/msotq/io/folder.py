"""A folder of LiDAR scans, one `.pcd` or KITTI-style `.bin` file each, sorted by name.

Stamps come from `times.txt` (one per scan, seconds) when present, else from the scan index at
`lidar_sweep_s` (0.1 s). Files carry no per-point time, so offsets are zero (no de-skew).
A `calibration.yaml` in the folder is used when present.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from msotq.calibration import Calibration
from msotq.errors import DataError
from msotq.io.base import Dataset, MonotonicFilter, finite_points
from msotq.io.kitti import read_velodyne_bin
from msotq.io.pcd import read_pcd
from msotq.io.tum import read_times
from msotq.types import LidarScan


class ScanFolder(Dataset):
    format_name = "scan_folder"

    def __init__(self, path: str | Path) -> None:
        root = Path(path)
        files = sorted(p for p in root.iterdir() if p.suffix in (".pcd", ".bin") and p.is_file())
        if not files:
            raise DataError(f"{root}: no .pcd or .bin scans in the folder")
        kinds = {p.suffix for p in files}
        if len(kinds) > 1:
            raise DataError(f"{root}: both .pcd and .bin files; expected scans of one kind")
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
        mono = MonotonicFilter(self.stats)
        keep = [i for i in range(len(files)) if mono.accept("lidar", float(stamps[i]))]
        self._files = [files[i] for i in keep]
        self._stamps_s = stamps[keep]

    def __len__(self) -> int:
        return len(self._files)

    def scan(self, i: int) -> LidarScan:
        f = self._files[i]
        if f.suffix == ".bin":
            pts, inten = read_velodyne_bin(f)
        else:
            pts, maybe = read_pcd(f)
            inten = maybe if maybe is not None else np.zeros(pts.shape[0], np.float32)
        pts, (inten,), dropped = finite_points(pts, inten)
        self.stats["nan_points_dropped"] += dropped
        n = pts.shape[0]
        return LidarScan(float(self._stamps_s[i]), pts, inten, np.zeros(n), np.zeros(n, np.uint16), "lidar")

    def lidar_scans(self) -> Iterator[LidarScan]:
        for i in range(len(self)):
            yield self.scan(i)
