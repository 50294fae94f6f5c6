"""EuRoC ASL loader on a generated `mav0/` folder with the real MH_01 camera calibration.

The images show bright dots at the distorted projections of known 3D points, so the test
can check what rectification promises: after it, each point lies on the same row in both
images, at the pinhole projection of the rectified intrinsics, with disparity f*B/Z.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from msotq.errors import DataError
from msotq.io import detect_format, open_dataset
from msotq.io.euroc import EurocDataset

T_BS_CAM0 = [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
             0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
             -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949, 0.0, 0.0, 0.0, 1.0]
T_BS_CAM1 = [0.0125552670891, -0.999755099723, 0.0182237714554, -0.0198435579556,
             0.999598781151, 0.0130119051815, 0.0251588363115, 0.0453689425024,
             -0.0253898008918, 0.0179005838253, 0.999517347078, 0.00786212447038, 0.0, 0.0, 0.0, 1.0]
CAMS = {
    "cam0": (T_BS_CAM0, [458.654, 457.296, 367.215, 248.375], [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]),
    "cam1": (T_BS_CAM1, [457.587, 456.134, 379.999, 255.238], [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05]),
}
W, H = 752, 480
N_FRAMES = 3
T0_NS = 1403636579763555584
# 3D points in the cam0 frame, spread over the view at 2..6 m
POINTS_CAM0 = np.array([[x, y, z] for x, y, z in
                        [(-0.8, -0.5, 2.5), (0.0, -0.5, 3.0), (0.9, -0.6, 4.0), (-1.0, 0.0, 3.5), (0.0, 0.0, 2.0),
                         (1.2, 0.1, 5.0), (-0.7, 0.6, 3.0), (0.1, 0.5, 6.0), (0.8, 0.5, 2.8)]])


def _sensor_yaml(T_BS, intr, dist) -> str:
    return ("# General sensor definitions.\nsensor_type: camera\ncomment: VI-Sensor (MT9M034)\n\n"
            f"T_BS:\n  cols: 4\n  rows: 4\n  data: [{', '.join(str(v) for v in T_BS)}]\n\n"
            f"rate_hz: 20\nresolution: [{W}, {H}]\ncamera_model: pinhole\n"
            f"intrinsics: [{', '.join(str(v) for v in intr)}] #fu, fv, cu, cv\n"
            f"distortion_model: radial-tangential\ndistortion_coefficients: [{', '.join(str(v) for v in dist)}]\n")


def _K(intr) -> np.ndarray:
    fu, fv, cu, cv = intr
    return np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]])


def _render(points_cam: np.ndarray, intr, dist) -> np.ndarray:
    """Gaussian dots (sigma 1.5 px) at the distorted projections: sub-pixel exact positions."""
    uv, _ = cv2.projectPoints(points_cam, np.zeros(3), np.zeros(3), _K(intr), np.array(dist))
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.zeros((H, W))
    for u, v in uv.reshape(-1, 2):
        img += np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 1.5**2))
    return np.clip(img * 250, 0, 255).astype(np.uint8)


def make_euroc(root: Path, n_frames: int = N_FRAMES) -> Path:
    mav = root / "MH_01_easy" / "mav0"
    T_B_c0 = np.reshape(T_BS_CAM0, (4, 4))
    T_B_c1 = np.reshape(T_BS_CAM1, (4, 4))
    T_c1_c0 = np.linalg.inv(T_B_c1) @ T_B_c0
    pts = {"cam0": POINTS_CAM0, "cam1": POINTS_CAM0 @ T_c1_c0[:3, :3].T + T_c1_c0[:3, 3]}
    for cam, (T_BS, intr, dist) in CAMS.items():
        (mav / cam / "data").mkdir(parents=True)
        (mav / cam / "sensor.yaml").write_text(_sensor_yaml(T_BS, intr, dist))
        img = _render(pts[cam], intr, dist)
        lines = ["#timestamp [ns],filename"]
        for k in range(n_frames):
            ns = T0_NS + k * 50_000_000
            cv2.imwrite(str(mav / cam / "data" / f"{ns}.png"), img)
            lines.append(f"{ns},{ns}.png")
        (mav / cam / "data.csv").write_text("\n".join(lines) + "\n")
    (mav / "imu0").mkdir()
    rows = ["#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
            "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"]
    for k in range(40):
        rows.append(f"{T0_NS + k * 5_000_000},-0.0991,0.1382,0.{k:02d},8.1125,0.4208,-3.4313")
    (mav / "imu0" / "data.csv").write_text("\n".join(rows) + "\n")
    gt = mav / "state_groundtruth_estimate0"
    gt.mkdir()
    rows = ["#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
            "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], "
            "b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]"]
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    for k in range(10):
        rows.append(f"{T0_NS + k * 5_000_000},{4.688 + 0.01 * k},-1.786,0.783,{c},0,0,{s},0,0,0,0,0,0,0,0,0")
    (gt / "data.csv").write_text("\n".join(rows) + "\n")
    return mav.parent


def _centroid(img: np.ndarray, u: float, v: float, r: int = 6) -> tuple[float, float]:
    u0, v0 = int(round(u)), int(round(v))
    win = img[v0 - r:v0 + r + 1, u0 - r:u0 + r + 1].astype(np.float64)
    win = np.clip(win - 40.0, 0, None)  # keep the dot's core, away from the interpolation skirt
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    return u0 + float((win * xx).sum() / win.sum()), v0 + float((win * yy).sum() / win.sum())


def test_euroc_rectified_stereo_calibration_imu_and_truth(tmp_path):
    seq = make_euroc(tmp_path)
    assert detect_format(seq) == "euroc" and detect_format(seq / "mav0") == "euroc"
    ds = open_dataset(seq)
    assert isinstance(ds, EurocDataset) and ds.sensors == {"stereo", "imu"} and len(ds) == N_FRAMES
    cal = ds.calibration
    assert cal.stereo_baseline_m == pytest.approx(0.110, abs=0.002)  # MH_01's cam0-cam1 distance
    T_c0_c1 = np.linalg.inv(np.reshape(T_BS_CAM0, (4, 4))) @ np.reshape(T_BS_CAM1, (4, 4))
    assert cal.stereo_baseline_m == pytest.approx(np.linalg.norm(T_c0_c1[:3, 3]), rel=1e-9)
    # The rectified frames differ by the baseline along x only.
    T_l_r = np.linalg.inv(cal.T_base_cam_left) @ cal.T_base_cam_right
    np.testing.assert_allclose(T_l_r[:3, :3], np.eye(3), atol=1e-9)
    np.testing.assert_allclose(T_l_r[:3, 3], [cal.stereo_baseline_m, 0, 0], atol=1e-9)
    pairs = list(ds.stereo_frames())
    assert len(pairs) == N_FRAMES and pairs[0].left.shape == (H, W)
    assert pairs[1].stamp_s == pytest.approx((T0_NS + 50_000_000) * 1e-9)
    # Points seen through the rectified pair: same row, at the rectified pinhole projection.
    K = cal.cam_left.K
    f, B = K[0, 0], cal.stereo_baseline_m
    T_left_c0 = np.linalg.inv(cal.T_base_cam_left) @ np.reshape(T_BS_CAM0, (4, 4))
    for p in POINTS_CAM0:
        X = T_left_c0[:3, :3] @ p + T_left_c0[:3, 3]
        u, v = K[0, 0] * X[0] / X[2] + K[0, 2], K[1, 1] * X[1] / X[2] + K[1, 2]
        ul, vl = _centroid(pairs[0].left, u, v)
        ur, vr = _centroid(pairs[0].right, u - f * B / X[2], v)
        # 0.3 px: dots are rendered exactly; bilinear remapping and centroiding move them less
        assert abs(ul - u) < 0.3 and abs(vl - v) < 0.3
        assert abs(vr - vl) < 0.3
        assert abs((ul - ur) - f * B / X[2]) < 0.3
    imu = ds.imu()
    # float64 seconds at a 1.4e9 s epoch resolve 2.4e-7 s
    assert len(imu) == 40 and imu.stamp_s[1] - imu.stamp_s[0] == pytest.approx(0.005, abs=5e-7)
    np.testing.assert_allclose(imu.accel_mps2[0], [8.1125, 0.4208, -3.4313])
    gt = ds.ground_truth()
    assert gt is not None and len(gt) == 10
    np.testing.assert_allclose(gt.poses[0][:3, 3], [4.688, -1.786, 0.783])
    np.testing.assert_allclose(gt.poses[0][:2, 0], [0.0, 1.0], atol=1e-9)  # q_w-first: 90 deg about z


def test_missing_image_files_skip_their_pairs_with_a_count(tmp_path, caplog):
    mav = make_euroc(tmp_path) / "mav0"
    victim = sorted((mav / "cam1" / "data").iterdir())[1]
    victim.unlink()
    with open(mav / "cam0" / "data.csv", "a") as f:  # listed, never written (as in a cut-down copy)
        f.write(f"{T0_NS + 10 * 50_000_000},{T0_NS + 10 * 50_000_000}.png\n")
    with open(mav / "cam1" / "data.csv", "a") as f:
        f.write(f"{T0_NS + 10 * 50_000_000},{T0_NS + 10 * 50_000_000}.png\n")
    with caplog.at_level("WARNING", logger="msotq.io"):
        ds = open_dataset(mav)
    assert len(ds) == N_FRAMES - 1 and ds.stats["images_missing"] == 3
    assert sum("listed but missing" in r.message for r in caplog.records) == 1
    assert [p.stamp_s for p in ds.stereo_frames()] == pytest.approx([T0_NS * 1e-9, (T0_NS + 100_000_000) * 1e-9])


def test_unpaired_timestamps_are_skipped_and_counted(tmp_path):
    mav = make_euroc(tmp_path) / "mav0"
    csv = mav / "cam1" / "data.csv"
    lines = csv.read_text().splitlines()
    ns, name = lines[2].split(",")
    lines[2] = f"{int(ns) + 20_000_000},{name}"
    csv.write_text("\n".join(lines) + "\n")
    ds = open_dataset(mav)
    assert len(ds) == N_FRAMES - 1 and ds.stats["stereo_unpaired"] == 2  # one left, one right


def test_folder_without_mav0_level_and_without_imu(tmp_path, caplog):
    seq = make_euroc(tmp_path)
    flat = tmp_path / "flat"
    (seq / "mav0").rename(flat)
    for f in (flat / "imu0").iterdir():
        f.unlink()
    assert detect_format(flat) == "euroc"
    with caplog.at_level("WARNING", logger="msotq.io"):
        ds = open_dataset(flat)
    assert ds.sensors == {"stereo"} and len(ds) == N_FRAMES and len(ds.imu()) == 0
    assert any("no IMU" in r.message for r in caplog.records)


def test_leica_positions_are_the_truth_without_the_state_estimate(tmp_path):
    mav = make_euroc(tmp_path) / "mav0"
    for f in (mav / "state_groundtruth_estimate0").iterdir():
        f.unlink()
    (mav / "leica0").mkdir()
    (mav / "leica0" / "sensor.yaml").write_text(
        "sensor_type: position\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, 7.48903e-02, 0.0, 1.0, 0.0, "
        "-1.84772e-02, 0.0, 0.0, 1.0, -1.20209e-01, 0.0, 0.0, 0.0, 1.0]\n")
    rows = ["#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m]"]
    rows += [f"{T0_NS + k * 50_000_000},{4.78 + 0.01 * k},-1.81,0.84" for k in range(5)]
    (mav / "leica0" / "data.csv").write_text("\n".join(rows) + "\n")
    ds = open_dataset(mav.parent)
    gt = ds.ground_truth()
    assert ds.gt_positions_only and len(gt) == 5
    np.testing.assert_allclose(gt.positions[2], [4.80, -1.81, 0.84])
    np.testing.assert_allclose(gt.poses[:, :3, :3], np.tile(np.eye(3), (5, 1, 1)))
    np.testing.assert_allclose(ds.T_base_gt[:3, 3], [0.0748903, -0.0184772, -0.120209])  # the prism's lever arm


def test_unreadable_image_is_named(tmp_path):
    mav = make_euroc(tmp_path) / "mav0"
    victim = sorted((mav / "cam0" / "data").iterdir())[2]
    victim.write_bytes(b"garbage")
    ds = open_dataset(mav)
    with pytest.raises(DataError, match=f"{victim.name}: cannot read image"):
        list(ds.stereo_frames())


def test_missing_calibration_is_named(tmp_path):
    mav = make_euroc(tmp_path, n_frames=1) / "mav0"
    (mav / "cam1" / "sensor.yaml").unlink()
    with pytest.raises(DataError, match="cam1/sensor.yaml: missing"):
        open_dataset(mav)
    (mav / "cam1" / "sensor.yaml").write_text("T_BS: {rows: 4}\n")
    with pytest.raises(DataError, match="field 'T_BS'"):
        open_dataset(mav)
