"""EuRoC MAV datasets in the ASL folder format, with or without the `mav0/` level, rectified.

Reads `cam0|cam1` (ns stamps, PNGs, `sensor.yaml`: T_BS, pinhole, radial-tangential), `imu0` and
`state_groundtruth_estimate0` (q w-first) or else `leica0` (prism positions); base is the body frame B
(the IMU's), each extrinsic its sensor's T_BS. `stereoRectify` (`alpha=0`) makes `calibration.cam_left`
the shared rectified intrinsics, `stereo_baseline_m` the baseline.

Left and right pair by stamp (1 ms). A listed image whose file is missing, or one without a partner,
drops its pair with one warning and a count in `stats` (`images_missing`, `stereo_unpaired`); without
`imu0/data.csv` the dataset is stereo only.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import yaml

from msotq.calibration import Calibration
from msotq.errors import DataError
from msotq.io.base import Dataset, MonotonicFilter, files_present, nearest_pairs, record_imu_gaps
from msotq.types import CameraInfo, ImuBatch, StereoPair, Trajectory

log = logging.getLogger(__name__)

_PAIR_TOL_NS = 1_000_000  # cam0 and cam1 are triggered together: stamps agree to well under 1 ms


def read_csv_rows(path: Path, min_cols: int, what: str) -> list[list[str]]:
    try:
        text = path.read_text()
    except OSError as e:
        raise DataError(f"{path}: cannot read ({e.strerror or e}); expected {what}") from e
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [p.strip() for p in s.split(",")]
        if len(parts) < min_cols:
            raise DataError(f"{path}: line {lineno}: expected {what} ({min_cols} columns), got {len(parts)}")
        rows.append(parts)
    return rows


def _numeric(rows: list[list[str]], ncols: int, path: Path, what: str) -> np.ndarray:
    try:
        return np.array([[float(v) for v in r[:ncols]] for r in rows], dtype=np.float64).reshape(-1, ncols)
    except ValueError as e:
        raise DataError(f"{path}: expected {what} as numbers ({e})") from e


def _ns_column(rows: list[list[str]], path: Path) -> np.ndarray:
    """The first column as int64 ns (parsed as integers: float64 would lose the last digits)."""
    try:
        return np.array([int(r[0]) for r in rows], dtype=np.int64)
    except ValueError as e:
        raise DataError(f"{path}: expected integer ns timestamps in the first column ({e})") from e


def read_sensor_yaml(path: Path) -> dict:
    if not path.is_file():
        raise DataError(f"{path}: missing; EuRoC calibration (T_BS, intrinsics, distortion) is read from it")
    text = path.read_text()
    if text.startswith("%YAML"):  # OpenCV-style header some copies carry
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise DataError(f"{path}: not valid YAML ({e})") from e
    if not isinstance(d, dict):
        raise DataError(f"{path}: expected a mapping with T_BS")
    return d


def _T_BS(d: dict, path: Path) -> np.ndarray:
    try:
        T = np.asarray(d["T_BS"]["data"], dtype=np.float64).reshape(4, 4)
    except (KeyError, TypeError, ValueError) as e:
        raise DataError(f"{path}: field 'T_BS': expected rows: 4, cols: 4 and 16 numbers in data ({e})") from e
    return T


def _camera_model(d: dict, path: Path) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    try:
        fu, fv, cu, cv = (float(v) for v in d["intrinsics"])
        w, h = (int(v) for v in d["resolution"])
    except (KeyError, TypeError, ValueError) as e:
        raise DataError(f"{path}: fields 'intrinsics' [fu, fv, cu, cv] and 'resolution' [w, h] expected ({e})") from e
    model = str(d.get("distortion_model", "radial-tangential"))
    if model not in ("radial-tangential", "radtan", "plumb_bob"):
        raise DataError(f"{path}: field 'distortion_model': expected radial-tangential, got {model!r}")
    dist = np.zeros(5)
    coeffs = np.asarray(d.get("distortion_coefficients", [0, 0, 0, 0]), dtype=np.float64).reshape(-1)
    dist[: min(5, coeffs.size)] = coeffs[:5]
    K = np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
    return K, dist, (w, h)


def _stamped_images(cam_dir: Path) -> tuple[np.ndarray, list[Path]]:
    csv = cam_dir / "data.csv"
    rows = read_csv_rows(csv, 2, "timestamp [ns], filename")
    try:
        ns = np.array([int(r[0]) for r in rows], dtype=np.int64)
    except ValueError as e:
        raise DataError(f"{csv}: expected integer ns timestamps ({e})") from e
    return ns, [cam_dir / "data" / r[1] for r in rows]


def pair_by_stamp(ns0: np.ndarray, files0: list[Path], ns1: np.ndarray, files1: list[Path],
                  csv1: Path) -> tuple[list[tuple[int, Path, Path]], int]:
    """(stamp ns, left, right) for each left image with a right one within 1 ms, and the
    number of images on either side left without a partner (warned about once)."""
    if ns1.shape[0] == 0:
        raise DataError(f"{csv1}: no right images; expected one per left image")
    i0, i1 = nearest_pairs(ns0, ns1, _PAIR_TOL_NS)
    unpaired = int(ns0.shape[0] + ns1.shape[0] - 2 * i0.shape[0])
    if unpaired:
        log.warning("%s: %d images without a partner within 1 ms on the other side, skipped", csv1, unpaired)
    return [(int(ns0[i]), files0[i], files1[j]) for i, j in zip(i0.tolist(), i1.tolist())], unpaired


class EurocDataset(Dataset):
    """A EuRoC sequence: rectified grey stereo at 20 Hz, IMU at 200 Hz, Vicon/Leica ground truth."""

    format_name = "euroc"

    def __init__(self, path: str | Path) -> None:
        import cv2

        root = Path(path)
        mav = root / "mav0" if (root / "mav0").is_dir() else root
        self.mav0 = mav
        cam0, cam1 = mav / "cam0", mav / "cam1"
        for d in (cam0, cam1):
            if not (d / "data.csv").is_file():
                raise DataError(f"{d / 'data.csv'}: missing; EuRoC stereo needs cam0/ and cam1/ with data.csv")
        y0, y1 = read_sensor_yaml(cam0 / "sensor.yaml"), read_sensor_yaml(cam1 / "sensor.yaml")
        T_B_c0, T_B_c1 = _T_BS(y0, cam0 / "sensor.yaml"), _T_BS(y1, cam1 / "sensor.yaml")
        K0, D0, size0 = _camera_model(y0, cam0 / "sensor.yaml")
        K1, D1, size1 = _camera_model(y1, cam1 / "sensor.yaml")
        if size0 != size1:
            raise DataError(f"{cam1 / 'sensor.yaml'}: resolution {size1} differs from cam0's {size0}")
        T_c1_c0 = np.linalg.inv(T_B_c1) @ T_B_c0
        R1, R2, P1, P2, _Q, _roi1, _roi2 = cv2.stereoRectify(
            K0, D0, K1, D1, size0, T_c1_c0[:3, :3], T_c1_c0[:3, 3], flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
        self._maps = (cv2.initUndistortRectifyMap(K0, D0, R1, P1, size0, cv2.CV_16SC2),
                      cv2.initUndistortRectifyMap(K1, D1, R2, P2, size0, cv2.CV_16SC2))
        baseline_m = float(-P2[0, 3] / P2[0, 0])
        T_c0_rect = np.eye(4)
        T_c0_rect[:3, :3] = R1.T  # R1 turns cam0 into the rectified left frame
        T_c1_rect = np.eye(4)
        T_c1_rect[:3, :3] = R2.T
        cam_left = CameraInfo(size0[0], size0[1], P1[:3, :3], np.zeros(5), "cam_left")

        ns0, files0 = _stamped_images(cam0)
        ns1, files1 = _stamped_images(cam1)
        pairs, unpaired = pair_by_stamp(ns0, files0, ns1, files1, cam1 / "data.csv")
        self._imu_csv = mav / "imu0" / "data.csv"
        T_B_imu = np.eye(4)
        sensors = {"stereo"}
        if self._imu_csv.is_file():
            sensors.add("imu")
        else:
            log.warning("%s: missing; the dataset has no IMU (stereo only)", self._imu_csv)
        if (mav / "imu0" / "sensor.yaml").is_file():
            T_B_imu = _T_BS(read_sensor_yaml(mav / "imu0" / "sensor.yaml"), mav / "imu0" / "sensor.yaml")
        calibration = Calibration(T_base_imu=T_B_imu, T_base_cam_left=T_B_c0 @ T_c0_rect,
                                  T_base_cam_right=T_B_c1 @ T_c1_rect, cam_left=cam_left,
                                  stereo_baseline_m=baseline_m)
        super().__init__(root, calibration, sensors)
        self._pairs = [(t * 1e-9, f0, f1) for t, f0, f1 in files_present(pairs, self.stats, "image in data.csv")]
        missing = self.stats["images_missing"]
        leica = mav / "leica0"
        if not (mav / "state_groundtruth_estimate0" / "data.csv").is_file() and (leica / "data.csv").is_file():
            # The prism sits some 14 cm from B: an estimate is compared at T_world_base @ T_base_gt.
            self.gt_positions_only = True
            if (leica / "sensor.yaml").is_file():
                self.T_base_gt = _T_BS(read_sensor_yaml(leica / "sensor.yaml"), leica / "sensor.yaml")
            else:
                log.warning("%s: missing; the Leica prism's lever arm is taken as zero", leica / "sensor.yaml")
        self.stats["stereo_unpaired"] = unpaired
        if not self._pairs:
            raise DataError(f"{cam0 / 'data.csv'}: no stereo pair with both image files present "
                            f"({missing} listed images missing, {unpaired} unpaired)")

    def __len__(self) -> int:
        return len(self._pairs)

    def _rectified(self, path: Path, side: int) -> np.ndarray:
        import cv2

        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise DataError(f"{path}: cannot read image (missing, or not a PNG OpenCV can decode)")
        m1, m2 = self._maps[side]
        return cv2.remap(img, m1, m2, cv2.INTER_LINEAR)

    def stereo_frames(self) -> Iterator[StereoPair]:
        mono = MonotonicFilter(self.stats)
        for t, f0, f1 in self._pairs:
            if mono.accept("stereo", t):
                yield StereoPair(t, self._rectified(f0, 0), self._rectified(f1, 1))

    def imu(self) -> ImuBatch:
        if "imu" not in self.sensors:
            return ImuBatch.empty()
        rows = read_csv_rows(self._imu_csv, 7, "timestamp [ns], w_RS_S xyz, a_RS_S xyz")
        a = _numeric(rows, 7, self._imu_csv, "IMU rows")
        t = _ns_column(rows, self._imu_csv) * 1e-9
        mono = MonotonicFilter(self.stats)
        keep = [i for i in range(t.shape[0]) if mono.accept("imu", float(t[i]))]
        batch = ImuBatch(t[keep], a[keep, 1:4], a[keep, 4:7])
        self.stats["imu_gaps"] = []
        record_imu_gaps(self.stats, batch.stamp_s)
        return batch

    def ground_truth(self) -> Trajectory | None:
        """T_world_body from state_groundtruth_estimate0; else the Leica prism's positions
        (identity rotations; `T_base_gt` is the prism in B); else None. EVALUATION ONLY."""
        from scipy.spatial.transform import Rotation

        gt_dir = self.mav0 / "state_groundtruth_estimate0"
        csv = gt_dir / "data.csv"
        if not csv.is_file():
            return self._leica_positions()
        rows = read_csv_rows(csv, 8, "timestamp [ns], p_RS_R xyz, q_RS wxyz")
        a = _numeric(rows, 8, csv, "ground-truth rows")
        t = _ns_column(rows, csv) * 1e-9
        P = np.tile(np.eye(4), (a.shape[0], 1, 1))
        P[:, :3, :3] = Rotation.from_quat(a[:, [5, 6, 7, 4]]).as_matrix()  # file is w-first
        P[:, :3, 3] = a[:, 1:4]
        if (gt_dir / "sensor.yaml").is_file():
            T_BS = _T_BS(read_sensor_yaml(gt_dir / "sensor.yaml"), gt_dir / "sensor.yaml")
            P = P @ np.linalg.inv(T_BS)
        return Trajectory(t, P)

    def _leica_positions(self) -> Trajectory | None:
        leica = self.mav0 / "leica0"
        csv = leica / "data.csv"
        if not csv.is_file():
            return None
        rows = read_csv_rows(csv, 4, "timestamp [ns], p_RS_R xyz")
        a = _numeric(rows, 4, csv, "Leica position rows")
        P = np.tile(np.eye(4), (a.shape[0], 1, 1))
        P[:, :3, 3] = a[:, 1:4]
        return Trajectory(_ns_column(rows, csv) * 1e-9, P)
