"""TUM RGB-D folders: association, published intrinsics by sequence name, depth x5000, truth."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from msotq.errors import DataError
from msotq.io import detect_format, open_dataset
from msotq.io.tum_rgbd import TUM_CAMERAS, TumRgbdDataset

T0 = 1305031229.5


def make_tum(root: Path, n: int = 4, seq: str = "rgbd_dataset_freiburg3_long_office_household") -> Path:
    """n colour frames at 30 Hz; depth 5 ms later (one extra, unpaired); a plane at 1.25 m."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    head = f"# file: '{seq}.bag'\n# timestamp filename\n"
    rgb, dep = [], []
    for k in range(n):
        t = T0 + k / 30
        img = np.full((480, 640, 3), (10 * k, 100, 200), dtype=np.uint8)  # BGR on disk
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), img)
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
    for k in range(n + 1):
        t = T0 + k / 30 + 0.005 if k < n else T0 + 10.0
        d = np.full((480, 640), 6250, dtype=np.uint16)  # 1.25 m x 5000
        d[:10] = 0  # no return
        cv2.imwrite(str(root / "depth" / f"{t:.6f}.png"), d)
        dep.append(f"{t:.6f} depth/{t:.6f}.png")
    (root / "rgb.txt").write_text("# color images\n" + head + "\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("# depth maps\n" + head + "\n".join(dep) + "\n")
    gt = [f"{T0 + 0.01 * k:.4f} {0.1 * k} 0 0 0 0 0 1" for k in range(20)]
    (root / "groundtruth.txt").write_text("# ground truth trajectory\n" + head + "\n".join(gt) + "\n")
    return root


def test_tum_folder_frames_intrinsics_depth_and_truth(tmp_path):
    root = make_tum(tmp_path / "tum")
    assert detect_format(root) == "tum_rgbd"
    ds = open_dataset(root)
    assert isinstance(ds, TumRgbdDataset) and ds.sensors == {"rgbd"} and ds.camera == "freiburg3"
    (fx, fy, cx, cy), _ = TUM_CAMERAS["freiburg3"]
    np.testing.assert_allclose(ds.calibration.cam_rgbd.K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    frames = list(ds.rgbd_frames())
    assert len(frames) == 4 and ds.stats["rgbd_unpaired"] == 1
    f = frames[1]
    assert f.stamp_s == pytest.approx(T0 + 1 / 30, abs=1e-6)
    assert f.depth.stamp_s == pytest.approx(T0 + 1 / 30 + 0.005, abs=1e-6)  # its own stamp, not the colour's
    assert tuple(f.image.pixels[240, 320]) == (200, 100, 10)  # RGB order in the message
    assert f.depth.depth_m[240, 320] == pytest.approx(1.25) and np.isnan(f.depth.depth_m[0, 0])
    gt = ds.ground_truth()
    assert len(gt) == 20 and gt.positions[3, 0] == pytest.approx(0.3)


def test_freiburg1_is_undistorted_and_config_can_choose(tmp_path):
    root = make_tum(tmp_path / "tum", seq="rgbd_dataset_freiburg1_rpy")
    ds = open_dataset(root)
    assert ds.camera == "freiburg1" and not ds.calibration.cam_rgbd.distortion.any()
    assert ds.calibration.cam_rgbd.fx == pytest.approx(517.3)
    f = next(ds.rgbd_frames())
    assert f.depth.depth_m[240, 320] == pytest.approx(1.25)  # nearest-neighbour: depths are not blended
    assert open_dataset(root, tum_camera="freiburg2").calibration.cam_rgbd.fx == pytest.approx(520.9)


def test_unknown_sequence_name_and_missing_files(tmp_path, caplog):
    root = make_tum(tmp_path / "tum", seq="my_own_recording")
    with pytest.raises(DataError, match="names no freiburg1/2/3 sequence"):
        open_dataset(root)
    sorted((root / "depth").iterdir())[0].unlink()
    with caplog.at_level("WARNING", logger="msotq.io"):
        ds = open_dataset(root, tum_camera="freiburg3")
    assert len(ds) == 3 and ds.stats["images_missing"] == 1
