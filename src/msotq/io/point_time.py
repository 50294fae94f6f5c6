"""Per-point time in LiDAR clouds: which field holds it, its unit, and whether it is absolute.
Drivers disagree (Ouster `t` uint32 ns, Livox `offset_time`/`timestamp`, Hesai `timestamp` absolute
s, Velodyne `time` float32 s), so one sweep decides: the unit that makes its span a plausible sweep.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msotq.errors import DataError

TIME_FIELD_NAMES = ("t", "time", "timestamp", "offset_time", "time_offset", "time_stamp", "scalar_time")
TIME_UNITS_S = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
SWEEP_SPAN_S = (2e-3, 2.0)  # a sweep lasts longer than 2 ms and at most 2 s


@dataclass(frozen=True)
class TimeEncoding:
    """How one source's per-point times are written."""

    field: str | None  # None: the cloud has no time field; every point gets the scan stamp
    unit_s: float  # seconds per raw unit
    absolute: bool  # raw values are absolute stamps, not offsets from the scan stamp

    def as_stats(self) -> dict:
        """The entry `stats.json` carries under `lidar_time`."""
        if self.field is None:
            return {"field": None, "per_point_time": False, "deskew": "none: every point at the scan stamp"}
        return {"field": self.field, "per_point_time": True, "unit_s": self.unit_s, "absolute": self.absolute}


NO_TIME = TimeEncoding(None, 1.0, False)


def time_field_of(names: tuple[str, ...] | list[str], time_field: str | None = None,
                  where: str = "cloud") -> str | None:
    """The per-point time field among `names`: `time_field` if given (a DataError if absent), else
    the first of TIME_FIELD_NAMES present, else None."""
    if time_field is not None:
        if time_field not in names:
            raise DataError(f"{where}: no field '{time_field}' (fields: {', '.join(names)})")
        return time_field
    return next((n for n in TIME_FIELD_NAMES if n in names), None)


def infer_unit_s(raw: np.ndarray, is_float: bool) -> float:
    """The unit that makes the sweep's time span a plausible sweep (2 ms .. 2 s); a constant
    field falls back to s for floats, ns for integers."""
    span = float(np.max(raw) - np.min(raw)) if raw.size else 0.0
    lo, hi = SWEEP_SPAN_S
    for unit in (1.0, 1e-3, 1e-6, 1e-9):
        if lo < span * unit <= hi:
            return unit
    return 1.0 if is_float else 1e-9


def encoding_from_times(field: str, raw: np.ndarray, is_float: bool, scan_stamp_s: float,
                        time_unit: str | None = None) -> TimeEncoding:
    """The unit (or `time_unit`: s, ms, us, ns) and reference of one sweep's times; absolute when
    the values (in that unit) lie nearer the scan stamp than zero."""
    vals = np.asarray(raw, dtype=np.float64).reshape(-1)
    vals = vals[np.isfinite(vals)]
    if time_unit is not None:
        if time_unit not in TIME_UNITS_S:
            raise DataError(f"time_unit: expected one of {', '.join(TIME_UNITS_S)}, got {time_unit!r}")
        unit = TIME_UNITS_S[time_unit]
    else:
        unit = infer_unit_s(vals, is_float)
    med = float(np.median(vals)) * unit if vals.size else 0.0
    return TimeEncoding(field, unit, abs(med - scan_stamp_s) < abs(med))


def absolute_times_s(raw: np.ndarray | None, enc: TimeEncoding, scan_stamp_s: float, n: int) -> np.ndarray:
    """Each point's absolute time in seconds (the scan stamp for every point without a field)."""
    if enc.field is None or raw is None:
        return np.full(n, scan_stamp_s)
    t = np.asarray(raw, dtype=np.float64).reshape(-1) * enc.unit_s
    return t if enc.absolute else t + scan_stamp_s
