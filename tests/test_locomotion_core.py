"""The C++ trot tick (`CoreLocomotion`) against its Python reference, tick by tick and bit for bit:
the closed loop is chaotic, so one different rounding would send a run elsewhere.
"""

import math

import numpy as np
import pytest

from msotq.config.locomotion import LocomotionConfig
from msotq.locomotion.constants import STAND_POSE_RAD
from msotq.locomotion.controller import Locomotion, Mode
from msotq.locomotion.core_controller import CoreLocomotion
from msotq.locomotion.factory import make_locomotion
from msotq.types import ImuSample, VelocityCommand

LEVEL_IMU_ACCEL = np.array([0.0, 0.0, 9.81])


def _wavy(t: float) -> VelocityCommand:
    return VelocityCommand(0.8 * math.sin(0.5 * t), 0.25 * math.sin(0.9 * t + 1.0), math.sin(0.3 * t), t)


def _walk_log(ctrl: Locomotion, duration_s: float, push_at_s: float | None, modes: list | None = None,
              command=_wavy):
    """Every tick's (torque, q_des, kp, kd, ff) over a walk with changing commands in all three axes
    and a sideways shove that knocks the A1 over; each tick's (time, mode) into `modes` if given."""
    from msotq.locomotion.harness import make_walk_world

    world = make_walk_world(ctrl, seed=1)
    rows = []
    step = ctrl.step

    def logged(*args):
        c = step(*args)
        if modes is not None:
            modes.append((args[0], ctrl.mode))
        rows.append(np.concatenate([c.torque_nm, c.q_des_rad, c.kp_nm_per_rad, c.kd_nms_per_rad, c.tau_ff_nm]))
        return c

    ctrl.step = logged
    try:
        for i in range(int(round(duration_s / 0.002))):
            t = world.t_s
            if i % 25 == 0:  # 20 Hz, the follower's rate
                ctrl.set_command(command(t))
            if push_at_s is not None and push_at_s <= t < push_at_s + 0.15:
                world.push((0.0, 900.0, 0.0))
            world.step()
        return np.array(rows), world.base_pose()[0]
    finally:
        world.close()


def test_core_ticks_equal_the_reference_bit_for_bit_through_a_fall_and_recovery() -> None:
    ref, core = Locomotion(), CoreLocomotion()
    rows_ref, p_ref = _walk_log(ref, 10.0, push_at_s=2.0)
    rows_core, p_core = _walk_log(core, 10.0, push_at_s=2.0)
    assert rows_ref.shape == rows_core.shape == (2500, 60)
    mismatched = np.nonzero((rows_ref != rows_core).any(axis=1))[0]
    assert mismatched.size == 0, f"first different tick: {mismatched[:1]}"
    np.testing.assert_array_equal(p_ref, p_core)  # the same physics followed
    # The shove must have exercised the Python recovery path and the hand-back to the core.
    kinds = [e.kind for e in ref.events]
    assert kinds[0] == "fall" and kinds[-1] == "recovered"
    assert [(e.kind, e.stamp_s, e.detail) for e in core.events] == [(e.kind, e.stamp_s, e.detail) for e in ref.events]
    assert core.mode == ref.mode == Mode.TROT
    assert core.state == ref.state
    np.testing.assert_array_equal(core.command, ref.command)


def test_core_follows_the_reference_into_the_fast_trot_and_back() -> None:
    """Forward speed swept 0.2 to 1.5 m/s and back: the fast trot's blend (cycle, reach, odometry) alike."""
    ref, core = Locomotion(), CoreLocomotion()
    cycles = []

    def fast(t: float) -> VelocityCommand:
        cycles.append(ref._cycle_s)  # the reference's followed cycle, read while it walks
        return VelocityCommand(0.85 - 0.65 * math.cos(0.8 * t), 0.0, 0.2 * math.sin(0.4 * t), t)

    rows_ref, p_ref = _walk_log(ref, 8.0, None, command=fast)
    g = ref.cfg.gait
    assert min(cycles) == pytest.approx(g.fast_cycle_s) and cycles[-1] == g.cycle_s  # fully in and out
    assert not ref.events
    rows_core, p_core = _walk_log(core, 8.0, None, command=fast)
    mismatched = np.nonzero((rows_ref != rows_core).any(axis=1))[0]
    assert mismatched.size == 0, f"first different tick: {mismatched[:1]}"
    np.testing.assert_array_equal(p_ref, p_core)


def test_both_backends_stand_until_the_startup_settle_time_with_the_same_bits() -> None:
    """`startup_settle_s` (the closed loop's `mission.startup_s`): both controllers stand until
    then, commands or not, and trot from the first tick after it, tick for tick alike."""
    logs = {}
    for name, ctrl in (("ref", Locomotion(startup_settle_s=1.2)), ("core", CoreLocomotion(startup_settle_s=1.2))):
        modes: list = []
        rows, _ = _walk_log(ctrl, 2.0, push_at_s=None, modes=modes)
        logs[name] = rows, modes
    (rows_ref, modes_ref), (rows_core, modes_core) = logs["ref"], logs["core"]
    assert rows_ref.tobytes() == rows_core.tobytes()
    assert modes_ref == modes_core
    first_trot_s = next(t for t, mode in modes_ref if mode == Mode.TROT)
    assert all(mode == Mode.STAND for t, mode in modes_ref if t < first_trot_s)
    assert 1.2 <= first_trot_s <= 1.21, first_trot_s
    with pytest.raises(ValueError, match="startup_settle_s"):
        Locomotion(startup_settle_s=-1.0)


def test_core_ramps_speed_up_and_braking_at_their_own_rates_as_the_reference_does() -> None:
    # The default sets both forward rates equal; the gentle speed-up tried in
    # docs/decisions/locomotion-speed-ramps.md tells them apart.
    from msotq.config.locomotion import CommandLimits, LocomotionConfig

    cfg = LocomotionConfig(limits=CommandLimits(accel_v_up_mps2=0.25, lateral_cap_from_v_mps=0.7))
    ref, core = Locomotion(cfg), CoreLocomotion(cfg)
    rows_ref, p_ref = _walk_log(ref, 6.0, push_at_s=None)
    rows_core, p_core = _walk_log(core, 6.0, push_at_s=None)
    assert rows_ref.shape == rows_core.shape == (1500, 60)
    np.testing.assert_array_equal(rows_ref, rows_core)
    np.testing.assert_array_equal(p_ref, p_core)
    np.testing.assert_array_equal(core.command, ref.command)
    default_rows, _ = _walk_log(CoreLocomotion(), 6.0, push_at_s=None)
    assert not np.array_equal(default_rows, rows_core)  # the rates did change the walk


def test_broken_readings_are_handled_as_the_reference_does() -> None:
    """A NaN first IMU sample (before the filter is levelled), a NaN encoder and a NaN gyro."""
    ref, core = Locomotion(), CoreLocomotion()
    bad_imu = ImuSample(0.0, np.array([np.nan, 0.0, 0.0]), LEVEL_IMU_ACCEL)
    q_bad = STAND_POSE_RAD.copy()
    q_bad[4] = np.nan
    ticks = [(0.0, STAND_POSE_RAD, bad_imu)]
    ticks += [(0.002 * k, STAND_POSE_RAD, ImuSample(0.002 * k, np.zeros(3), LEVEL_IMU_ACCEL)) for k in range(1, 6)]
    ticks += [(0.012, q_bad, ImuSample(0.012, np.zeros(3), LEVEL_IMU_ACCEL)), (0.014, STAND_POSE_RAD, bad_imu)]
    for t, q, imu in ticks:
        a, b = ref.step(t, q, np.zeros(12), imu), core.step(t, q, np.zeros(12), imu)
        np.testing.assert_array_equal(a.torque_nm, b.torque_nm)
        np.testing.assert_array_equal(a.q_des_rad, b.q_des_rad)
        assert np.all(np.isfinite(b.torque_nm))
    assert core.stats.bad_sensor_ticks == ref.stats.bad_sensor_ticks == 3


def test_the_core_rejects_bad_input() -> None:
    core = CoreLocomotion()
    with pytest.raises(ValueError, match="q: expected 12"):
        core.step(0.0, np.zeros(11), np.zeros(12), None)
    from msotq import _core
    from msotq.locomotion.controller import distribute_vertical_forces

    with pytest.raises(ValueError, match="gyro: expected 3"):  # ImuSample checks this before the core
        core._core.step(0.0, STAND_POSE_RAD, np.zeros(12), 0.0, np.zeros(2), LEVEL_IMU_ACCEL)

    with pytest.raises(ValueError, match="missing cycle_s"):
        _core.TrotController({}, distribute_vertical_forces)


def test_backend_selects_the_controller() -> None:
    assert type(make_locomotion(LocomotionConfig())) is CoreLocomotion
    assert type(make_locomotion(LocomotionConfig(backend="python"))) is Locomotion
