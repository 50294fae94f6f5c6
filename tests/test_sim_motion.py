"""The A1's motion sources: the kinematic follower keeps behind the target; the walking gait
plugs in through `WalkingMotion`."""

import numpy as np
import pytest

from msotq.config import load_config
from msotq.sim.simulation import Simulation


def test_kinematic_follower_stays_behind_the_target_and_vibrates() -> None:
    cfg = load_config(overrides={"sim": {"world": {"scenario": "open"}}})
    sim = Simulation(cfg, seed=3, horizon_s=6.0, sensors=frozenset())
    try:
        gts = [sim.step().gt for _ in range(int(5.0 * 500))]
    finally:
        sim.close()
    base = np.array([g.T_world_base[:3, 3] for g in gts])
    target = np.array([g.T_world_target[:3, 3] for g in gts])
    dist = np.linalg.norm(base[:, :2] - target[:, :2], axis=1)
    speed = np.linalg.norm(np.diff(base[:, :2], axis=0), axis=1) * 500
    # Never closer than ~the follow distance along the path (a chord may be shorter at corners),
    # never faster than the configured 0.5 m/s, and it does move.
    assert dist.min() > 1.5 and speed.max() <= 0.5 + 1e-6 and np.linalg.norm(base[-1] - base[0]) > 0.5
    # Gait-like vibration while walking: a trot bounce of about +-1 cm about the stand height.
    walking = np.concatenate([[False], speed > 0.3])
    assert 0.005 < np.std(base[walking, 2]) < 0.02


@pytest.mark.slow
def test_walking_gait_plugs_in() -> None:
    """3 s with msotq.locomotion driving the A1 (torques in physics): it stands, then walks
    forward at a 0.4 m/s command. Slow: the gait runs at 500 Hz in Python."""
    from msotq.locomotion.factory import make_locomotion
    from msotq.locomotion.walking import WalkingMotion
    from msotq.types import VelocityCommand

    cfg = load_config(overrides={"sim": {"world": {"scenario": "open"}}})
    loco = make_locomotion(cfg.locomotion)
    sim = Simulation(cfg, seed=1, horizon_s=4.0, base_motion=WalkingMotion(loco), sensors=frozenset({"imu"}))
    try:
        for i in range(1500):
            if i == 250:
                loco.set_command(VelocityCommand(0.4, 0.0, 0.0))
            st = sim.step()
    finally:
        sim.close()
    p = st.gt.T_world_base[:3, 3]
    assert p[0] - sim.spec.a1_start_xyyaw[0] > 0.5 and p[2] > 0.2


def test_fault_injection_drops_lidar_and_blacks_out_cameras() -> None:
    # Small images and sweeps keep it quick; the fault logic does not depend on their size.
    over = {"sim": {"world": {"scenario": "open"}, "rgbd": {"width": 80, "height": 60},
                    "stereo": {"width": 80, "height": 60}, "lidar": {"azimuth_steps": 128},
                    "faults": {"lidar_dropout_start_s": 0.1, "lidar_dropout_duration_s": 0.15,
                               "camera_blackout_start_s": 0.2, "camera_blackout_duration_s": 0.1}}}
    sim = Simulation(load_config(overrides=over), seed=1, horizon_s=1.0,
                     sensors=frozenset({"lidar", "rgbd", "stereo"}))
    try:
        steps = [sim.step() for _ in range(250)]
    finally:
        sim.close()
    scans = [s.lidar.stamp_s for s in steps if s.lidar is not None]
    # Sweeps starting at 0, 0.3 and 0.4 s survive; those overlapping [0.1, 0.25) are dropped.
    assert np.allclose(scans, [0.0, 0.3, 0.4])
    frames = [s.rgbd for s in steps if s.rgbd is not None]
    pairs = [s.stereo for s in steps if s.stereo is not None]
    for f in frames:
        dark = 0.2 <= f.color.stamp_s < 0.3
        assert (f.color.pixels.max() == 0) == dark
        assert np.isnan(f.depth.depth_m).all() == dark
    for p in pairs:
        assert (p.left.max() == 0 and p.right.max() == 0) == (0.2 <= p.stamp_s < 0.3)
