"""The locomotion layer: command handling, estimator and fall logic, and short walks in physics,
judged on ground truth (distance, heading, trunk height) while the controller sees encoders and IMU.
"""

import math

import numpy as np
import pybullet as pb
import pytest

from msotq.config.locomotion import CommandLimits, LocomotionConfig
from msotq.locomotion.constants import STAND_POSE_RAD, TORQUE_LIMIT_NM
from msotq.locomotion.controller import Locomotion, Mode, lateral_cap_mps, turn_accel_cap_mps2
from msotq.locomotion.estimator import MahonyAttitude, quat_to_matrix, roll_pitch_yaw
from msotq.types import ImuSample, VelocityCommand

LEVEL_IMU_ACCEL = np.array([0.0, 0.0, 9.81])


def _tick(loco: Locomotion, t: float, accel=LEVEL_IMU_ACCEL, gyro=np.zeros(3)):
    return loco.step(t, STAND_POSE_RAD, np.zeros(12), ImuSample(t, gyro, accel))


def test_commands_are_clipped_and_non_finite_counted() -> None:
    loco = Locomotion()
    loco.set_command(VelocityCommand(5.0, -1.0, 9.0))
    assert loco.stats.clipped == 1 and loco.stats.non_finite == 0
    # Per-axis limits; at full speed no side step (the sideways cap), then the turn limit
    # |v|·|ω| <= 0.35 m/s² there lowers ω.
    np.testing.assert_allclose(loco._cmd_target, [1.5, 0.0, 0.35 / 1.5])
    assert loco.stats.turn_limited == 1 and loco.stats.lateral_limited == 1
    loco.set_command(VelocityCommand(0.7, -1.0, 9.0))  # at 0.7 m/s: the full |s| and 0.5 m/s²
    speed = math.hypot(0.7, 0.3)
    np.testing.assert_allclose(loco._cmd_target, [0.7, -0.3, 0.5 / speed])
    loco.set_command(VelocityCommand(0.0, 0.0, -9.0))  # turning on the spot: full ω
    np.testing.assert_allclose(loco._cmd_target, [0.0, 0.0, -1.5])
    loco.set_command(VelocityCommand(float("nan"), 0.1, float("inf")))
    assert loco.stats.non_finite == 1
    np.testing.assert_allclose(loco._cmd_target, [0.0, 0.1, 0.0])
    loco.set_command(VelocityCommand(0.3, 0.0, 0.0))
    assert loco.stats.received == 5 and loco.stats.clipped == 3
    for k in range(50):
        cmd = _tick(loco, k * 0.002)
        assert np.all(np.isfinite(cmd.torque_nm))
        assert np.all(np.abs(cmd.torque_nm) <= TORQUE_LIMIT_NM + 1e-12)


def test_the_sideways_cap_falls_with_forward_speed() -> None:
    # Full |s| up to 0.7 m/s forward or back, then 1 m/s less |s| per m/s more v, never below
    # 0.1 m/s (the cap tried in docs/decisions/locomotion-sideways-limits.md; off by default).
    lim = CommandLimits(lateral_cap_from_v_mps=0.7, lateral_cap_slope=1.0, lateral_cap_min_mps=0.1)
    # The default: the full |s| up to 0.7 m/s, none from 0.9 m/s.
    default = CommandLimits()
    assert lateral_cap_mps(0.7, default) == default.s_max_mps > lateral_cap_mps(0.8, default) > 0.0
    assert lateral_cap_mps(0.9, default) == 0.0 == lateral_cap_mps(1.2, default)
    v = np.linspace(-1.0, 1.0, 201)
    cap = np.array([lateral_cap_mps(float(x), lim) for x in v])
    np.testing.assert_allclose(cap, cap[::-1])  # the same backwards
    assert np.all(cap[np.abs(v) <= 0.7] == lim.s_max_mps)
    assert np.all(np.diff(cap[v >= 0]) <= 0) and cap.min() == pytest.approx(0.1)
    assert lateral_cap_mps(0.8, lim) == pytest.approx(0.2)
    loco = Locomotion(LocomotionConfig(limits=lim))
    loco.set_command(VelocityCommand(0.85, 0.25, 0.0))  # a side-stepping row at speed
    np.testing.assert_allclose(loco._cmd_target, [0.85, 0.15, 0.0])
    loco.set_command(VelocityCommand(0.6, -0.25, 0.0))  # below the cap's speed: untouched
    np.testing.assert_allclose(loco._cmd_target, [0.6, -0.25, 0.0])
    assert loco.stats.lateral_limited == 1 and loco.stats.clipped == 0
    off = CommandLimits(lateral_cap_from_v_mps=lim.v_max_mps)  # switched off
    assert all(lateral_cap_mps(float(x), off) == off.s_max_mps for x in v)


def test_a_growing_forward_speed_waits_for_the_side_step_to_ramp_down() -> None:
    # From a side step at walking pace to full speed ahead: |s| stays within its cap at the ramped
    # |v| at every tick, and both reach their targets once s has ramped out. Braking does not wait.
    lim = CommandLimits()
    loco = Locomotion()
    loco._cmd_f = [0.5, 0.3, 0.0]
    loco.set_command(VelocityCommand(1.2, 0.0, 0.0))
    v, s = [], []
    for _ in range(2000):  # 4 s at 500 Hz
        loco._ramp_command(0.002)
        v.append(loco._cmd_f[0])
        s.append(loco._cmd_f[1])
    v, s = np.array(v), np.array(s)
    cap = np.array([lateral_cap_mps(float(x), lim) for x in v])
    assert np.all(np.abs(s) <= cap + 1e-12)
    assert np.all(np.diff(v) >= 0) and np.all(np.diff(s) <= 0)
    assert v[-1] == pytest.approx(1.2) and s[-1] == 0.0
    # v holds at the cap's speed while s falls at accel_s_mps2, so it lags a plain ramp: at 0.25 m/s²
    # s needs 1.2 s to vanish, and v may pass 0.9 m/s (no side step) only after that.
    t_s = np.arange(1, 2001) * 0.002
    assert t_s[np.argmax(v > 0.9)] >= 0.3 / lim.accel_s_mps2 - 1e-9
    loco._cmd_f = [1.0, 0.3, 0.0]  # above the cap already: braking goes at its own ramp
    loco.set_command(VelocityCommand(0.2, 0.3, 0.0))
    loco._ramp_command(0.002)
    assert loco._cmd_f[0] == pytest.approx(1.0 - lim.accel_v_mps2 * 0.002)


def test_the_turn_cap_falls_above_1_mps_and_is_unchanged_below() -> None:
    lim = CommandLimits()
    assert turn_accel_cap_mps2(0.5, lim) == turn_accel_cap_mps2(lim.turn_cap_from_v_mps, lim) == lim.max_turn_accel_mps2
    assert turn_accel_cap_mps2(lim.v_max_mps, lim) == pytest.approx(lim.turn_accel_at_v_max_mps2)
    caps = [turn_accel_cap_mps2(v, lim) for v in np.linspace(1.0, lim.v_max_mps, 11)]
    assert np.all(np.diff(caps) < 0)
    loco = Locomotion()
    loco.set_command(VelocityCommand(1.5, 0.0, -1.0))  # a right turn at top speed: the one that tips
    np.testing.assert_allclose(loco._cmd_target, [1.5, 0.0, -lim.turn_accel_at_v_max_mps2 / 1.5])
    loco.set_command(VelocityCommand(1.0, 0.0, 1.0))  # at 1 m/s the cap it always had
    np.testing.assert_allclose(loco._cmd_target, [1.0, 0.0, lim.max_turn_accel_mps2])
    assert loco.stats.turn_limited == 2


def test_acceleration_limit_ramps_the_command() -> None:
    # |v| grows at accel_v_up_mps2 and shrinks at accel_v_mps2, through zero too.
    cfg = LocomotionConfig(limits=CommandLimits(accel_v_mps2=0.5, accel_v_up_mps2=0.25))
    loco = Locomotion(cfg)
    loco.set_command(VelocityCommand(1.0, 0.0, 0.0))
    for k in range(101):  # 0.2 s at 500 Hz
        _tick(loco, k * 0.002)
    assert loco.command[0] == pytest.approx(0.25 * 0.2, abs=1e-9)
    loco.set_command(VelocityCommand(0.0, 0.0, 0.0))
    for k in range(101, 126):  # 0.05 s of braking
        _tick(loco, k * 0.002)
    assert loco.command[0] == pytest.approx(0.05 - 0.5 * 0.05, abs=1e-9)
    for k in range(126, 160):  # ... down to the target, exactly
        _tick(loco, k * 0.002)
    assert loco.command[0] == 0.0
    loco.set_command(VelocityCommand(-0.5, 0.0, 0.0))
    for k in range(160, 210):  # then backwards: speeding up again
        _tick(loco, k * 0.002)
    assert loco.command[0] == pytest.approx(-0.25 * 0.1, abs=1e-9)


def test_each_axis_ramps_at_its_own_limit() -> None:
    # Sideways ramps slower than forward by default: the trot rolls soonest under lateral
    # command swings (docs/decisions/locomotion-speed-ramps.md).
    lim = CommandLimits()
    assert lim.accel_s_mps2 < lim.accel_v_mps2
    loco = Locomotion(LocomotionConfig(limits=lim))
    loco.set_command(VelocityCommand(0.7, -0.3, 0.6))  # within every cap
    for k in range(101):  # 0.2 s at 500 Hz
        _tick(loco, k * 0.002)
    np.testing.assert_allclose(loco.command, [lim.accel_v_mps2 * 0.2, -lim.accel_s_mps2 * 0.2,
                                              lim.accel_omega_radps2 * 0.2], atol=1e-9)


def test_mahony_recovers_tilt_and_gyro_bias() -> None:
    roll, pitch = 0.2, -0.1
    # Specific force at rest points up: world z seen in the tilted base frame.
    g_base = 9.81 * np.array([-math.sin(pitch), math.sin(roll) * math.cos(pitch),
                              math.cos(roll) * math.cos(pitch)])
    bias = np.array([0.01, -0.02, 0.0])
    att = MahonyAttitude(kp=1.0, ki=0.05)
    att.reset_from_accel(LEVEL_IMU_ACCEL)  # starts wrong: level
    for _ in range(200 * 120):
        att.update(bias, g_base, 0.005)
    r, p, _ = roll_pitch_yaw(quat_to_matrix(att.q_world_base))
    assert r == pytest.approx(roll, abs=2e-3) and p == pytest.approx(pitch, abs=2e-3)
    # Roll and pitch gyro biases are observable through gravity; yaw's is not.
    np.testing.assert_allclose(att.gyro_bias_radps[:2], bias[:2], atol=2e-3)


def test_fall_is_detected_reported_and_recovery_starts() -> None:
    loco = Locomotion()
    for k in range(10):
        _tick(loco, k * 0.002)
    assert loco.mode == Mode.STAND and not loco.events
    tipped = 9.81 * np.array([0.0, math.sin(1.2), math.cos(1.2)])  # rolled 1.2 rad
    t = 0.02
    for _ in range(200 * 5):
        _tick(loco, t, accel=tipped)
        t += 0.005
        if loco.mode == Mode.RECOVER:
            break
    assert loco.mode == Mode.RECOVER
    assert [e.kind for e in loco.events] == ["fall"]


def _walk(cmd: VelocityCommand, settle_s: float, walk_s: float):
    from msotq.locomotion.harness import make_walk_world

    world = make_walk_world(seed=3)
    try:
        world.run(settle_s)
        world.controller.set_command(cmd)
        world.run(1.5)  # accelerate
        p0, _, _, yaw0 = world.base_pose()
        heights = []
        n = int(round(walk_s / 0.002))
        for k in range(n):
            world.step()
            if k % 25 == 0:
                heights.append(world.base_pose()[0][2])
        p1, _, _, yaw1 = world.base_pose()
        return world.controller, p0, p1, yaw0, yaw1, np.array(heights)
    finally:
        world.close()


def test_trots_forward_at_the_commanded_speed() -> None:
    ctrl, p0, p1, yaw0, _, heights = _walk(VelocityCommand(0.5, 0.0, 0.0), 0.7, 2.0)
    heading = np.array([math.cos(yaw0), math.sin(yaw0)])
    forward_m = float((p1 - p0)[:2] @ heading)
    # 2 s at 0.5 m/s = 1.0 m; ±20 % allows for the gait's within-cycle speed swing.
    assert forward_m == pytest.approx(1.0, rel=0.2)
    assert not ctrl.events
    # Trunk height: the stand settles at about 0.30 m; no sagging or bouncing off.
    assert heights.min() > 0.25 and heights.max() < 0.36


def test_fast_trot_holds_the_top_speed_and_stays_up() -> None:
    from msotq.locomotion.harness import make_walk_world

    v_max = CommandLimits().v_max_mps
    assert v_max == 1.5
    world = make_walk_world(seed=3)
    try:
        world.run(0.7)
        world.controller.set_command(VelocityCommand(v_max, 0.0, 0.0))
        world.run(v_max / world.controller.cfg.limits.accel_v_up_mps2 + 1.0)  # the ramp, then 1 s to settle
        vx, z = [], []
        for k in range(int(round(4.0 / 0.002))):
            world.step()
            vx.append(world.base_velocity_body()[0][0])
            z.append(world.base_pose()[0][2])
    finally:
        world.close()
    # The bound: the steady forward speed (ground truth, 4 s ≈ 10 gait cycles) within 5 %.
    assert np.mean(vx) == pytest.approx(v_max, rel=0.05)
    assert not world.controller.events and min(z) > 0.25  # no fall, no sag


def test_turns_under_a_yaw_rate_command() -> None:
    ctrl, p0, p1, yaw0, yaw1, _ = _walk(VelocityCommand(0.0, 0.0, 1.0), 0.7, 2.0)
    turned = (yaw1 - yaw0 + math.pi) % (2 * math.pi) - math.pi
    # 2 s at 1 rad/s; ±25 % as above. Turning in place: little translation.
    assert turned == pytest.approx(2.0, rel=0.25)
    assert np.linalg.norm((p1 - p0)[:2]) < 0.3
    assert not ctrl.events


@pytest.mark.parametrize("n_feet", [2, 3, 4])
def test_vertical_force_distribution_is_least_squares(n_feet: int) -> None:
    from msotq.locomotion.controller import distribute_vertical_forces

    rng = np.random.default_rng(n_feet)
    xy = rng.uniform(-0.2, 0.2, size=(n_feet, 2))
    cols = [(1.0, y, -x) for x, y in xy]
    wrench = (120.0, 3.0, -2.0)
    ref = np.linalg.lstsq(np.array(cols).T, np.array(wrench), rcond=None)[0]  # min-norm LS
    np.testing.assert_allclose(distribute_vertical_forces(cols, wrench), ref, rtol=1e-6, atol=1e-6)


def test_collapse_is_reported_and_the_robot_stands_up_and_walks_on() -> None:
    """The trunk is dropped into a crouch mid-trot (a stand-in for a fall that leaves it on its
    feet): the controller must report the fall, stand up, say so, and trot again."""
    import pybullet as pb

    from msotq.locomotion.harness import make_walk_world
    from msotq.sim.robots import A1_JOINT_IDS

    world = make_walk_world(seed=5)
    try:
        world.controller.set_command(VelocityCommand(0.3, 0.0, 0.0))
        world.run(1.5)
        pos, _, _, _ = world.base_pose()
        body = world.robot.body_id
        pb.resetBasePositionAndOrientation(body, [pos[0], pos[1], 0.15], [0, 0, 0, 1])
        for jid, angle in zip(A1_JOINT_IDS, np.tile([0.0, 1.2, -2.5], 4)):
            pb.resetJointState(body, jid, float(angle), 0.0)
        world.run(5.0)
        kinds = [e.kind for e in world.controller.events]
        assert kinds[0] == "fall" and kinds[-1] == "recovered"
        assert world.controller.mode == Mode.TROT
        z = world.base_pose()[0][2]
        assert 0.25 < z < 0.36  # back at standing height (about 0.30 m)
    finally:
        world.close()


def test_trot_schedule_pairs_diagonals_and_keeps_the_duty_factor() -> None:
    from msotq.locomotion.gait import TrotScheduler

    sched = TrotScheduler(0.5, 0.6)
    ts = np.arange(0.0, 5.0, 0.002)
    stance = np.array([[ph < 0.6 for ph in sched.leg_phases(t)] for t in ts])
    np.testing.assert_array_equal(stance[:, 0], stance[:, 3])  # FR with RL
    np.testing.assert_array_equal(stance[:, 1], stance[:, 2])  # FL with RR
    assert stance.mean(axis=0) == pytest.approx([0.6] * 4, abs=0.01)
    assert stance.sum(axis=1).min() >= 2  # duty > 0.5: never fewer than two feet down


def test_swing_path_clears_and_lands_where_planned() -> None:
    from msotq.locomotion.gait import swing_fraction, swing_z

    s = np.linspace(0, 1, 101)
    z = np.array([swing_z(p, -0.28, -0.28, 0.08) for p in s])
    frac = np.array([swing_fraction(p) for p in s])
    assert z[0] == pytest.approx(-0.28) and z[-1] == pytest.approx(-0.28)
    assert z.max() == pytest.approx(-0.20, abs=1e-9)  # 8 cm clearance (issue: 6-10 cm)
    assert frac[0] == 0.0 and frac[-1] == pytest.approx(1.0)
    assert np.all(np.diff(frac) >= 0) and frac[50] == pytest.approx(0.8)


def test_raibert_foothold_terms() -> None:
    from msotq.locomotion.gait import raibert_foothold

    # At rest: under the hip. Walking at v with v measured = v commanded: v · T_st / 2 ahead.
    assert raibert_foothold(0.18, -0.13, 0, 0, 0, 0, 0, 0, 0.15, 0.03) == pytest.approx((0.18, -0.13))
    assert raibert_foothold(0.18, -0.13, 0.5, 0, 0, 0.5, 0, 0, 0.15, 0.03) == pytest.approx((0.255, -0.13))
    # Faster than commanded: step further out to brake. Turning left: the right front hip
    # moves forward and to the left (ω × r), and its foothold leads it by T_st / 2.
    fast = raibert_foothold(0.18, -0.13, 0.6, 0, 0, 0.5, 0, 0, 0.15, 0.03)
    assert fast[0] > 0.255 + 0.015
    turn = raibert_foothold(0.18, -0.13, 0, 0, 1.0, 0, 0, 1.0, 0.15, 0.03)
    assert turn[0] == pytest.approx(0.18 + 0.13 * 0.15) and turn[1] == pytest.approx(-0.13 + 0.18 * 0.15)


def test_driver_runs_the_controller_at_its_rate_and_the_motor_pd_between() -> None:
    from msotq.locomotion.harness import make_walk_world

    calls, sent = [], []
    world = make_walk_world(Locomotion(LocomotionConfig(control_rate_hz=250.0)))
    try:
        real_step = world.controller.step
        world.controller.step = lambda *a: calls.append(a[0]) or real_step(*a)
        real_send = pb.setJointMotorControlArray

        def spy(*a, **kw):
            sent.append((world.driver.read_encoders(), np.array(kw["forces"]), world.driver.last_command))
            return real_send(*a, **kw)

        pb.setJointMotorControlArray = spy
        try:
            world.run(1.0)
        finally:
            pb.setJointMotorControlArray = real_send
    finally:
        world.close()
    assert len(calls) == pytest.approx(250, abs=1)  # 500 Hz physics, every other tick
    assert np.allclose(np.diff(calls), 0.004)
    # Between the controller's ticks the torque follows the encoders through the last
    # command's PD (the motor drivers' part); it is not the torque of the tick before.
    off_ticks = sent[1::2]
    for (q, qd), tau, cmd in off_ticks:
        np.testing.assert_allclose(tau, cmd.torques_at(q, qd), atol=1e-9)
        assert np.all(np.abs(tau) <= TORQUE_LIMIT_NM + 1e-9)
    assert sum(not np.allclose(tau, cmd.torque_nm) for _, tau, cmd in off_ticks) > 0.9 * len(off_ticks)


def test_motor_pd_at_the_controllers_own_reading_gives_its_torque() -> None:
    """`JointCommand.torques_at` is the controller's own torque law, so the motor drivers
    and the controller agree at the controller's tick (standing and trotting)."""
    loco = Locomotion()
    rng = np.random.default_rng(0)
    for k in range(400):
        t = 0.002 * k
        q = STAND_POSE_RAD + rng.normal(0.0, 0.02, 12)
        qd = rng.normal(0.0, 0.5, 12)
        cmd = loco.step(t, q, qd, ImuSample(t, np.zeros(3), LEVEL_IMU_ACCEL))
        np.testing.assert_allclose(cmd.torques_at(q, qd), cmd.torque_nm, atol=1e-9)
    assert loco.mode.value == "trot"


def test_broken_encoder_reading_sends_no_nan_torque() -> None:
    loco = Locomotion()
    _tick(loco, 0.0)
    q = STAND_POSE_RAD.copy()
    q[4] = np.nan
    cmd = loco.step(0.002, q, np.zeros(12), ImuSample(0.002, np.zeros(3), LEVEL_IMU_ACCEL))
    assert np.all(np.isfinite(cmd.torque_nm)) and loco.stats.bad_sensor_ticks == 1
    bad_imu = ImuSample(0.004, np.array([np.nan, 0, 0]), LEVEL_IMU_ACCEL)
    cmd = loco.step(0.004, STAND_POSE_RAD, np.zeros(12), bad_imu)
    assert np.all(np.isfinite(cmd.torque_nm)) and loco.stats.bad_sensor_ticks == 2
