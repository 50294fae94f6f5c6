"""TUM RGB-D benchmark folders: `rgb/`, `depth/`, `rgb.txt`, `depth.txt`, `groundtruth.txt`.

The folders carry no calibration. The camera is the published Kinect calibration of the
recording's freiburg rig (vision.in.tum.de/data/datasets/rgbd-dataset/file_formats,
"Intrinsic Camera Calibration of the Kinect"), picked from the sequence name in the headers
(`# file: 'rgbd_dataset_freiburg1_rpy.bag'`) or given (`camera=`):

| rig | fx | fy | cx | cy | d0 d1 d2 d3 d4 (k1 k2 p1 p2 k3) |
|---|---|---|---|---|---|
| freiburg1 | 517.3 | 516.5 | 318.6 | 255.3 | 0.2624 -0.9531 -0.0054 0.0026 1.1633 |
| freiburg2 | 520.9 | 521.0 | 325.1 | 249.7 | 0.2312 -0.7849 -0.0033 -0.0001 0.9172 |
| freiburg3 | 535.4 | 539.2 | 320.1 | 247.6 | 0 0 0 0 0 |

Depth PNGs are 16-bit, metres x 5000 (0: no return). Each colour image takes the depth
image nearest in time within 0.02 s (TUM's `associate.py`); both are undistorted to the
same pinhole (depth by nearest neighbour), so `calibration.cam_rgbd` has no distortion.
The base frame is the colour camera's optical frame, as `groundtruth.txt` (TUM format)
gives it. `accelerometer.txt` holds no gyro, so the dataset has no IMU sensor.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from msotq.calibration import Calibration
from msotq.errors import DataError
from msotq.io.base import Dataset, MonotonicFilter, files_present, nearest_pairs
from msotq.io.tum import read_tum
from msotq.types import CameraInfo, DepthImage, Image, RgbdFrame, Trajectory

log = logging.getLogger(__name__)

TUM_CAMERAS: dict[str, tuple[tuple[float, float, float, float], tuple[float, ...]]] = {
    "freiburg1": ((517.3, 516.5, 318.6, 255.3), (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "freiburg2": ((520.9, 521.0, 325.1, 249.7), (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "freiburg3": ((535.4, 539.2, 320.1, 247.6), (0.0, 0.0, 0.0, 0.0, 0.0)),
}
DEPTH_FACTOR = 5000.0  # depth PNG units per metre
ASSOC_TOL_S = 0.02
_SEQUENCE = re.compile(r"freiburg([123])")


def read_file_list(path: Path, what: str) -> tuple[np.ndarray, list[Path], list[str]]:
    """`stamp file` rows of rgb.txt / depth.txt: stamps, files (relative to the folder), header lines."""
    try:
        text = path.read_text()
    except OSError as e:
        raise DataError(f"{path}: cannot read ({e.strerror or e}); expected TUM {what} lines 'timestamp file'") from e
    stamps, files, header = [], [], []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if s.startswith("#"):
            header.append(s)
            continue
        if not s:
            continue
        parts = s.split()
        try:
            stamps.append(float(parts[0]))
        except (ValueError, IndexError):
            raise DataError(f"{path}: line {lineno}: expected 'timestamp file', got {s!r}") from None
        if len(parts) < 2:
            raise DataError(f"{path}: line {lineno}: expected 'timestamp file', got {s!r}")
        files.append(path.parent / parts[1])
    return np.array(stamps, dtype=np.float64), files, header


def camera_from_header(lines: list[str]) -> str | None:
    """'freiburg1|2|3' from a `# file: 'rgbd_dataset_freiburgN_....bag'` header, else None."""
    for line in lines:
        m = _SEQUENCE.search(line)
        if m:
            return f"freiburg{m.group(1)}"
    return None


class TumRgbdDataset(Dataset):
    """A TUM RGB-D sequence: 640x480 colour + registered depth at 30 Hz, motion-capture truth."""

    format_name = "tum_rgbd"

    def __init__(self, path: str | Path, camera: str | None = None) -> None:
        import cv2

        root = Path(path)
        t_rgb, f_rgb, head_rgb = read_file_list(root / "rgb.txt", "colour image")
        t_depth, f_depth, head_depth = read_file_list(root / "depth.txt", "depth image")
        gt_file = root / "groundtruth.txt"
        head_gt = [ln for ln in gt_file.read_text().splitlines() if ln.startswith("#")] if gt_file.is_file() else []
        if camera in (None, "auto"):
            camera = camera_from_header(head_gt + head_rgb + head_depth)
            if camera is None:
                raise DataError(f"{gt_file}: header names no freiburg1/2/3 sequence; give the camera "
                                f"(vo.rgbd.tum_camera: freiburg1, freiburg2 or freiburg3)")
        if camera not in TUM_CAMERAS:
            raise DataError(f"{root}: camera {camera!r}: expected one of {', '.join(TUM_CAMERAS)}")
        self.camera = camera
        (fx, fy, cx, cy), dist = TUM_CAMERAS[camera]
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        self._size = (640, 480)
        self._maps = cv2.initUndistortRectifyMap(K, np.array(dist), None, K, self._size, cv2.CV_32FC1) \
            if any(dist) else None
        info = CameraInfo(self._size[0], self._size[1], K, np.zeros(5), "cam_rgbd")
        super().__init__(root, Calibration(cam_rgbd=info), {"rgbd"})
        self.info = info
        i_rgb, i_depth = nearest_pairs(t_rgb, t_depth, ASSOC_TOL_S)
        unpaired = int(len(t_rgb) + len(t_depth) - 2 * len(i_rgb))
        self.stats["rgbd_unpaired"] = unpaired
        if unpaired:
            log.warning("%s: %d colour or depth images without a partner within %.2f s, skipped",
                        root / "depth.txt", unpaired, ASSOC_TOL_S)
        rows = [(float(t_rgb[i]), f_rgb[i], f_depth[j]) for i, j in zip(i_rgb.tolist(), i_depth.tolist())]
        self._depth_stamp = {f_depth[j]: float(t_depth[j]) for j in i_depth.tolist()}  # its own clock tick
        self._frames = files_present(rows, self.stats, "image in rgb.txt/depth.txt")
        if not self._frames:
            raise DataError(f"{root / 'rgb.txt'}: no colour image with a depth image within {ASSOC_TOL_S} s "
                            f"whose files are present")

    def __len__(self) -> int:
        return len(self._frames)

    def _read(self, path: Path, depth: bool) -> np.ndarray:
        import cv2

        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED if depth else cv2.IMREAD_COLOR)
        if img is None:
            raise DataError(f"{path}: cannot read image (missing, or not a PNG OpenCV can decode)")
        if (img.shape[1], img.shape[0]) != self._size:
            raise DataError(f"{path}: expected {self._size[0]}x{self._size[1]} pixels, got {img.shape[1]}x{img.shape[0]}")
        if depth and (img.ndim != 2 or img.dtype != np.uint16):
            raise DataError(f"{path}: expected a 16-bit single-channel depth PNG, got {img.dtype} x{img.ndim}")
        if self._maps is not None:
            img = cv2.remap(img, *self._maps, cv2.INTER_NEAREST if depth else cv2.INTER_LINEAR)
        return img if depth else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def rgbd_frames(self) -> Iterator[RgbdFrame]:
        mono = MonotonicFilter(self.stats)
        for t, f_rgb, f_depth in self._frames:
            if not mono.accept("rgbd", t):
                continue
            raw = self._read(f_depth, depth=True)
            depth_m = np.where(raw > 0, raw.astype(np.float32) / np.float32(DEPTH_FACTOR), np.float32(np.nan))
            yield RgbdFrame(Image(t, self._read(f_rgb, depth=False)), DepthImage(self._depth_stamp[f_depth], depth_m),
                            self.info)

    def ground_truth(self) -> Trajectory | None:
        """T_world_cam of the colour camera from groundtruth.txt (TUM format), or None. EVALUATION ONLY."""
        gt = self.path / "groundtruth.txt"
        return read_tum(gt) if gt.is_file() else None
