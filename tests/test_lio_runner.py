"""The odometry runner and `msotq slam`: outputs, LO fallback, failure midway, a sim scenario."""

from __future__ import annotations

import json
from collections.abc import Iterator

import numpy as np
import pytest

from msotq.calibration import Calibration
from msotq.config import load_config
from msotq.errors import DataError, InputError
from msotq.io.base import Dataset
from msotq.io.pcd import read_pcd
from msotq.io.tum import read_tum
from msotq.slam.runner import MODES, choose_mode, run_odometry
from msotq.types import ImuBatch, LidarScan
from tests.lio_synth import Motion, make_imu, make_scan, room_boxes


class SynthDataset(Dataset):
    """Ray-cast room scans (+ IMU unless `with_imu=False`); `fail_after` raises a DataError midway."""

    format_name = "synthetic"

    def __init__(self, tmp_path, n_scans: int = 25, with_imu: bool = True, fail_after: int | None = None) -> None:
        super().__init__(tmp_path, Calibration(), {"lidar", "imu"} if with_imu else {"lidar"})
        rng = np.random.default_rng(5)
        self._motion = Motion()
        self._scans = [make_scan(self._motion, k * 0.1, room_boxes(), n_azimuth=360, rng=rng,
                                 range_noise_m=0.01)[0] for k in range(n_scans)]
        self._imu = make_imu(self._motion, 0.0, n_scans * 0.1 + 0.1, rng=rng) if with_imu else ImuBatch.empty()
        self._fail_after = fail_after

    def __len__(self) -> int:
        return len(self._scans)

    def lidar_scans(self) -> Iterator[LidarScan]:
        for k, s in enumerate(self._scans):
            if self._fail_after is not None and k == self._fail_after:
                raise DataError(f"{self.path}: bag.mcap: truncated chunk (test)")
            yield s

    def imu(self) -> ImuBatch:
        return self._imu


def test_runner_writes_every_output(tmp_path):
    ds = SynthDataset(tmp_path / "data", n_scans=15)
    cfg = load_config(overrides={"lio": {"point_decimation": 1}})
    res = run_odometry(ds, "lio", cfg, tmp_path / "out", progress=False)
    out = tmp_path / "out"
    for name in ("trajectory.tum", "map.pcd", "timing.json", "config.yaml", "stats.json"):
        assert (out / name).is_file(), name
    traj = read_tum(out / "trajectory.tum")
    assert len(traj) == len(ds)  # the IMU initialises at rest before the first sweep ends
    pts, _ = read_pcd(out / "map.pcd")
    assert pts.shape[0] > 1000 and np.all(np.isfinite(pts))
    timing = json.loads((out / "timing.json").read_text())
    assert timing["unit"] == "ms" and len(timing["per_scan"]) == len(traj)
    assert {"propagate", "deskew", "update", "map"} <= set(timing["per_scan"][-1])
    assert load_config(out / "config.yaml") == cfg
    assert res.mode == "lio" and not res.warnings
    # Tracked: within 2 cm of the truth (start-pose world) at the end of 1.5 s.
    T0_inv = np.linalg.inv(ds._motion.T(0.0))
    truth = T0_inv @ ds._motion.T(float(traj.stamps_s[-1]))
    assert np.linalg.norm(traj.poses[-1][:3, 3] - truth[:3, 3]) < 0.02


def test_lio_without_imu_runs_lo_with_a_warning(tmp_path):
    ds = SynthDataset(tmp_path / "data", n_scans=6, with_imu=False)
    res = run_odometry(ds, "lio", load_config(), tmp_path / "out", progress=False)
    assert res.mode == "lo"
    assert any("no IMU" in w for w in res.warnings)
    assert len(read_tum(tmp_path / "out" / "trajectory.tum")) == 6


def test_failure_midway_writes_what_was_computed(tmp_path):
    ds = SynthDataset(tmp_path / "data", n_scans=10, fail_after=6)
    with pytest.raises(DataError, match="truncated"):
        run_odometry(ds, "lio", load_config(), tmp_path / "out", progress=False)
    traj = read_tum(tmp_path / "out" / "trajectory.tum")
    assert len(traj) == 6  # scans 0..5, before the loader failed
    stats = json.loads((tmp_path / "out" / "stats.json").read_text())
    assert "truncated" in stats["error"]


def test_unknown_mode_and_missing_sensor_are_input_errors():
    with pytest.raises(InputError, match="--mode"):
        choose_mode("nope", frozenset({"lidar"}), "data")
    with pytest.raises(InputError, match="needs"):
        choose_mode("lo", frozenset({"imu"}), "data")
    assert {"lio", "lo"} <= set(MODES)


@pytest.mark.slow
def test_sim_recording_lio_within_ape(tmp_path):
    """Scenario: 20 s of the A1 walking in the default world, recorded by the sim, through
    `msotq slam`; APE RMSE (aligned) within 0.3 % of the path (the issue's figure)."""
    from msotq.cli import main
    from msotq.eval.ape import ape
    from msotq.io import open_dataset

    rec = tmp_path / "rec"
    cfg = tmp_path / "cams_off.yaml"
    cfg.write_text("sim:\n  rgbd:\n    rate_hz: 0.5\n  stereo:\n    rate_hz: 0.5\n")
    assert main(["sim", "record", "--seed", "3", "--duration", "20", "--out", str(rec), "--config", str(cfg)]) == 0
    assert main(["slam", str(rec), "--mode", "lio", "--out", str(tmp_path / "slam"), "--no-progress"]) == 0
    gt = open_dataset(rec).ground_truth()
    est = read_tum(tmp_path / "slam" / "trajectory.tum")
    res = ape(gt, est, align=True)
    path = est.path_length_m()
    assert path > 2.0
    assert res.rmse < 0.003 * path
