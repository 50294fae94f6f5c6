"""The closed loop on the default world: the whole stack, only sensors and estimates inside;
ground truth read afterwards from the run's own TUM files, for evaluation only."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from msotq.config import load_config
from msotq.io.tum import read_tum
from msotq.mission import Mission, run_mission, write_outputs

DURATION_S = 12.0


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("mission")
    res = run_mission(load_config(), seed=1, duration_s=DURATION_S, out_dir=out, progress=False)
    return res.report, out


def test_no_collision_and_no_fall(run) -> None:
    report, _ = run
    assert report["safety"]["collisions"] == 0
    assert report["safety"]["falls"] == 0


def test_walks_after_the_target_and_keeps_it_tracked(run) -> None:
    report, out = run
    robot = read_tum(out / "robot_gt.tum")
    target = read_tum(out / "target_gt.tum")
    # The A1 must really walk after the target, not trot on the spot: at least 2 m of path.
    assert robot.path_length_m() >= 2.0
    # The target starts 3 m ahead in view and drives off at up to 1 m/s; the tracker must hold
    # it (estimate within 1 m of the truth) for most of the run.
    assert report["tracking"]["tracked_fraction"] >= 0.6
    # Following distance: the planner stops at 1.5 m, but the Husky outruns the A1's fastest
    # peacock row (0.8 m/s) on its straights, so the tolerance is loose: 4.5 m on average.
    d = np.linalg.norm(robot.positions[:, :2] - target.positions[:, :2], axis=1)
    assert d.mean() <= 4.5, d.mean()
    assert d.min() >= 0.5  # and it never runs into the Husky


def test_report_and_outputs(run) -> None:
    report, out = run
    for name in ("report.json", "report.md", "config.yaml", "robot_est.tum", "robot_gt.tum", "target_gt.tum",
                 "map.pcd", "octomap.bt", "top_view.png", "distance.png"):
        assert (out / name).is_file(), name
    assert json.loads((out / "report.json").read_text())["duration_s"] == pytest.approx(DURATION_S, abs=0.01)
    # SLAM inside the loop: the fused trajectory agrees with the truth to within 5 cm RMSE
    # over ~5 m of walking (the LIO alone reaches ~1 cm on recordings; see docs/benchmarks.md).
    assert report["slam_ape_m"]["rmse"] <= 0.05
    assert load_config(out / "config.yaml") == load_config()


def test_interrupted_run_still_writes_its_report(tmp_path: Path, monkeypatch) -> None:
    mission = Mission(load_config(), seed=2, duration_s=5.0)
    calls = {"n": 0}
    step = mission.step

    def interrupt_after_one_second() -> None:
        calls["n"] += 1
        if calls["n"] > 500:
            raise KeyboardInterrupt
        step()

    monkeypatch.setattr(mission, "step", interrupt_after_one_second)
    try:
        completed = mission.run(progress=False)
        res = write_outputs(mission, tmp_path, interrupted=not completed)
    finally:
        mission.close()
    assert not completed
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["interrupted"] is True
    assert report["duration_s"] == pytest.approx(1.0, abs=0.01)
    assert "robot_gt.tum" in res.files
