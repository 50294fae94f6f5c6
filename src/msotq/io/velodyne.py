"""Velodyne pcaps (VLP-16, VLP-32C, HDL-32E/64E, VLS-128, ...) via velodyne-decoder: one scan a turn,
a point's time the capture clock plus its firing's offset; the model from the factory byte unless given.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from msotq.calibration import Calibration
from msotq.errors import DataError
from msotq.io.base import Dataset, finite_points
from msotq.io.pcap_file import VELODYNE_PACKET_BYTES, inspect_pcap
from msotq.types import LidarScan

VELODYNE_DECODER = "velodyne-decoder>=3.0,<4"
FIRING_TIME = {"field": "firing time", "per_point_time": True, "unit_s": 1.0, "absolute": False}


def _decoder():  # noqa: ANN202 - the velodyne_decoder module, imported lazily (compiled, optional here)
    try:
        import velodyne_decoder as vd
    except ImportError as e:
        raise DataError(f"reading Velodyne pcaps needs velodyne-decoder, which is not installed ({e}); "
                        f"install it with `pip install '{VELODYNE_DECODER}'`") from e
    return vd


class VelodynePcap(Dataset):
    """A pcap of Velodyne data packets (1206-byte UDP payloads; position packets are skipped)."""

    format_name = "velodyne_pcap"

    def __init__(self, path: str | Path, *, model: str | None = None) -> None:
        self._vd = vd = _decoder()
        p = Path(path)
        azimuths: list[int] = []  # of each data packet's first block, in 0.01 deg

        def first_azimuth(size: int, head: bytes) -> None:
            if size == VELODYNE_PACKET_BYTES and len(head) >= 4:
                azimuths.append(int.from_bytes(head[2:4], "little"))

        self._layout = inspect_pcap(p, first_azimuth)
        az = np.asarray(azimuths)
        self._turns = int(np.count_nonzero(az[1:] + 18000 < az[:-1]))  # the azimuth wraps past 360 deg
        n_packets = self._layout.udp_sizes.get(VELODYNE_PACKET_BYTES, 0)
        if n_packets == 0:
            seen = ", ".join(f"{s} B x {k}" for s, k in self._layout.udp_sizes.most_common(3)) or "none"
            raise DataError(f"{p}: no Velodyne data packet ({VELODYNE_PACKET_BYTES}-byte UDP payload) in the "
                            f"capture (seen: {seen})")
        self._model = None
        if model is not None:
            names = list(vd.Model.__members__)
            if model not in names:
                raise DataError(f"velodyne model: expected one of {', '.join(names)}, got {model!r}")
            self._model = vd.Model.__members__[model]
        cal_path = p.parent / "calibration.yaml"
        super().__init__(p, Calibration.load_yaml(cal_path) if cal_path.is_file() else Calibration(), {"lidar"})
        self.stats["lidar_time"] = dict(FIRING_TIME)
        self.stats["velodyne_packets"] = n_packets

    def __len__(self) -> int:
        """Turns in the capture (a partial first or last turn counts)."""
        return self._turns + 1

    def lidar_scans(self) -> Iterator[LidarScan]:
        vd = self._vd
        cfg = vd.Config(model=self._model) if self._model is not None else vd.Config()
        n_scans, last_s = 0, float("nan")
        try:
            for stamp, cloud in vd.read_pcap(str(self.path), cfg):
                scan = self._scan(float(stamp.host), np.asarray(cloud))
                if scan is not None:
                    n_scans, last_s = n_scans + 1, scan.end_stamp_s
                    yield scan
        except (ValueError, RuntimeError) as e:  # a model the packets do not name, a broken HDL-64E calibration
            raise DataError(f"{self.path}: cannot decode the Velodyne packets ({e}); give the model "
                            f"(one of {', '.join(vd.Model.__members__)})") from e
        if self._layout.truncated:
            note = f"{self._layout.truncated}; {n_scans} scans up to {last_s:.3f} s were read, then reading stopped"
            self.stats["corrupt"] = note
            raise DataError(note)

    def _scan(self, stamp_s: float, cloud: np.ndarray) -> LidarScan | None:
        if cloud.shape[0] == 0:
            return None
        F = self._vd.PointField
        pts, (inten, t_rel, ring), dropped = finite_points(
            cloud[:, [F.x, F.y, F.z]].astype(np.float64), cloud[:, F.intensity].astype(np.float32),
            cloud[:, F.time].astype(np.float64), cloud[:, F.ring].astype(np.uint16))
        self.stats["nan_points_dropped"] += dropped
        t_abs = stamp_s + t_rel
        start = float(t_abs.min())
        return LidarScan(start, pts, inten, t_abs - start, ring, "lidar")
