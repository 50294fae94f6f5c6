"""Faults during a run: LiDAR dropout, camera blackout, hidden target. The loop keeps going,
recovers, and the report names each fault, when, and what the stack did.

The closed-loop tests read the truth only through the report's evaluation (pose error and
`tracked`, both computed after the run against the simulator)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from msotq.cli import main
from msotq.config import load_config
from msotq.errors import InputError
from msotq.eval.faults import FaultWindow, fault_overrides, fault_report, parse_faults
from msotq.mission import run_mission


def test_standard_preset_puts_the_three_faults_one_after_another() -> None:
    w = parse_faults("standard", 45.0)
    assert [(x.name, x.duration_s) for x in w] == [("lidar", 2.0), ("camera", 5.0), ("target", 10.0)]
    for a, b in zip(w, w[1:]):
        assert a.end_s <= b.start_s  # no overlap: each recovery is seen on its own
    assert w[-1].end_s <= 45.0 - 5.0  # and the run goes on after the last
    cfg = load_config(overrides=fault_overrides(w))
    assert cfg.sim.faults.lidar_out(w[0].start_s + 1.0) and not cfg.sim.faults.lidar_out(w[0].end_s + 0.01)
    assert cfg.sim.faults.camera_out(w[1].start_s) and cfg.mission.target_hidden(w[2].start_s + 9.9)


def test_explicit_faults_and_bad_specs() -> None:
    assert parse_faults("lidar@10,target@20:4", 60.0) == [FaultWindow("lidar", 10.0, 2.0), FaultWindow("target", 20.0, 4.0)]
    assert parse_faults("none", 60.0) == []
    for bad in ("laser@3", "lidar@x", "lidar@70", "lidar@3,lidar@5", "camera@3:0"):
        with pytest.raises(InputError, match="--faults"):
            parse_faults(bad, 60.0)
    with pytest.raises(InputError, match="standard"):
        parse_faults("standard", 10.0)


def test_cli_bad_faults_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["track", "--duration", "5", "--faults", "sun@1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--faults" in err and len(err.strip().splitlines()) == 1


def test_fault_report_measures_the_reacquisition() -> None:
    """A synthetic 10 Hz log: the target is hidden 5-8 s, the tracker coasts 0.5 s, then LOST,
    and it is tracked again 1.2 s after the target reappears."""
    t = np.arange(0.0, 12.0, 0.1)
    tracked = ~((t >= 5.5) & (t < 9.2))
    status = np.where(tracked, "visible", np.where(t < 6.0, "predicted", "lost")).tolist()
    modes = np.where(t < 6.0, "track", np.where(t < 9.2, "recover", "track")).tolist()
    kf = np.arange(len(t))  # one LiDAR keyframe per sample: SLAM unaffected
    r = fault_report(FaultWindow("target", 5.0, 3.0), t, tracked, tracked, status, modes, np.full(len(t), 0.02),
                     kf, np.zeros(len(t), int), np.full(len(t), 0.05))
    assert r["tracked_again_after_end_s"] == pytest.approx(1.2, abs=1e-6)
    assert r["target_lost_during"] and r["recovered"]
    assert r["tracker_states_during"] == ["visible", "predicted", "lost"]
    assert r["planner_modes_during"] == ["track", "recover"]
    assert r["slam"]["keyframes_during"] == 30 and r["slam"]["keyframes_without_lidar_during"] == 0
    assert r["slam"]["lidar_keyframe_after_end_s"] == pytest.approx(0.0, abs=1e-9)
    assert "tracked again 1.2 s" in r["what_the_stack_did"]


def test_fault_report_sees_the_lidar_come_back() -> None:
    """A synthetic log of a LiDAR dropout 2-4 s: camera keyframes meanwhile, LiDAR again at 4.3 s."""
    t = np.arange(0.0, 8.0, 0.1)
    kf = np.arange(len(t))
    nolio = np.cumsum((t >= 2.0) & (t < 4.3))  # keyframes without LiDAR up to 4.3 s
    err = np.where(t < 2.0, 0.02, np.where(t < 4.3, 0.02 + 0.05 * (t - 2.0), 0.06))
    tracked = np.ones(len(t), bool)
    r = fault_report(FaultWindow("lidar", 2.0, 2.0), t, tracked, tracked, ["visible"] * len(t), ["track"] * len(t),
                     err, kf, nolio, np.full(len(t), 0.05))
    assert r["slam"]["keyframes_without_lidar_during"] == r["slam"]["keyframes_during"] == 20
    assert r["slam"]["lidar_keyframe_after_end_s"] == pytest.approx(0.3, abs=1e-6)
    assert r["slam"]["position_error_max_during_m"] == pytest.approx(0.02 + 0.05 * 1.9, abs=1e-6)
    assert r["recovered"] and not r["target_lost_during"]


@pytest.fixture(scope="module")
def lidar_dropout_run(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("lidar_dropout")
    cfg = load_config(overrides=fault_overrides(parse_faults("lidar@3:2", 7.0)))
    return run_mission(cfg, seed=1, duration_s=7.0, out_dir=out, progress=False).report


def test_loop_survives_a_two_second_lidar_dropout(lidar_dropout_run) -> None:
    r = lidar_dropout_run
    assert r["safety"]["falls"] == 0 and r["safety"]["collisions"] == 0
    (f,) = r["faults"]
    assert f["fault"] == "lidar dropout" and f["completed"]
    # No sweep reaches SLAM meanwhile: the keyframes are without LiDAR (the fused driver keys
    # on the camera instead), but one: the sweep that ended as the dropout began is fused a
    # little later (the keyframe waits for the VO), so it is logged inside the window.
    sl = f["slam"]
    assert sl["keyframes_without_lidar_during"] >= 10  # the camera's 10 Hz over most of the 2 s
    assert sl["keyframes_during"] - sl["keyframes_without_lidar_during"] <= 1
    # Then LiDAR keyframes resume within a few sweeps and the pose stays within the tracker's
    # gate; 0.3 m leaves room for two seconds without LiDAR on a trotting A1.
    assert sl["lidar_keyframe_after_end_s"] <= 0.5
    assert sl["position_error_max_during_m"] <= 0.3 and sl["position_error_max_after_m"] <= 0.3
    assert f["recovered"]
    events = [e["event"] for e in r["events"]]
    assert "lidar dropout start" in events and "lidar dropout end" in events


@pytest.mark.slow
@pytest.mark.timeout(3600)  # 45 simulated seconds of the whole stack: minutes on 2 cores
def test_loop_survives_the_three_faults(tmp_path: Path) -> None:
    """LiDAR 2 s, camera 5 s, target hidden 10 s, one after another in a 45 s run."""
    cfg = load_config(overrides=fault_overrides(parse_faults("standard", 45.0)))
    r = run_mission(cfg, seed=1, duration_s=45.0, out_dir=tmp_path, progress=False).report
    assert r["safety"]["falls"] == 0 and r["safety"]["collisions"] == 0
    assert [f["fault"] for f in r["faults"]] == ["lidar dropout", "camera blackout", "target hidden"]
    for f in r["faults"]:
        assert f["recovered"], f
        assert f["slam"]["position_error_max_after_m"] <= 0.3, f  # within the tracker's gate
    hidden = r["faults"][2]
    assert hidden["target_lost_during"]  # hidden for 10 s, it cannot be held throughout
    # The sweep asks for a median reacquisition within 5 s: this one reacquisition too.
    assert hidden["tracked_again_after_end_s"] <= 5.0
    assert "## Faults" in (tmp_path / "report.md").read_text()
