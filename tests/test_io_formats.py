"""Round trips of the trajectory and point-cloud files, and their bad-input errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from msotq.errors import DataError
from msotq.types import Trajectory
from msotq.io.pcd import read_pcd, write_pcd
from msotq.io.tum import read_kitti_poses, read_tum, write_kitti, write_tum


def _traj(n: int = 40) -> Trajectory:
    rng = np.random.default_rng(7)
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, :3, :3] = Rotation.random(n, random_state=3).as_matrix()
    P[:, :3, 3] = rng.normal(0, 10, (n, 3))
    return Trajectory(1.7e9 + 0.1 * np.arange(n), P)


def test_tum_round_trip_keeps_stamps_to_ns_and_poses(tmp_path):
    tr = _traj()
    back = read_tum(write_tum(tmp_path / "a.tum", tr))
    np.testing.assert_allclose(back.stamps_s, tr.stamps_s, atol=1e-6)  # 9 decimals of a 1.7e9 s epoch
    np.testing.assert_allclose(back.poses, tr.poses, atol=1e-8)


def test_tum_is_w_last(tmp_path):
    P = np.eye(4)[None].copy()
    P[0, :3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    write_tum(tmp_path / "q.tum", Trajectory(np.zeros(1), P))
    vals = [float(v) for v in (tmp_path / "q.tum").read_text().split()]
    np.testing.assert_allclose(vals[4:], [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-9)


def test_kitti_round_trip(tmp_path):
    tr = _traj()
    back = read_kitti_poses(write_kitti(tmp_path / "a.txt", tr), tr.stamps_s)
    np.testing.assert_allclose(back.poses, tr.poses, atol=1e-7)
    assert len((tmp_path / "a.txt").read_text().splitlines()[0].split()) == 12
    with pytest.raises(DataError, match="stamps"):
        read_kitti_poses(tmp_path / "a.txt", tr.stamps_s[:-1])


@pytest.mark.parametrize("text,match", [("1 2 3\n", "line 2: expected 8"), ("0 0 0 0 0 0 0 0\n", "quaternion"),
                                        ("a b c d e f g h\n", "expected 8 numbers")])
def test_tum_bad_lines_name_file_and_line(tmp_path, text, match):
    f = tmp_path / "bad.tum"
    f.write_text("# header\n" + text)
    with pytest.raises(DataError, match=match) as e:
        read_tum(f)
    assert str(f) in str(e.value)


def test_missing_trajectory_file_is_a_data_error(tmp_path):
    with pytest.raises(DataError, match="cannot read"):
        read_tum(tmp_path / "none.tum")


def test_pcd_binary_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 20, (1000, 3))
    inten = rng.uniform(0, 255, 1000).astype(np.float32)
    back, back_i = read_pcd(write_pcd(tmp_path / "m.pcd", pts, inten))
    np.testing.assert_allclose(back, pts.astype(np.float32), rtol=0, atol=0)
    np.testing.assert_array_equal(back_i, inten)
    back2, none = read_pcd(write_pcd(tmp_path / "n.pcd", pts))
    assert none is None and back2.shape == (1000, 3)
    header = (tmp_path / "n.pcd").read_bytes()[:300].decode("ascii", errors="ignore")
    assert "VERSION 0.7" in header and "DATA binary" in header


def test_pcd_ascii_with_extra_fields_as_pcl_writes_it(tmp_path):
    f = tmp_path / "a.pcd"
    f.write_text("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n"
                 "WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3 255\n4 5 6 0\n")
    pts, inten = read_pcd(f)
    np.testing.assert_array_equal(pts, [[1, 2, 3], [4, 5, 6]])
    assert inten is None


def test_pcd_truncated_and_compressed_are_data_errors(tmp_path):
    f = write_pcd(tmp_path / "t.pcd", np.ones((100, 3)))
    f.write_bytes(f.read_bytes()[:-10])
    with pytest.raises(DataError, match="truncated"):
        read_pcd(f)
    g = tmp_path / "c.pcd"
    g.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\n"
                 "POINTS 1\nDATA binary_compressed\n")
    with pytest.raises(DataError, match="binary_compressed"):
        read_pcd(g)
