"""Velodyne pcap captures through velodyne-decoder, on VLP-16 packets built here from the
published packet layout (VLP-16 user manual: 12 blocks of 32 firings, 2 mm range units,
firings 2.304 us apart, sequences 55.296 us)."""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from pcap_files import write_pcap  # noqa: E402

from msotq.cli import main  # noqa: E402
from msotq.errors import DataError  # noqa: E402
from msotq.io import detect_format, open_dataset  # noqa: E402

pytest.importorskip("velodyne_decoder")

ELEVATION_DEG = [-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15]  # laser id 0..15
VERTICAL_OFFSET_MM = [11.2, -0.7, 9.7, -2.2, 8.1, -3.7, 6.6, -5.1, 5.1, -6.6, 3.7, -8.1, 2.2, -9.7, 0.7, -11.2]
SEQUENCE_S, SWEEP_S = 55.296e-6, 0.1  # 600 rpm
SEQ_PER_PACKET = 24  # 12 blocks of two firing sequences
PORT = 2368


def range_of_laser(laser: int) -> float:
    return 5.0 + 0.25 * laser  # each laser sees its own wall, so a point's laser is known from its range


def vlp16_packet(az_cdeg: float, t_us: int) -> bytes:
    step = 36000 * SEQUENCE_S / SWEEP_S  # azimuth advance per firing sequence, 0.01 deg
    out = bytearray()
    for b in range(12):
        out += b"\xff\xee" + struct.pack("<H", int(round(az_cdeg + 2 * b * step)) % 36000)
        for k in range(32):
            out += struct.pack("<HB", int(round(range_of_laser(k % 16) / 0.002)), 100)
    out += struct.pack("<IBB", t_us, 0x37, 0x22)  # stamp (us past the hour), strongest return, VLP-16
    return bytes(out)


def vlp16_capture(path: Path, n_packets: int, t0_s: float = 1_700_000_000.0) -> Path:
    dt = SEQ_PER_PACKET * SEQUENCE_S
    step = 36000 * dt / SWEEP_S
    recs = [(t0_s + k * dt, vlp16_packet(k * step, int(k * dt * 1e6))) for k in range(n_packets)]
    return write_pcap(path, recs, PORT)


N_PACKETS = 190  # 2.5 turns of 75.4 packets


def test_vlp16_capture_decodes_to_turns_with_firing_times(tmp_path):
    cap = vlp16_capture(tmp_path / "vlp16.pcap", N_PACKETS)
    assert detect_format(cap) == "velodyne_pcap"
    ds = open_dataset(cap)
    scans = list(ds.lidar_scans())
    assert len(scans) == len(ds) == 3  # two whole turns and the half turn the capture ends in
    assert sum(len(s) for s in scans) == N_PACKETS * 384  # every firing is a point, in exactly one scan
    elev_sorted = np.sort(ELEVATION_DEG)
    for s in scans:
        laser = np.array([ELEVATION_DEG.index(e) for e in elev_sorted[s.ring]])  # ring: by elevation
        d = np.array([range_of_laser(k) for k in laser])
        w = np.radians(np.asarray(ELEVATION_DEG)[laser])
        # the manual's geometry: z = d sin(w) + the laser's vertical offset; 2 mm range units
        np.testing.assert_allclose(s.points_m[:, 2], d * np.sin(w) + np.asarray(VERTICAL_OFFSET_MM)[laser] * 1e-3,
                                   atol=1.5e-3)
        np.testing.assert_allclose(np.hypot(s.points_m[:, 0], s.points_m[:, 1]), d * np.cos(w), atol=1.5e-3)
        assert np.isfinite(s.points_m).all() and np.all(np.diff(s.time_offset_s) >= 0)
        # laser 0 (ring 0, the lowest) fires once a sequence: its times step by 55.296 us (pcap stamps
        # are whole microseconds, so a step across packets is up to 1 us off)
        np.testing.assert_allclose(np.diff(s.time_offset_s[s.ring == 0]), SEQUENCE_S, atol=1.2e-6)
    for s in scans[:2]:
        assert s.time_offset_s.max() == pytest.approx(SWEEP_S, rel=0.03)
    # the turns follow each other by one sweep, on the capture clock
    assert scans[1].stamp_s - scans[0].stamp_s == pytest.approx(SWEEP_S, rel=0.03)
    assert scans[0].stamp_s == pytest.approx(1_700_000_000.0, abs=1e-3)
    assert ds.stats["lidar_time"]["per_point_time"] is True and ds.stats["velodyne_packets"] == N_PACKETS


def test_truncated_velodyne_capture_keeps_what_came_then_one_clear_line(tmp_path):
    cap = vlp16_capture(tmp_path / "cut.pcap", N_PACKETS)
    cap.write_bytes(cap.read_bytes()[:-500])
    ds = open_dataset(cap)
    got = []
    with pytest.raises(DataError, match="truncated at byte") as e:
        got.extend(ds.lidar_scans())
    assert str(cap) in str(e.value) and f"record {N_PACKETS}" in str(e.value)
    assert sum(len(s) for s in got) == (N_PACKETS - 1) * 384
    out = tmp_path / "out"
    assert main(["slam", str(cap), "--mode", "lo", "--out", str(out), "--no-progress"]) == 2
    stats = json.loads((out / "stats.json").read_text())
    assert stats["n_poses"] == 3 and "truncated at byte" in stats["corrupt"]


def test_a_pcap_of_neither_kind_names_what_was_expected(tmp_path):
    cap = write_pcap(tmp_path / "other.pcap", [(1.0, bytes(500)), (1.1, bytes(500))], 7502)
    with pytest.raises(DataError, match="not Velodyne data") as e:
        open_dataset(cap)
    assert "500 B x 2" in str(e.value) and "--metadata" in str(e.value)
    (tmp_path / "ng.pcapng").write_bytes(b"\x0a\x0d\x0d\x0a" + bytes(40))
    (tmp_path / "ng.pcap").write_bytes((tmp_path / "ng.pcapng").read_bytes())
    with pytest.raises(DataError, match="pcapng"):
        open_dataset(tmp_path / "ng.pcap")
