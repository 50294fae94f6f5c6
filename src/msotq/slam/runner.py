"""Run an odometry mode over a Dataset and write what a user expects from it.

The run folder gets `trajectory.tum` (T_world_base online), `trajectory_smoothed.tum` and health
files (fused), `trajectory.kitti` (KITTI), `map.pcd`, `timing.json`, `stats.json` and `config.yaml`;
a failing run writes what it has, then raises. Modes are factories in `MODES`, one line each.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from types import MappingProxyType
from typing import Callable, Protocol

import numpy as np

from msotq.config import MsotqConfig, save_config
from msotq.errors import InputError
from msotq.io.json_out import write_json
from msotq.io.pcd import write_pcd
from msotq.io.tum import write_kitti, write_tum
from msotq.slam.fused_driver import make_fused_driver
from msotq.slam.lidar_driver import make_lidar_driver
from msotq.slam.vo_driver import make_rgbd_driver, make_vio_driver, make_vo_driver
from msotq.types import LidarScan, PoseEstimate, Trajectory

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunOptions:
    deskew: bool = True
    backend: str = "auto"  # LIO kernel: "auto" | "core" | "reference"


class OdometryDriver(Protocol):
    stats: dict
    last_timing_ms: dict

    def feed(self, event: object) -> PoseEstimate | None:
        """Consume one event; return a pose when this event produced one."""

    def map_points(self) -> np.ndarray | None:
        """The global map (N, 3) in the world frame, or None for a mode without one."""


# mode name -> factory(cfg, dataset, options) -> OdometryDriver. One line per mode.
MODES = MappingProxyType({
    "lio": partial(make_lidar_driver, mode="lio"),
    "lo": partial(make_lidar_driver, mode="lo"),
    "vo": make_vo_driver,
    "vio": make_vio_driver,
    "rgbd": make_rgbd_driver,
    "fused": make_fused_driver,
})
_NEEDS = MappingProxyType({"lio": {"lidar", "imu"}, "lo": {"lidar"}, "vo": {"stereo"}, "vio": {"stereo", "imu"},
                           "rgbd": {"rgbd"}, "fused": {"lidar", "stereo", "imu"}})


@dataclass
class RunResult:
    mode: str
    out_dir: Path
    stamps_s: list[float] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    timing: list[dict] = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    error: str | None = None
    files: dict[str, Path] = field(default_factory=dict)
    smoothed: object | None = None  # Trajectory of a smoothing mode's keyframes (fused), else None

    def trajectory(self):
        if not self.poses:
            return Trajectory(np.zeros(0), np.zeros((0, 4, 4)))
        return Trajectory(np.array(self.stamps_s), np.stack(self.poses))


def auto_mode(sensors: frozenset[str]) -> str:
    """The richest mode the data supports: fused with LiDAR, stereo and IMU."""
    s = set(sensors)
    for mode in ("fused", "lio", "vio", "lo", "vo", "rgbd"):
        if _NEEDS[mode] <= s:
            return mode
    return "lio"  # choose_mode then names what is missing


def choose_mode(mode: str, sensors: frozenset[str], where: object) -> tuple[str, list[str]]:
    """The mode to run and any warning: `auto` picks from the data; LIO on data without an IMU
    falls back to LO; fused without stereo falls back to LIO."""
    if mode == "auto":
        mode = auto_mode(sensors)
    if mode not in MODES:
        raise InputError(f"--mode: expected auto or one of {', '.join(MODES)}, got {mode!r}")
    warnings: list[str] = []
    if mode == "fused" and "stereo" not in sensors and {"lidar", "imu"} <= set(sensors):
        warnings.append(f"{where}: no stereo camera in the data; fused mode falls back to LiDAR-inertial (mode lio)")
        mode = "lio"
    if mode == "lio" and "imu" not in sensors and "lidar" in sensors:
        return "lo", warnings + [f"{where}: no IMU in the data; running LiDAR-only odometry (mode lo)"]
    missing = _NEEDS.get(mode, set()) - set(sensors)
    if missing:
        raise InputError(f"{where}: mode {mode!r} needs {sorted(missing)} data; the dataset has {sorted(sensors)}")
    return mode, warnings


def run_odometry(dataset, mode: str, cfg: MsotqConfig, out_dir: str | Path, opts: RunOptions = RunOptions(),
                 progress: bool = True) -> RunResult:
    """Run `mode` over every event of `dataset`; write the outputs (also on failure)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mode, warnings = choose_mode(mode, dataset.sensors, dataset.path)
    for w in warnings:
        log.warning(w)
    save_config(cfg, out)
    driver = MODES[mode](cfg, dataset, opts)
    result = RunResult(mode=mode, out_dir=out, warnings=warnings)
    total = len(dataset) if "lidar" in dataset.sensors else None
    try:
        with _progress(progress, total, f"slam {mode}") as advance:
            for event in dataset.events():
                t0 = time.perf_counter()
                est = driver.feed(event)
                if isinstance(event, LidarScan):
                    advance()
                if est is not None:
                    result.stamps_s.append(float(est.stamp_s))
                    result.poses.append(np.array(est.T_world_base))
                    timing = {"stamp_s": float(est.stamp_s), **driver.last_timing_ms,
                              "wall": (time.perf_counter() - t0) * 1e3}
                    result.timing.append(timing)
            for est in getattr(driver, "finish", list)():  # poses still buffered at the end of the data
                result.stamps_s.append(float(est.stamp_s))
                result.poses.append(np.array(est.T_world_base))
    except BaseException as e:
        result.error = f"{type(e).__name__}: {e}"
        raise
    finally:
        # Also on failure: the poses, map and timings computed so far.
        result.stats = {**getattr(dataset, "stats", {}), **{f"odometry_{k}": v for k, v in driver.stats.items()}}
        _write_outputs(result, driver, dataset)
    return result


def _write_outputs(result: RunResult, driver: OdometryDriver, dataset) -> None:
    out = result.out_dir
    traj = result.trajectory()
    result.files["trajectory.tum"] = write_tum(out / "trajectory.tum", traj)
    smoothed = getattr(driver, "smoothed_trajectory", None)
    if smoothed is not None:  # fused: the keyframe poses as the smoother left them
        result.smoothed = Trajectory(*smoothed())
        result.files["trajectory_smoothed.tum"] = write_tum(out / "trajectory_smoothed.tum", result.smoothed)
    if str(getattr(dataset, "format_name", "")).startswith("kitti") and len(traj):
        to_cam = getattr(dataset, "to_camera_frame", None)  # the loader knows KITTI's Tr
        cam = to_cam(traj) if to_cam is not None else kitti_camera_trajectory(traj, dataset.calibration)
        result.files["trajectory.kitti"] = write_kitti(out / "trajectory.kitti", cam)
    pts = driver.map_points()
    if pts is not None:
        result.files["map.pcd"] = write_pcd(out / "map.pcd", np.asarray(pts, dtype=np.float64).reshape(-1, 3))
    extra = getattr(driver, "write_outputs", None)  # a mode's own files (fused: health.csv)
    if extra is not None:
        result.files.update(extra(out))
    result.stats.update({f"odometry_{k}": v for k, v in driver.stats.items()})  # a back end's counts (loops)
    keys = ("propagate", "deskew", "update", "map", "fusion", "fusion_cpu", "total", "wall")
    summary = {k: float(np.median([t[k] for t in result.timing if k in t])) for k in keys
               if any(k in t for t in result.timing)}
    (out / "timing.json").write_text(json.dumps({"unit": "ms", "median": summary, "per_scan": result.timing}, indent=1))
    result.files["timing.json"] = out / "timing.json"
    stats = {"mode": result.mode, "n_poses": len(traj), "warnings": result.warnings, "error": result.error,
             **result.stats}
    write_json(out / "stats.json", stats)
    result.files["stats.json"] = out / "stats.json"
    result.files["config.yaml"] = out / "config.yaml"


def kitti_camera_trajectory(traj, calibration):
    """KITTI ground truth's convention: left camera poses in the first camera frame."""
    T_base_cam = np.asarray(calibration.T_base_cam_left)
    T_cam_base = np.linalg.inv(T_base_cam)
    first_inv = T_cam_base @ np.linalg.inv(traj.poses[0])
    poses = np.array([first_inv @ T @ T_base_cam for T in traj.poses])
    return Trajectory(traj.stamps_s, poses)



class _progress:
    """A rich progress bar over the scans (or a no-op): `with _progress(...) as advance`."""

    def __init__(self, enabled: bool, total: int | None, label: str) -> None:
        self.enabled, self.total, self.label = enabled, total, label
        self._p = None

    def __enter__(self) -> Callable[[], None]:
        if not self.enabled:
            return lambda: None
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self._p = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                           TimeRemainingColumn(), transient=False)
        self._p.__enter__()
        task = self._p.add_task(self.label, total=self.total)
        return lambda: self._p.advance(task)

    def __exit__(self, *exc) -> None:
        if self._p is not None:
            self._p.__exit__(*exc)
