"""KITTI odometry sequences and KITTI raw drives, read from the published folder layouts; base = velodyne.

Odometry scans (`sequences/NN/`, poses in `poses/NN.txt`) are published motion-compensated: zero
point offsets, stamped at their `times.txt` entry. Raw scans (`<date>_drive_XXXX_sync/`, `oxts/` at
10 or 100 Hz) are not: per-point times come from the azimuth between sweep start and end.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from msotq.calibration import Calibration
from msotq.errors import DataError
from msotq.io.base import Dataset, MonotonicFilter, finite_points, record_imu_gaps
from msotq.io.tum import read_kitti_poses, read_times
from msotq.types import CameraInfo, ImuBatch, LidarScan, StereoPair, Trajectory

KITTI_SWEEP_S = 0.1  # HDL-64E at 10 Hz


def read_velodyne_bin(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(points N x 3 float64, reflectance N float32) from a KITTI float32 x y z r file."""
    try:
        raw = np.fromfile(path, dtype="<f4")
    except OSError as e:
        raise DataError(f"{path}: cannot read velodyne scan ({e.strerror or e})") from e
    if raw.size % 4:
        raise DataError(f"{path}: velodyne scan has {raw.size} floats; expected a multiple of 4 (x y z r)")
    a = raw.reshape(-1, 4)
    return a[:, :3].astype(np.float64), a[:, 3].astype(np.float32)


def read_calib_file(path: Path) -> dict[str, np.ndarray]:
    """`KEY: v v v ...` lines (KITTI calib files) as arrays; non-numeric entries (dates) are skipped."""
    try:
        text = path.read_text()
    except OSError as e:
        raise DataError(f"{path}: cannot read calibration file ({e.strerror or e})") from e
    out: dict[str, np.ndarray] = {}
    for line in text.splitlines():
        if ":" not in line:
            continue
        key, vals = line.split(":", 1)
        try:
            out[key.strip()] = np.array([float(v) for v in vals.split()], dtype=np.float64)
        except ValueError:
            continue
    return out


def _need(cal: dict[str, np.ndarray], path: Path, key: str, n: int) -> np.ndarray:
    v = cal.get(key)
    if v is None or v.size != n:
        raise DataError(f"{path}: field '{key}': expected {n} numbers, got "
                        f"{'nothing' if v is None else v.size}")
    return v


def _to_4x4(m34: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :] = m34.reshape(3, 4)
    return T


def azimuth_time_fraction(points_m: np.ndarray) -> np.ndarray:
    """Fraction of the sweep (0..1) at which a spinning Velodyne saw each point: the HDL-64E turns
    clockwise from above and starts facing backwards, so azimuth 0 (forward) is seen half way."""
    yaw = -np.arctan2(points_m[:, 1], points_m[:, 0])
    return 0.5 * (yaw / np.pi + 1.0)


def _read_gray(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{path}: cannot read image (missing, or not a PNG/JPEG OpenCV can decode)")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        raise DataError(f"{path}: expected an 8-bit image, got {img.dtype}")
    return img


def _stereo_files(left_dir: Path, right_dir: Path, n: int, exts: tuple[str, ...] = (".png", ".jpg")) -> \
        list[tuple[Path, Path]]:
    """Left/right image pairs, one per stamp; a missing right image is named."""
    lefts = sorted(p for p in left_dir.iterdir() if p.suffix.lower() in exts)
    if len(lefts) != n:
        raise DataError(f"{left_dir}: {len(lefts)} images but {n} stamps; expected one image per line of times")
    pairs = []
    for lp in lefts:
        rp = right_dir / lp.name
        if not rp.is_file():
            raise DataError(f"{rp}: right image missing for left image {lp}")
        pairs.append((lp, rp))
    return pairs


class KittiOdometry(Dataset):
    """One sequence of the KITTI odometry benchmark (LiDAR and/or grey stereo; no IMU)."""

    format_name = "kitti_odometry"

    def __init__(self, path: str | Path) -> None:
        seq = Path(path)
        times_path = seq / "times.txt"
        self.stamps_s = read_times(times_path)
        calib_path = seq / "calib.txt"
        if not calib_path.is_file():
            raise DataError(f"{calib_path}: missing; a KITTI odometry sequence needs calib.txt (P0..P3, Tr)")
        cal = read_calib_file(calib_path)
        P0 = _to_4x4(_need(cal, calib_path, "P0", 12))
        P1 = _to_4x4(_need(cal, calib_path, "P1", 12))
        self.T_cam0_velo = _to_4x4(_need(cal, calib_path, "Tr", 12))
        n = self.stamps_s.shape[0]
        sensors = set()
        self._scans: list[Path] = []
        if (seq / "velodyne").is_dir():
            self._scans = sorted((seq / "velodyne").glob("*.bin"))
            if len(self._scans) != n:
                raise DataError(f"{seq / 'velodyne'}: {len(self._scans)} scans but {n} lines in {times_path}; "
                                f"expected one scan per time")
            sensors.add("lidar")
        self._stereo: list[tuple[Path, Path]] = []
        cam_left = None
        baseline_m = 0.0
        if (seq / "image_0").is_dir():
            if not (seq / "image_1").is_dir():
                raise DataError(f"{seq / 'image_1'}: missing; grey stereo needs image_0 and image_1")
            self._stereo = _stereo_files(seq / "image_0", seq / "image_1", n)
            h, w = _read_gray(self._stereo[0][0]).shape[:2]
            cam_left = CameraInfo(w, h, P0[:3, :3], np.zeros(5), "cam_left")
            # P1 = K [I | -B e_x] in the rectified cam0 frame: P1[0,3] = -fx * B
            baseline_m = float(-(P1[0, 3] - P0[0, 3]) / P1[0, 0])
            sensors.add("stereo")
        T_velo_cam0 = np.linalg.inv(self.T_cam0_velo)
        T_cam0_cam1 = np.eye(4)
        T_cam0_cam1[0, 3] = baseline_m
        calibration = Calibration(T_base_lidar=np.eye(4), T_base_imu=np.eye(4), T_base_cam_left=T_velo_cam0,
                                  T_base_cam_right=T_velo_cam0 @ T_cam0_cam1, cam_left=cam_left,
                                  stereo_baseline_m=baseline_m, lidar_sweep_s=KITTI_SWEEP_S)
        super().__init__(seq, calibration, sensors)
        mono = MonotonicFilter(self.stats)
        self._order = [i for i in range(n) if mono.accept("frame", float(self.stamps_s[i]))]
        self._poses_path = seq.parent.parent / "poses" / f"{seq.name}.txt"

    def __len__(self) -> int:
        return len(self._order)

    def scan(self, i: int) -> LidarScan:
        if not self._scans:
            raise DataError(f"{self.path}: this sequence has no velodyne/ folder")
        k = self._order[i]
        pts, refl = read_velodyne_bin(self._scans[k])
        pts, (refl,), dropped = finite_points(pts, refl)
        self.stats["nan_points_dropped"] += dropped
        n = pts.shape[0]
        return LidarScan(float(self.stamps_s[k]), pts, refl, np.zeros(n), np.zeros(n, np.uint16), "lidar")

    def lidar_scans(self) -> Iterator[LidarScan]:
        for i in range(len(self) if self._scans else 0):
            yield self.scan(i)

    def stereo_frames(self) -> Iterator[StereoPair]:
        for k in self._order if self._stereo else []:
            lp, rp = self._stereo[k]
            yield StereoPair(float(self.stamps_s[k]), _read_gray(lp), _read_gray(rp))

    def ground_truth(self) -> Trajectory | None:
        """T_world_velo: the cam0 poses of `poses/NN.txt` moved to the velodyne frame through Tr."""
        if not self._poses_path.is_file():
            return None
        cam = read_kitti_poses(self._poses_path, self.stamps_s)
        return velo_from_cam0(cam, self.T_cam0_velo)

    def to_camera_frame(self, traj_velo: Trajectory) -> Trajectory:
        """A T_world_velo trajectory as KITTI's ground truth expects it: cam0 poses from the first cam0."""
        return cam0_from_velo(traj_velo, self.T_cam0_velo)


def velo_from_cam0(traj_cam0: Trajectory, T_cam0_velo: np.ndarray) -> Trajectory:
    """T_velo0_velo(t) = Tr^-1 T_cam0_0_cam0(t) Tr."""
    return traj_cam0.transformed(T_left=np.linalg.inv(T_cam0_velo), T_right=T_cam0_velo)


def cam0_from_velo(traj_velo: Trajectory, T_cam0_velo: np.ndarray) -> Trajectory:
    """The inverse of `velo_from_cam0`; re-anchors the world at the first pose's cam0 if the
    estimate starts at identity (as odometry does)."""
    return traj_velo.transformed(T_left=T_cam0_velo, T_right=np.linalg.inv(T_cam0_velo))


def read_kitti_raw_stamps(path: Path) -> np.ndarray:
    """`YYYY-MM-DD hh:mm:ss.nnnnnnnnn` lines (UTC) as float seconds since the Unix epoch."""
    try:
        lines = [s.strip() for s in path.read_text().splitlines() if s.strip()]
    except OSError as e:
        raise DataError(f"{path}: cannot read timestamps ({e.strerror or e})") from e
    try:
        ns = np.array([np.datetime64(s.replace(" ", "T"), "ns").astype(np.int64) for s in lines])
    except ValueError as e:
        raise DataError(f"{path}: expected lines like 'YYYY-MM-DD hh:mm:ss.nnnnnnnnn' ({e})") from e
    return ns.astype(np.float64) * 1e-9


def _rigid_from_RT(cal: dict[str, np.ndarray], path: Path) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _need(cal, path, "R", 9).reshape(3, 3)
    T[:3, 3] = _need(cal, path, "T", 3)
    return T


def oxts_poses(oxts: np.ndarray) -> np.ndarray:
    """T_world_imu from oxts lat/lon/alt/roll/pitch/yaw (Mercator at the first latitude); the world
    is the first pose's position with east-north-up axes."""
    from scipy.spatial.transform import Rotation

    earth_r_m = 6_378_137.0
    lat, lon, alt = np.radians(oxts[:, 0]), np.radians(oxts[:, 1]), oxts[:, 2]
    scale = np.cos(lat[0])
    x = scale * earth_r_m * lon
    y = scale * earth_r_m * np.log(np.tan(np.pi / 4 + lat / 2))
    P = np.tile(np.eye(4), (oxts.shape[0], 1, 1))
    P[:, :3, :3] = Rotation.from_euler("xyz", oxts[:, 3:6]).as_matrix()  # R = Rz(yaw) Ry(pitch) Rx(roll)
    P[:, :3, 3] = np.column_stack([x - x[0], y - y[0], alt - alt[0]])
    return P


class KittiRaw(Dataset):
    """A KITTI raw drive: velodyne with per-point times, oxts IMU, optional rectified grey stereo."""

    format_name = "kitti_raw"

    def __init__(self, path: str | Path) -> None:
        drive = Path(path)
        calib_dir = drive if (drive / "calib_imu_to_velo.txt").is_file() else drive.parent
        imu_to_velo = calib_dir / "calib_imu_to_velo.txt"
        velo_to_cam = calib_dir / "calib_velo_to_cam.txt"
        cam_to_cam = calib_dir / "calib_cam_to_cam.txt"
        for f in (imu_to_velo, velo_to_cam):
            if not f.is_file():
                raise DataError(f"{f}: missing; a KITTI raw drive needs calib_imu_to_velo.txt and "
                                f"calib_velo_to_cam.txt in the drive's date folder")
        T_velo_imu = _rigid_from_RT(read_calib_file(imu_to_velo), imu_to_velo)
        T_cam0_velo = _rigid_from_RT(read_calib_file(velo_to_cam), velo_to_cam)
        sensors = set()
        velo = drive / "velodyne_points"
        self._scans: list[Path] = []
        if velo.is_dir():
            self._scans = sorted((velo / "data").glob("*.bin"))
            if not self._scans:
                raise DataError(f"{velo / 'data'}: no .bin scans (the extract variant's .txt scans are not read)")
            n = len(self._scans)
            start_f, end_f = velo / "timestamps_start.txt", velo / "timestamps_end.txt"
            mid = read_kitti_raw_stamps(velo / "timestamps.txt")
            if start_f.is_file() and end_f.is_file():
                self._start_s, self._end_s = read_kitti_raw_stamps(start_f), read_kitti_raw_stamps(end_f)
            else:  # only the forward-facing stamps: the sweep is centred on them
                self._start_s, self._end_s = mid - KITTI_SWEEP_S / 2, mid + KITTI_SWEEP_S / 2
            for name, arr in (("timestamps_start.txt", self._start_s), ("timestamps_end.txt", self._end_s),
                              ("timestamps.txt", mid)):
                if arr.shape[0] != n:
                    raise DataError(f"{velo / name}: {arr.shape[0]} stamps for {n} scans; expected one per scan")
            sensors.add("lidar")
        oxts = drive / "oxts"
        self._oxts = np.zeros((0, 30))
        self._oxts_s = np.zeros(0)
        if oxts.is_dir():
            files = sorted((oxts / "data").glob("*.txt"))
            self._oxts_s = read_kitti_raw_stamps(oxts / "timestamps.txt")
            if len(files) != self._oxts_s.shape[0]:
                raise DataError(f"{oxts / 'timestamps.txt'}: {self._oxts_s.shape[0]} stamps for {len(files)} "
                                f"oxts files; expected one per file")
            rows = []
            for f in files:
                try:
                    vals = [float(v) for v in f.read_text().split()]
                except (OSError, ValueError) as e:
                    raise DataError(f"{f}: expected 30 numbers (oxts packet) ({e})") from e
                if len(vals) < 23:
                    raise DataError(f"{f}: expected 30 numbers (oxts packet), got {len(vals)}")
                rows.append(vals[:30] + [0.0] * (30 - len(vals[:30])))
            self._oxts = np.array(rows, dtype=np.float64).reshape(-1, 30)
            sensors.add("imu")
        cam_left, baseline_m = None, 0.0
        T_base_cam_left = T_base_cam_right = np.eye(4)
        self._stereo: list[tuple[Path, Path]] = []
        self._stereo_s = np.zeros(0)
        if (drive / "image_00").is_dir() and cam_to_cam.is_file():
            if not (drive / "image_01").is_dir():
                raise DataError(f"{drive / 'image_01'}: missing; grey stereo needs image_00 and image_01")
            cc = read_calib_file(cam_to_cam)
            P0 = _need(cc, cam_to_cam, "P_rect_00", 12).reshape(3, 4)
            P1 = _need(cc, cam_to_cam, "P_rect_01", 12).reshape(3, 4)
            R_rect = np.eye(4)
            R_rect[:3, :3] = _need(cc, cam_to_cam, "R_rect_00", 9).reshape(3, 3)
            w, h = _need(cc, cam_to_cam, "S_rect_00", 2)
            cam_left = CameraInfo(int(w), int(h), P0[:, :3], np.zeros(5), "cam_left")
            baseline_m = float(-(P1[0, 3] - P0[0, 3]) / P1[0, 0])
            T_base_cam_left = np.linalg.inv(R_rect @ T_cam0_velo)
            T_left_right = np.eye(4)
            T_left_right[0, 3] = baseline_m
            T_base_cam_right = T_base_cam_left @ T_left_right
            self._stereo_s = read_kitti_raw_stamps(drive / "image_00" / "timestamps.txt")
            self._stereo = _stereo_files(drive / "image_00" / "data", drive / "image_01" / "data",
                                         self._stereo_s.shape[0])
            sensors.add("stereo")
        if not sensors:
            raise DataError(f"{drive}: no velodyne_points/, oxts/ or image_00/; expected a KITTI raw drive")
        calibration = Calibration(T_base_lidar=np.eye(4), T_base_imu=T_velo_imu, T_base_cam_left=T_base_cam_left,
                                  T_base_cam_right=T_base_cam_right, cam_left=cam_left,
                                  stereo_baseline_m=baseline_m, lidar_sweep_s=KITTI_SWEEP_S)
        super().__init__(drive, calibration, sensors)
        mono = MonotonicFilter(self.stats)
        self._order = [i for i in range(len(self._scans)) if mono.accept("lidar", float(self._start_s[i]))]

    def __len__(self) -> int:
        return len(self._order) if self._scans else len(self._stereo)

    def scan(self, i: int) -> LidarScan:
        if not self._scans:
            raise DataError(f"{self.path}: this drive has no velodyne_points/")
        k = self._order[i]
        pts, refl = read_velodyne_bin(self._scans[k])
        pts, (refl,), dropped = finite_points(pts, refl)
        self.stats["nan_points_dropped"] += dropped
        t0, t1 = float(self._start_s[k]), float(self._end_s[k])
        offs = azimuth_time_fraction(pts) * max(t1 - t0, 0.0)
        return LidarScan(t0, pts, refl, offs, np.zeros(pts.shape[0], np.uint16), "lidar")

    def lidar_scans(self) -> Iterator[LidarScan]:
        for i in range(len(self._order) if self._scans else 0):
            yield self.scan(i)

    def imu(self) -> ImuBatch:
        if self._oxts.shape[0] == 0:
            return ImuBatch.empty()
        mono = MonotonicFilter(self.stats)
        keep = [i for i in range(self._oxts_s.shape[0]) if mono.accept("imu", float(self._oxts_s[i]))]
        o = self._oxts[keep]
        batch = ImuBatch(self._oxts_s[keep], o[:, 20:23], o[:, 14:17])  # (wf wl wu), (af al au)
        self.stats["imu_gaps"] = []
        record_imu_gaps(self.stats, batch.stamp_s)
        return batch

    def stereo_frames(self) -> Iterator[StereoPair]:
        mono = MonotonicFilter(self.stats)
        for k, (lp, rp) in enumerate(self._stereo):
            if mono.accept("stereo", float(self._stereo_s[k])):
                yield StereoPair(float(self._stereo_s[k]), _read_gray(lp), _read_gray(rp))

    def ground_truth(self) -> Trajectory | None:
        """T_world_velo from the oxts GPS/INS poses (world: the first velodyne pose). EVALUATION ONLY."""
        if self._oxts.shape[0] == 0:
            return None
        T_imu_velo = np.linalg.inv(self.calibration.T_base_imu)
        P = oxts_poses(self._oxts) @ T_imu_velo
        P = np.linalg.inv(P[0]) @ P
        return Trajectory(self._oxts_s, P)
