"""Ouster UDP packets (a pcap with its metadata JSON, or an ouster-ros `PacketMsg` bag) decoded with
ouster-sdk: a point's time is its column's timestamp, points come column by column, missing columns
are left out (`stats["incomplete_scans"]`), range-0 pixels are no points; first return only.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from msotq.calibration import Calibration
from msotq.errors import DataError
from msotq.io.base import Dataset
from msotq.io.pcap_file import PcapLayout, inspect_pcap
from msotq.io.rosbag import RosbagDataset
from msotq.types import LidarScan

log = logging.getLogger(__name__)

OUSTER_SDK = "ouster-sdk>=1.0,<2"
COLUMN_TIME = {"field": "column timestamp", "per_point_time": True, "unit_s": 1e-9, "absolute": True}


def _sdk():  # noqa: ANN202 - the ouster.sdk.core module, imported lazily (a large optional package)
    try:
        import ouster.sdk.core as core
    except ImportError as e:
        raise DataError(f"reading Ouster packets needs ouster-sdk, which is not installed ({e}); install it with "
                        f"`pip install --no-deps '{OUSTER_SDK}'` (its pinned rosbags clashes with ours)") from e
    return core


def find_metadata(pcap: Path, metadata: str | Path | None = None) -> Path | None:
    """The sensor metadata JSON of `pcap`: `metadata` if given, else `<stem>.json` or
    `<stem>_metadata.json` beside it, else the folder's only `.json`; None when there is none."""
    if metadata is not None:
        m = Path(metadata)
        if not m.is_file():
            raise DataError(f"{m}: no such metadata file; expected the Ouster sensor metadata JSON")
        return m
    for cand in (pcap.with_suffix(".json"), pcap.parent / f"{pcap.stem}_metadata.json"):
        if cand.is_file():
            return cand
    others = sorted(pcap.parent.glob("*.json"))
    return others[0] if len(others) == 1 else None


def is_ouster_packet_bag(topics: dict[str, tuple[str, int]]) -> bool:
    """The bag holds ouster-ros lidar packets (and no PointCloud2 to read instead)."""
    return any(m.endswith("/PacketMsg") and "lidar" in t for t, (m, _) in topics.items())


class OusterDataset(Dataset):
    """An Ouster pcap (with its metadata JSON) or an ouster-ros packet bag."""

    format_name = "ouster"

    def __init__(self, path: str | Path, *, metadata: str | Path | None = None,
                 bag: RosbagDataset | None = None) -> None:
        core = self._core = _sdk()
        p = Path(path)
        self._bag, self._layout = bag, None
        if bag is None:
            meta_path = find_metadata(p, metadata)
            if meta_path is None:
                raise DataError(f"{p}: no Ouster metadata JSON beside it (looked for {p.stem}.json, "
                                f"{p.stem}_metadata.json or a single .json); give it with --metadata FILE.json")
            self._meta_where, text = str(meta_path), meta_path.read_text(errors="replace")
        else:
            self._lidar_topic = next(t for t, (m, _) in bag.topics.items() if m.endswith("/PacketMsg") and "lidar" in t)
            self._meta_where, text = self._bag_metadata(bag, metadata)
        try:
            self._info = core.SensorInfo(text)
        except Exception as e:  # the sdk raises RuntimeError/ValueError with the schema errors
            first = str(e).strip().splitlines()
            raise DataError(f"{self._meta_where}: not valid Ouster sensor metadata "
                            f"({' '.join(first[:4]) if first else type(e).__name__})") from e
        fmt = self._info.format
        self._legacy = "LEGACY" in str(fmt.udp_profile_lidar)
        self._pf = core.PacketFormat(self._info)
        self._lut = core.XYZLut(self._info)
        self._packets_per_frame = max(1, int(np.ceil(fmt.columns_per_frame / fmt.columns_per_packet)))
        cal_path = p.parent / "calibration.yaml"
        super().__init__(p, Calibration.load_yaml(cal_path) if cal_path.is_file() else Calibration(), {"lidar"})
        self.stats["lidar_time"] = dict(COLUMN_TIME)
        self.stats["ouster"] = {"product": str(self._info.prod_line), "serial": str(self._info.sn),
                                "firmware": str(self._info.fw_rev), "profile": str(fmt.udp_profile_lidar),
                                "columns": int(fmt.columns_per_frame), "beams": int(fmt.pixels_per_column)}
        self.stats["incomplete_scans"] = 0
        self.stats["invalid_packets"] = 0
        if bag is None:
            self._layout, self._n_frames = self._inspect(p)
            self._check_packet_sizes(self._layout)
        else:
            self._n_frames = self._estimate_bag_frames()

    def _frame_id(self, payload: bytes) -> int:
        """The frame id of a lidar packet (LEGACY: in each column's header; else in the packet header)."""
        at = 10 if self._legacy else 2
        return int.from_bytes(payload[at:at + 2], "little")

    def _inspect(self, p: Path) -> tuple[PcapLayout, int]:
        size, frames, last = int(self._pf.lidar_packet_size), 0, None

        def count_frames(n: int, head: bytes) -> None:
            nonlocal frames, last
            if n == size:
                fid = self._frame_id(head)
                frames += fid != last
                last = fid

        layout = inspect_pcap(p, count_frames)
        return layout, frames

    def _estimate_bag_frames(self) -> int:
        """Lidar messages over the packets a frame has at the bag's start (lost packets make it fewer
        than the metadata says)."""
        assert self._bag is not None
        n = self._bag.topics[self._lidar_topic][1]
        fids: list[int] = []
        seen: set[int] = set()
        gen = self._bag.messages([self._lidar_topic])
        for _, msg in gen:
            fids.append(self._frame_id(bytes(np.asarray(msg.buf[:16], np.uint8))))  # type: ignore[attr-defined]
            seen.add(fids[-1])
            if len(seen) == 3 or len(fids) > 3 * self._packets_per_frame:
                break
        else:
            return len(seen)  # the whole bag was read: the count is exact
        gen.close()
        order = list(dict.fromkeys(fids))
        per_frame = fids.count(order[1]) if len(order) == 3 else self._packets_per_frame
        return int(np.ceil(n / max(1, per_frame)))

    def _bag_metadata(self, bag: RosbagDataset, metadata: str | Path | None) -> tuple[str, str]:
        if metadata is not None:
            m = Path(metadata)
            if not m.is_file():
                raise DataError(f"{m}: no such metadata file; expected the Ouster sensor metadata JSON")
            return str(m), m.read_text(errors="replace")
        meta_topics = [t for t, (m, _) in bag.topics.items() if m.endswith("/String") and "metadata" in t]
        if not meta_topics:
            raise DataError(f"{bag.path}: an Ouster packet bag without a metadata topic (std_msgs/String); "
                            f"give the sensor metadata JSON with --metadata FILE.json")
        for _, msg in bag.messages(meta_topics[:1]):
            return f"{bag.path}: topic {meta_topics[0]}", str(msg.data)  # type: ignore[attr-defined]
        raise DataError(f"{bag.path}: topic {meta_topics[0]} has no message; give --metadata FILE.json")

    def _check_packet_sizes(self, layout: PcapLayout) -> None:
        want = int(self._pf.lidar_packet_size)
        if layout.udp_sizes and not layout.udp_sizes.get(want):
            seen = ", ".join(f"{size} B x {k}" for size, k in layout.udp_sizes.most_common(3))
            raise DataError(f"{layout.path}: no UDP packet has the {want} bytes that {self._meta_where} "
                            f"({self.stats['ouster']['profile']}, {self.stats['ouster']['columns']} x "
                            f"{self.stats['ouster']['beams']}) gives a lidar packet (seen: {seen}); expected the "
                            f"metadata of the sensor that recorded it")

    def __len__(self) -> int:
        """Scans in the recording: its frame ids counted (pcap), or estimated from the packet count (bag)."""
        return self._n_frames

    def _packets(self) -> Iterator[object]:
        core = self._core
        if self._bag is None:
            from ouster.sdk.pcap import PcapPacketSource

            src = PcapPacketSource(str(self.path), meta=[self._meta_where])
            try:
                for _, packet in src:
                    if isinstance(packet, core.LidarPacket):
                        yield packet
            finally:
                src.close()
            return
        size = int(self._pf.lidar_packet_size)
        for _, msg in self._bag.messages([self._lidar_topic]):
            buf = np.asarray(msg.buf, dtype=np.uint8)  # type: ignore[attr-defined]
            if buf.shape[0] not in (size, size + 1):  # older ouster-ros bags carry one extra byte
                self.stats["invalid_packets"] += 1
                continue
            packet = core.LidarPacket(self._pf)
            packet.buf[:] = buf[:size]
            if packet.validate(self._info) != core.PacketValidationFailure.NONE:
                self.stats["invalid_packets"] += 1
                continue
            yield packet

    def lidar_scans(self) -> Iterator[LidarScan]:
        core = self._core
        batcher = core.FrameBatcher(self._info)
        frame, pending = core.LidarFrame(self._info), False
        n_scans, last_s = 0, float("nan")
        for packet in self._packets():
            pending = True
            if batcher.batch(packet, frame):
                scan = self._scan(frame)
                frame, pending = core.LidarFrame(self._info), False
                if scan is not None:
                    n_scans, last_s = n_scans + 1, scan.end_stamp_s
                    yield scan
        if pending:  # the recording ends inside a scan: keep the columns that came
            scan = self._scan(frame)
            if scan is not None:
                n_scans, last_s = n_scans + 1, scan.end_stamp_s
                yield scan
        if self._layout is not None and self._layout.truncated:
            note = f"{self._layout.truncated}; {n_scans} scans up to {last_s:.3f} s were read, then reading stopped"
            self.stats["corrupt"] = note
            raise DataError(note)

    def _scan(self, frame: object) -> LidarScan | None:
        core = self._core
        ts = np.asarray(frame.timestamp, dtype=np.int64)  # type: ignore[attr-defined]
        cols = np.flatnonzero((np.asarray(frame.status) & 1).astype(bool) & (ts > 0))  # type: ignore[attr-defined]
        if cols.size == 0:
            return None
        h = int(self._info.format.pixels_per_column)
        if cols.size < ts.shape[0]:
            if not self.stats["incomplete_scans"]:
                log.warning(f"{self.path}: a scan lacks {ts.shape[0] - cols.size} of {ts.shape[0]} columns (lost "
                            f"packets or a cut recording); read without them, counted in stats incomplete_scans")
            self.stats["incomplete_scans"] += 1
        names = set(str(f) for f in frame.fields)  # type: ignore[attr-defined]
        rng = np.asarray(frame.field(core.ChanField.RANGE))[:, cols].T.reshape(-1)  # type: ignore[attr-defined]
        xyz = np.asarray(self._lut(frame))[:, cols].transpose(1, 0, 2).reshape(-1, 3)
        inten_field = next((f for f in ("REFLECTIVITY", "SIGNAL") if f in names), None)
        inten = (np.asarray(frame.field(inten_field))[:, cols].T.reshape(-1).astype(np.float32)  # type: ignore[attr-defined]
                 if inten_field else np.zeros(rng.shape[0], np.float32))
        t_ns = np.repeat(ts[cols], h)
        ring = np.tile(np.arange(h, dtype=np.uint16), cols.size)
        keep = rng > 0
        t0 = int(ts[cols].min())
        return LidarScan(t0 * 1e-9, xyz[keep], inten[keep], (t_ns[keep] - t0) * 1e-9, ring[keep], "lidar")

    def close(self) -> None:
        if self._bag is not None:
            self._bag.close()

