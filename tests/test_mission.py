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
from msotq.planning.occupancy import BLOCKED, TRAVERSABLE
from msotq.planning.planner import PlannerMode

DURATION_S = 20.0  # the issue: a short closed loop of about 20 simulated seconds


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("mission")
    res = run_mission(load_config(), seed=1, duration_s=DURATION_S, out_dir=out, progress=False)
    return res.report, out


def test_no_collision_and_no_fall(run) -> None:
    report, _ = run
    assert report["safety"]["collisions"] == 0
    assert report["safety"]["falls"] == 0
    assert report["safety"]["target_contacts"] == 0  # the A1 never touches the Husky


def test_walks_after_the_target_and_keeps_it_tracked(run) -> None:
    report, out = run
    robot = read_tum(out / "robot_gt.tum")
    target = read_tum(out / "target_gt.tum")
    # The A1 must really walk after the target, not trot on the spot.
    assert robot.path_length_m() >= 5.0
    # The target starts 3 m ahead in view and drives off at 0.3-1 m/s; the tracker must hold
    # it (estimate within 0.5 m of the truth) for most of the run: 80 % leaves room for a lost
    # second or two (the 300 s sweep tracks over 99 %, docs/benchmarks.md "Closed loop").
    assert report["tracking"]["tracked_fraction"] >= 0.8
    d = np.linalg.norm(robot.positions[:, :2] - target.positions[:, :2], axis=1)
    t = robot.stamps_s
    # It approaches and then holds the following distance (1.5 m): over the last 5 s within
    # 1 m of it on average, and never further than 3.5 m then (the Husky's 1 m/s straights
    # open gaps the A1 closes within a few seconds).
    late = t >= t[-1] - 5.0
    assert abs(d[late].mean() - 1.5) <= 1.0, d[late].mean()
    assert d[late].max() <= 3.5, d[late].max()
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
    # The global map from de-skewed sweeps lies on the true surfaces (evaluation only): on
    # this run 96.8 % of its points within 0.1 m, median 16 mm; built from the raw sweeps it
    # was 72 % and 49 mm (`bench.map_deskew`). 90 % and 30 mm leave room and catch the smear.
    acc = report["map_accuracy"]
    assert acc["within_fraction"] >= 0.9 and acc["median_m"] <= 0.03, acc
    assert load_config(out / "config.yaml") == load_config()
    # Compute: every stage of the stack charged; the motors' PD between the trot controller's
    # ticks (250 Hz against 500 Hz physics) is the motor drivers' on the A1, reported with
    # the simulator and not in the stack's total.
    cpu = report["compute_cpu_s_per_sim_s"]
    assert all(cpu[k] > 0 for k in ("slam", "detector", "target", "occupancy", "planner", "mpc", "locomotion"))
    assert "motor_drivers" not in cpu and report["sim_cpu_s_per_sim_s"]["motor_drivers"] > 0
    assert cpu["stack_total"] == pytest.approx(sum(v for k, v in cpu.items() if k != "stack_total"))
    # The slam stage's parts are inside it: each charged, together not more than the stage.
    parts = report["slam_cpu_s_per_sim_s"]
    assert set(parts) == {"lio", "vo", "fusion", "map"} and all(v > 0 for v in parts.values())
    assert sum(parts.values()) <= cpu["slam"] * (1 + 1e-9)
    # `msotq track`'s last line carries the real-time figure, as the report has it.
    from msotq.cli.track import summary_line

    assert f"stack {cpu['stack_total']:.2f} CPU s per simulated s" in summary_line(report)


def test_a_phantom_under_the_a1_is_cleared_by_its_footprint() -> None:
    """An obstacle cell planted in the planner's map under the standing A1 (a test fixture's
    hand: as a floor return read high from afar would leave one) is gone once the loop runs:
    the footprint goes into the map with every LiDAR insertion (`occupancy.footprint_radius_m`).
    Without it the cell stays, since the LiDAR cannot see so near; a phantom drop there once
    blocked every way out for 70 s (closed-loop seed 10, 2026-12-22)."""
    def planted_after(cfg) -> int:
        m = Mission(cfg, seed=1, duration_s=3.0)
        try:
            occ = m.planner.occupancy
            # The map's frame is the base's at start-up; this column is beside the base's, behind
            # the cameras, and its lowest body-band cell is below the LiDAR (whose own cell its
            # rays clear).
            under_xy = np.array([[-0.1, 0.1]])
            occ.update(np.array([[-0.1, 0.1, -0.1]]), np.array([-3.0, 0.1, -0.1]))
            assert occ.grid.lookup(under_xy)[0][0] == BLOCKED
            m.run(progress=False)
            return int(occ.grid.lookup(under_xy)[0][0])
        finally:
            m.close()

    cfg = load_config()
    assert planted_after(cfg) == TRAVERSABLE
    off = cfg.model_copy(update={"planning": cfg.planning.model_copy(update={
        "occupancy": cfg.planning.occupancy.model_copy(update={"footprint_radius_m": 0.0})})})
    assert planted_after(off) == BLOCKED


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
    import msotq  # the report says which code made it

    assert report["code"]["msotq"] == msotq.__version__
    from msotq.eval.machine import cpu_facts  # ... and on which CPU and BLAS kernels

    assert report["machine"] == cpu_facts()
    assert "robot_gt.tum" in res.files


def test_evaluation_frame_keeps_a_level_estimate_level() -> None:
    """The estimate's world and the simulator's are both gravity-aligned: mapping one into the
    other through the first pose must not pass on that pose's roll/pitch error as a tilt."""
    from scipy.spatial.transform import Rotation

    from msotq.eval.report import anchor_yaw_translation

    def pose(xyz, rpy_deg) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()
        T[:3, 3] = xyz
        return T

    T_sim0 = pose((-8.0, 0.0, 0.30), (0.0, 1.6, 30.0))
    T_est0 = pose((0.0, 0.0, 0.0), (0.0, 3.5, 0.0))  # 1.9° pitch error, its world level
    T_sim_est = anchor_yaw_translation(T_sim0, T_est0)
    far_est = np.array([12.0, 0.0, 0.0, 1.0])  # 12 m ahead at the same height in the estimate
    far_sim = T_sim_est @ far_est
    assert far_sim[2] == pytest.approx(0.30, abs=1e-9)  # level stays level
    assert np.hypot(*(far_sim[:2] - T_sim0[:2, 3])) == pytest.approx(12.0)
    heading = np.degrees(np.arctan2(far_sim[1] - T_sim0[1, 3], far_sim[0] - T_sim0[0, 3]))
    assert heading == pytest.approx(30.0)
    np.testing.assert_allclose((T_sim_est @ T_est0)[:3, 3], T_sim0[:3, 3])


def test_code_version_names_only_our_own_checkout(tmp_path, monkeypatch) -> None:
    """From this checkout the report names its commit; a copy of the package inside some other
    git repository (a venv in a user's project) must not report that repository's commit."""
    import shutil
    import subprocess

    import msotq
    from msotq.eval.machine import code_version

    v = code_version()
    assert v["msotq"] == msotq.__version__
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                          cwd=Path(msotq.__file__).parent, check=False).stdout.strip()
    if head:  # a git checkout (CI clones one); an installed wheel has no commit to name
        assert v["git_commit"] in (head, head + "+dirty")
    if shutil.which("git") is None:
        return
    other = tmp_path / "project"
    pkg = other / ".venv" / "lib" / "msotq"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    subprocess.run(["git", "init", "-q", str(other)], check=True)
    subprocess.run(["git", "-c", "user.name=u", "-c", "user.email=u@x", "commit", "-q", "--allow-empty", "-m", "x"],
                   cwd=other, check=True)
    monkeypatch.setattr(msotq, "__file__", str(pkg / "__init__.py"))
    assert code_version() == {"msotq": msotq.__version__, "git_commit": None}


def test_the_same_seed_gives_the_same_run(run, tmp_path) -> None:
    """Every figure a run prints must be reproducible: a second run of the same seed gives
    the same time series to the last digit written (poses, target estimates, modes,
    commands, contacts), whatever else the machine is doing."""
    _, out = run
    run_mission(load_config(), seed=1, duration_s=DURATION_S, out_dir=tmp_path, progress=False)
    first = (out / "timeline.csv").read_text().splitlines()
    again = (tmp_path / "timeline.csv").read_text().splitlines()
    assert len(first) == len(again) > 100
    diff = [i for i, (a, b) in enumerate(zip(first, again)) if a != b]
    assert not diff, f"first difference at row {diff[0]}: {first[diff[0]]!r} vs {again[diff[0]]!r}"


def test_a_collision_lasting_2_ms_is_counted_and_its_event_names_the_a1_link_the_obstacle_and_the_mode() -> None:
    """A block put (a test fixture's hand, not the planner's) across the standing A1's front for one
    physics tick (2 ms), between two log ticks, and taken away again: the loop's per-tick check counts
    one collision, its event says which links touched a block in which planner mode, and the next
    log row shows it."""
    import pybullet as pb

    m = Mission(load_config(), seed=1, duration_s=5.0)
    try:
        sim = m.sim
        log_every = round(sim.cfg.physics_rate_hz / m.cfg.mission.log_rate_hz)
        block = sim.bodies.block_ids[0]
        away = pb.getBasePositionAndOrientation(block, physicsClientId=sim.client)
        pb.resetBasePositionAndOrientation(block, (0.0, 0.0, 5.0), (0, 0, 0, 1), physicsClientId=sim.client)
        lo, hi = pb.getAABB(block, -1, physicsClientId=sim.client)  # unrotated
        half_x = 0.5 * (hi[0] - lo[0])
        while sim.tick < 5 * log_every + log_every // 2:  # standing (startup_s), midway between log ticks
            m.step()
        assert m.ground_truth.tally.collisions == 0
        a1_xyz, a1_q = pb.getBasePositionAndOrientation(sim.a1.body_id, physicsClientId=sim.client)
        forward = np.array(pb.getMatrixFromQuaternion(a1_q)).reshape(3, 3)[:, 0]
        # The block's near face 0.1 m ahead of the base, at the trunk's height: across the trunk's front.
        centre = np.array(a1_xyz) + (0.1 + half_x) * forward
        yaw = float(np.arctan2(forward[1], forward[0]))
        pb.resetBasePositionAndOrientation(block, centre.tolist(), pb.getQuaternionFromEuler([0, 0, yaw]),
                                           physicsClientId=sim.client)
        m.step()  # one tick: 2 ms at 500 Hz
        pb.resetBasePositionAndOrientation(block, *away, physicsClientId=sim.client)
        while sim.tick <= 6 * log_every:
            m.step()
    finally:
        m.close()
    assert sim.cfg.physics_rate_hz == 500.0
    tally = m.ground_truth.tally
    assert tally.collisions == 1 and tally.contacts["obstacle"].ticks == 1
    events = [e for e in m.events if e["event"] == "collision"]
    assert len(events) == 1
    assert events[0]["obstacles"] == ["block"]
    assert events[0]["a1_links"] and all(isinstance(n, str) and n for n in events[0]["a1_links"])
    assert any(n.startswith(("FR_", "FL_")) or n == "trunk" for n in events[0]["a1_links"])
    assert events[0]["planner_mode"] in {mode.value for mode in PlannerMode}
    assert m.log.in_collision[-2:] == [False, True]  # the log row after it, not the one before


def test_the_detector_thread_changes_the_clocks_only() -> None:
    """`mission.detector_thread` runs the detector beside the SLAM stage: the same detections,
    so the same run bit for bit, and its CPU still charged to the detector, not to slam."""
    cfg = load_config()
    runs = {}
    for threaded in (False, True):
        c = cfg.model_copy(update={"mission": cfg.mission.model_copy(update={"detector_thread": threaded})})
        m = Mission(c, seed=1, duration_s=4.0)
        try:
            m.run(progress=False)
        finally:
            m.close()
        runs[threaded] = m
    a, b = runs[False], runs[True]
    assert sum(a.log.detected) > 10  # the detector found the Husky: the comparison means something
    for name in ("t_s", "est_T_world_base", "est_target_xyz", "detected", "command"):  # bytes: NaN too
        assert np.array(getattr(a.log, name)).tobytes() == np.array(getattr(b.log, name)).tobytes(), name
    assert a.log.track_status == b.log.track_status
    assert [k.T_world_base.tobytes() for k in a.keyframes] == [k.T_world_base.tobytes() for k in b.keyframes]
    for m in (a, b):
        assert m.clock.cpu_s["detector"] > 0 and m.clock.cpu_s["slam"] > 0
        assert sum(m.slam.cpu_s.values()) <= m.clock.cpu_s["slam"] * (1 + 1e-9)


def test_the_a1_stands_while_the_imu_initialises(caplog) -> None:
    """Until `mission.startup_s` the A1 stands on all four feet, and the trot starts with the
    first command: the LIO and the fusion level their worlds from the IMU meanwhile. Trotting
    in place shook the IMU (accel std 2.3 m/s², "IMU initialisation while moving") and left
    the world tilted 0.76–0.77° on seeds 1 and 3; standing, 0.18 m/s² and 0.29–0.31° (`bench.imu_init`). The tilt is
    read against the simulator's truth, for evaluation only: the angle between the estimated
    and the true gravity direction in the base frame, at the first fused pose, within 0.5°
    (half way between the two)."""
    from msotq.locomotion.controller import Mode

    cfg = load_config()
    startup_s = cfg.mission.startup_s
    m = Mission(cfg, seed=1, duration_s=3.0)
    try:
        caplog.set_level("WARNING", logger="msotq.slam.lio")
        first_trot_s, tilt_deg = None, None
        while m.sim.t_s < startup_s + 0.2:
            m.step()
            if first_trot_s is None and m.locomotion.mode == Mode.TROT:
                first_trot_s = m.sim.t_s
            if tilt_deg is None and m.pose is not None:
                up = np.array([0.0, 0.0, 1.0])
                up_est = m.pose.T_world_base[:3, :3].T @ up
                up_true = m.sim.ground_truth().T_world_base[:3, :3].T @ up
                tilt_deg = float(np.degrees(np.arccos(np.clip(up_est @ up_true, -1.0, 1.0))))
    finally:
        m.close()
    assert first_trot_s is not None and startup_s <= first_trot_s <= startup_s + 0.05, first_trot_s
    assert tilt_deg is not None and tilt_deg < 0.5, tilt_deg
    assert not [r for r in caplog.records if "initialisation while moving" in r.getMessage()]
