"""Ouster pcap + metadata JSON and ouster-ros packet bags, on a committed snippet of real packets
(ouster-sdk's tests/pcaps, BSD-3: see tests/data/ouster/LICENSE)."""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from pcap_files import udp_payloads, write_pcap  # noqa: E402

from msotq.cli import main  # noqa: E402
from msotq.errors import DataError  # noqa: E402
from msotq.io import detect_format, open_dataset  # noqa: E402

pytest.importorskip("ouster.sdk.core", reason="ouster-sdk: `make venv` installs it (with --no-deps)")

DATA = Path(__file__).parent / "data" / "ouster"
PCAP = DATA / "OS-1-32-G_v2.1.1_1024x10_every4th.pcap"  # an OS-1-32 sweep, every 4th of its 64 packets
META = PCAP.with_suffix(".json")
BEAMS, COLS_PER_PACKET, W = 32, 16, 1024
COL_BYTES = 16 + BEAMS * 12 + 4  # LEGACY profile: column header, 12-byte pixels, status word


def legacy_columns(payload: bytes):
    """(column timestamps ns, ranges mm (16 x 32), column valid) of one LEGACY packet, by the
    published packet layout: read here without ouster-sdk, to check the loader against."""
    ts, rng, ok = [], [], []
    for c in range(COLS_PER_PACKET):
        col = payload[c * COL_BYTES:(c + 1) * COL_BYTES]
        ts.append(struct.unpack("<Q", col[:8])[0])
        px = np.frombuffer(col[16:16 + BEAMS * 12], dtype="<u4").reshape(BEAMS, 3)
        rng.append(px[:, 0] & 0xFFFFF)
        ok.append(struct.unpack("<I", col[-4:])[0] == 0xFFFFFFFF)
    return np.array(ts, np.int64), np.array(rng), np.array(ok)


def _reference():
    cols = [legacy_columns(p) for _, p in udp_payloads(PCAP)]
    ts = np.concatenate([c[0] for c in cols])
    rng = np.concatenate([c[1] for c in cols])
    ok = np.concatenate([c[2] for c in cols])
    return ts[ok], rng[ok]


def test_ouster_pcap_snippet_reads_with_per_point_column_times():
    assert detect_format(PCAP) == "ouster_pcap"  # its metadata JSON lies beside it
    ds = open_dataset(PCAP)
    scans = list(ds.lidar_scans())
    assert len(scans) == len(ds) == 1
    s = scans[0]
    ts, rng = _reference()
    assert len(s) == int((rng > 0).sum())  # every return of the 256 columns, no more
    assert np.isfinite(s.points_m).all() and np.isfinite(s.time_offset_s).all()
    # each point carries its column's timestamp: never decreasing, spanning the kept part of the sweep
    assert np.all(np.diff(s.time_offset_s) >= 0)
    np.testing.assert_allclose(np.unique(s.time_offset_s), np.unique((ts - ts.min())[(rng > 0).any(axis=1)]) * 1e-9,
                               atol=1e-12)
    assert s.stamp_s == pytest.approx(ts.min() * 1e-9, abs=1e-9)
    assert 0.09 < s.time_offset_s.max() < 0.1  # columns 0..975 of a 10 Hz sweep: 61/64 of 0.1 s
    # point norms are the measured ranges, to the 16 mm beam offset and the 36 mm lidar-to-sensor shift
    d = np.linalg.norm(s.points_m, axis=1) - np.sort(rng[rng > 0] * 1e-3)[np.argsort(np.argsort(
        np.linalg.norm(s.points_m, axis=1)))]
    assert np.abs(d).max() < 0.06
    assert ds.stats["lidar_time"]["per_point_time"] is True and ds.stats["incomplete_scans"] == 1
    assert ds.stats["ouster"]["beams"] == BEAMS and ds.stats["ouster"]["columns"] == W


def test_slam_cli_reads_the_pcap_with_per_point_times(tmp_path):
    out = tmp_path / "out"
    assert main(["slam", str(PCAP), "--mode", "lo", "--out", str(out), "--no-progress"]) == 0
    stats = json.loads((out / "stats.json").read_text())
    assert stats["n_poses"] == 1 and stats["lidar_time"]["field"] == "column timestamp"
    assert stats["lidar_time"]["per_point_time"] is True


def test_metadata_is_found_beside_given_or_missing_with_one_clear_line(tmp_path, capsys):
    alone = tmp_path / "drive.pcap"
    alone.write_bytes(PCAP.read_bytes())
    with pytest.raises(DataError, match="no Ouster metadata JSON beside it") as e:
        open_dataset(alone)
    assert str(alone) in str(e.value) and "--metadata" in str(e.value)
    assert main(["slam", str(alone), "--mode", "lo", "--out", str(tmp_path / "o1"), "--no-progress"]) == 2
    ds = open_dataset(alone, metadata=META)
    assert len(next(ds.lidar_scans())) > 6000
    assert main(["slam", str(alone), "--mode", "lo", "--out", str(tmp_path / "o2"), "--no-progress",
                 "--metadata", str(META)]) == 0


def test_metadata_of_another_sensor_or_not_metadata_names_the_file(tmp_path):
    wrong = json.loads(META.read_text())
    wrong["data_format"]["pixels_per_column"] = 64
    wrong["beam_altitude_angles"] *= 2
    wrong["beam_azimuth_angles"] *= 2
    (tmp_path / "os64.json").write_text(json.dumps(wrong))
    with pytest.raises(DataError, match="no UDP packet has the 12608 bytes") as e:
        open_dataset(PCAP, metadata=tmp_path / "os64.json")
    assert "os64.json" in str(e.value) and "6464 B" in str(e.value)
    (tmp_path / "junk.json").write_text('{"hello": 1}')
    with pytest.raises(DataError, match="not valid Ouster sensor metadata") as e:
        open_dataset(PCAP, metadata=tmp_path / "junk.json")
    assert "junk.json" in str(e.value)


def test_truncated_pcap_keeps_what_came_then_one_clear_line(tmp_path):
    """A capture cut mid-packet: the sweep so far is read, then a DataError names the byte; the
    CLI writes the pose it computed and exits 2."""
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(PCAP.read_bytes()[:-1000])
    (tmp_path / "cut.json").write_text(META.read_text())
    ds = open_dataset(cut)
    got = []
    with pytest.raises(DataError, match="truncated at byte") as e:
        for scan in ds.lidar_scans():
            got.append(scan)
    assert str(cut) in str(e.value) and "1 scans" in str(e.value)
    ts, rng = _reference()
    assert len(got) == 1 and len(got[0]) == int((rng[:-COLS_PER_PACKET] > 0).sum())  # 15 of 16 packets
    out = tmp_path / "out"
    assert main(["slam", str(cut), "--mode", "lo", "--out", str(out), "--no-progress"]) == 2
    stats = json.loads((out / "stats.json").read_text())
    assert stats["n_poses"] == 1 and "truncated at byte" in stats["corrupt"]
    assert len((out / "trajectory.tum").read_text().split("\n")) >= 1


def _packet_bag(path: Path, frames: int) -> Path:
    """An ouster-ros (ROS 1) packet bag: the snippet's packets `frames` times, each copy one frame
    later (frame id + 1, column stamps + 0.1 s), and the metadata on its String topic."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg("uint8[] buf", "ouster_ros/msg/PacketMsg"))
    Packet, String = ts.types["ouster_ros/msg/PacketMsg"], ts.types["std_msgs/msg/String"]
    payloads = [p for _, p in udp_payloads(PCAP)]
    with Writer(path) as w:
        meta = w.add_connection("/os_node/metadata", "std_msgs/msg/String", typestore=ts)
        lidar = w.add_connection("/os_node/lidar_packets", "ouster_ros/msg/PacketMsg", typestore=ts)
        w.write(meta, 1, ts.serialize_ros1(String(data=META.read_text()), "std_msgs/msg/String"))
        for f in range(frames):
            for k, p in enumerate(payloads):
                buf = bytearray(p)
                for c in range(COLS_PER_PACKET):
                    o = c * COL_BYTES
                    stamp, mid, fid = struct.unpack("<QHH", buf[o:o + 12])
                    buf[o:o + 12] = struct.pack("<QHH", stamp + f * 100_000_000, mid, fid + f)
                msg = Packet(buf=np.frombuffer(bytes(buf), np.uint8))
                w.write(lidar, 10 + f * 1000 + k, ts.serialize_ros1(msg, "ouster_ros/msg/PacketMsg"))
    return path


def test_ouster_packet_bag_gives_the_same_scans_as_the_pcap(tmp_path):
    bag = _packet_bag(tmp_path / "ouster.bag", frames=2)
    ds = open_dataset(bag)
    assert ds.format_name == "ouster" and len(ds) == 2
    scans = list(ds.lidar_scans())
    ref = next(open_dataset(PCAP).lidar_scans())
    assert len(scans) == 2
    for k, s in enumerate(scans):
        np.testing.assert_array_equal(s.points_m, ref.points_m)
        np.testing.assert_allclose(s.time_offset_s, ref.time_offset_s, atol=1e-12)
        assert s.stamp_s == pytest.approx(ref.stamp_s + 0.1 * k, abs=1e-9)
