"""The one interface every dataset loader offers, whatever the file format underneath.

A `Dataset` streams typed messages from `msotq.types` in time order (`events()`), or one
kind at a time; `ds[i]` gives the i-th LiDAR scan as (points N x 3, per-point time offsets
in seconds), kiss-icp style. Ground truth (`ground_truth()`) is for evaluation only.
"""

from __future__ import annotations

import heapq
import itertools
import logging
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Union

import numpy as np

from msotq.calibration import Calibration
from msotq.types import ImuBatch, ImuSample, LidarScan, RgbdFrame, StereoPair, Trajectory

log = logging.getLogger(__name__)

Event = Union[LidarScan, ImuSample, StereoPair, RgbdFrame]
SENSORS = frozenset({"lidar", "imu", "stereo", "rgbd"})
IMU_GAP_REPORT_S = 0.5  # IMU gaps over 0.5 s are reported in the loader's stats


def event_stamp_s(ev: Event) -> float:
    """When an event becomes available: a LiDAR sweep at its end, everything else at its stamp."""
    return ev.end_stamp_s if isinstance(ev, LidarScan) else float(ev.stamp_s)


def new_stats() -> dict:
    return {
        "nan_points_dropped": 0,   # non-finite points removed from scans
        "backwards_skipped": 0,    # messages whose stamp went back in time, skipped
        "imu_gaps": [],            # [(start_stamp_s, gap_s)] for gaps over IMU_GAP_REPORT_S
        "imu_gap_max_s": 0.0,
        "corrupt": None,           # a message naming the file when reading stopped early
    }


def finite_points(points_m: np.ndarray, *others: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], int]:
    """Drop rows with a non-finite coordinate; returns (points, others filtered alike, dropped count)."""
    # A row sum is finite exactly when its three coordinates are (no float32 value overflows it),
    # and one contiguous reduction is several times faster than isfinite().all(axis=1).
    keep = np.isfinite(points_m.sum(axis=1))
    dropped = int(keep.shape[0] - np.count_nonzero(keep))
    if dropped == 0:
        return points_m, list(others), 0
    return points_m[keep], [o[keep] for o in others], dropped


def record_imu_gaps(stats: dict, stamps_s: np.ndarray, threshold_s: float = IMU_GAP_REPORT_S) -> None:
    if stamps_s.shape[0] < 2:
        return
    dt = np.diff(stamps_s)
    stats["imu_gap_max_s"] = max(float(stats["imu_gap_max_s"]), float(dt.max()))
    for i in np.flatnonzero(dt > threshold_s):
        stats["imu_gaps"].append((float(stamps_s[i]), float(dt[i])))


def nearest_pairs(stamps_a: np.ndarray, stamps_b: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one (i_a, i_b) of stamps within `tol` (same unit), closest pairs first, as TUM's
    `associate.py` does; pairs come in a's order."""
    a, b = np.asarray(stamps_a), np.asarray(stamps_b)
    order = np.argsort(b, kind="stable")
    sb = b[order]
    lo, hi = np.searchsorted(sb, a - tol, "left"), np.searchsorted(sb, a + tol, "right")
    cand = [(abs(int(sb[k]) - int(a[i])) if a.dtype.kind == "i" else abs(float(sb[k]) - float(a[i])), i, k)
            for i in range(a.shape[0]) for k in range(int(lo[i]), int(hi[i]))]
    match = np.full(a.shape[0], -1)
    used = np.zeros(b.shape[0], dtype=bool)
    for _, i, k in sorted(cand):
        if match[i] < 0 and not used[k]:
            match[i], used[k] = k, True
    ia = np.flatnonzero(match >= 0)
    return ia, order[match[ia]]


def files_present(rows: list[tuple], stats: dict, what: str) -> list[tuple]:
    """The rows (stamp, file, file, ...) whose files all exist. The missing ones are counted in
    `stats['images_missing']` and named once in a warning; their rows are skipped."""
    kept, missing, first = [], 0, None
    for row in rows:
        gone = [f for f in row[1:] if not Path(f).is_file()]
        if gone:
            missing += len(gone)
            first = first or gone[0]
        else:
            kept.append(row)
    stats["images_missing"] = stats.get("images_missing", 0) + missing
    if missing:
        log.warning("%s: %s listed but missing; %d such files, their %d frames skipped",
                    first, what, missing, len(rows) - len(kept))
    return kept


class MonotonicFilter:
    """Per-stream check that stamps never go back; counts what it rejects in `stats`."""

    def __init__(self, stats: dict) -> None:
        self._stats = stats
        self._last: dict[str, float] = {}

    def accept(self, stream: str, stamp_s: float) -> bool:
        last = self._last.get(stream)
        if last is not None and stamp_s < last:
            self._stats["backwards_skipped"] += 1
            return False
        self._last[stream] = stamp_s
        return True


def time_ordered(events: Iterable[Event], horizon_s: float) -> Iterator[Event]:
    """Re-order a nearly ordered stream (e.g. a bag in log order) by `event_stamp_s`: an event is released
    once a later one is `horizon_s` past it, so disorder within the horizon comes out sorted."""
    heap: list[tuple[float, int, Event]] = []
    counter = itertools.count()
    newest = -np.inf
    try:
        for ev in events:
            t = event_stamp_s(ev)
            newest = max(newest, t)
            heapq.heappush(heap, (t, next(counter), ev))
            while heap and heap[0][0] <= newest - horizon_s:
                yield heapq.heappop(heap)[2]
    except Exception:
        # The source broke (a damaged bag): hand out what it gave before passing the error on.
        while heap:
            yield heapq.heappop(heap)[2]
        raise
    while heap:
        yield heapq.heappop(heap)[2]


class Dataset(ABC):
    """A recording: its sensors, calibration, message streams and (maybe) ground truth."""

    format_name: str = "dataset"

    def __init__(self, path: str | Path, calibration: Calibration, sensors: Iterable[str]) -> None:
        self.path = Path(path)
        self.calibration = calibration
        self.sensors: frozenset[str] = frozenset(sensors)
        unknown = self.sensors - SENSORS
        if unknown:
            raise ValueError(f"Dataset: unknown sensors {sorted(unknown)}; expected a subset of {sorted(SENSORS)}")
        self.stats: dict = new_stats()
        # What ground_truth() describes: poses of the frame T_base_gt in the base (a Leica prism
        # on EuRoC); positions only when it has no orientation.
        self.T_base_gt: np.ndarray = np.eye(4)
        self.gt_positions_only: bool = False

    # Streams. Loaders override the ones their format has.
    def lidar_scans(self) -> Iterator[LidarScan]:
        """Sweeps in time order, in the lidar frame; `stamp_s` is the sweep start."""
        return iter(())

    def imu(self) -> ImuBatch:
        """All IMU samples (imu frame), in time order."""
        return ImuBatch.empty()

    def stereo_frames(self) -> Iterator[StereoPair]:
        """Rectified stereo pairs in time order (intrinsics: `calibration.cam_left`)."""
        return iter(())

    def rgbd_frames(self) -> Iterator[RgbdFrame]:
        return iter(())

    def ground_truth(self) -> Trajectory | None:
        """T_world_base (or T_world_gt, see `T_base_gt`) at the ground-truth stamps. EVALUATION ONLY."""
        return None

    def events(self) -> Iterator[Event]:
        """Every message in time order; a LidarScan comes at its sweep end time."""
        imu = self.imu()
        imu_events = (ImuSample(float(t), g, a) for t, g, a in zip(imu.stamp_s, imu.gyro_radps, imu.accel_mps2))
        yield from heapq.merge(self.lidar_scans(), imu_events, self.stereo_frames(), self.rgbd_frames(),
                               key=event_stamp_s)

    # kiss-icp style random access to LiDAR scans (stereo frames when there is no LiDAR).
    @abstractmethod
    def __len__(self) -> int: ...

    def scan(self, i: int) -> LidarScan:
        """The i-th LiDAR scan. Loaders with random-access files override this; here a stream
        is kept open so that reading scans in order (as kiss-icp's pipeline does) is one pass."""
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"{self.path}: scan {i} out of range (0..{n - 1})")
        i %= n
        cursor = getattr(self, "_scan_cursor", None)
        if cursor is None or cursor[0] > i:
            cursor = [0, self.lidar_scans()]
        skip = i - cursor[0]
        try:
            s = next(itertools.islice(cursor[1], skip, None))
        except StopIteration:
            # fewer scans than the header count (skipped backwards messages)
            self._scan_cursor = None
            raise IndexError(f"{self.path}: scan {i} not available ({cursor[0] + skip} read)") from None
        cursor[0] = i + 1
        self._scan_cursor = cursor
        return s

    def __getitem__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(points N x 3 in the lidar frame, per-point time since the sweep start in seconds)."""
        s = self.scan(i)
        return s.points_m, s.time_offset_s

    def close(self) -> None:
        """Release open files (bags keep a reader open); the dataset can be re-opened by iterating."""

    def __enter__(self) -> "Dataset":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, sensors={sorted(self.sensors)}, n={len(self)})"
