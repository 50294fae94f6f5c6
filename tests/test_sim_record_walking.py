"""Recordings with the A1 walking (`locomotion.walking.WalkingFollower`), steered on its own
dead-reckoned pose; ground truth (gt_base.tum, the route, contacts) only judges the run.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from msotq.config import load_config
from msotq.errors import InputError

DURATION_S = 5.0


@pytest.fixture(scope="module")
def walking_recording(tmp_path_factory):
    from msotq.locomotion.walking import WalkingFollower
    from msotq.sim.bag_recorder import record_run

    # A coarse LiDAR keeps the test quick; the walking does not depend on the point count.
    cfg = load_config(overrides={"sim": {"lidar": {"azimuth_steps": 128}}})
    motion = WalkingFollower(cfg.sim.a1_motion, cfg.locomotion)
    out = tmp_path_factory.mktemp("walk") / "rec"
    summary = record_run(cfg, seed=1, duration_s=DURATION_S, out_dir=out, progress=False, base_motion=motion,
                         sensors=frozenset({"lidar", "imu"}))
    return out, summary, motion


def test_walking_recording_follows_the_route_without_falling(walking_recording) -> None:
    from msotq.io.tum import read_tum
    from msotq.sim.a1_motion import cross_track_m

    out, _, motion = walking_recording
    saved = json.loads((out / "summary.json").read_text())
    assert saved["a1_motion"] == "walking" and saved["falls"] == 0 and saved["collisions"] == 0
    assert not motion.locomotion.events
    gt = read_tum(out / "gt_base.tum")
    xy = gt.positions[:, :2]
    route = motion.route
    # Forward progress along the route: the target starts one follow distance ahead and
    # accelerates away, so the A1 (standing up for ~0.6 s first) covers over 1 m in 5 s.
    d = np.linalg.norm(route.xy_m - xy[-1], axis=1)
    progress_m = route.s_m[int(np.argmin(d))]
    assert progress_m > 1.0
    # On the route: pure pursuit on dead reckoning keeps within 15 cm here (a trot sways
    # its base ±2-3 cm sideways; the dead-reckoning drift after a few metres is ~3 %).
    assert cross_track_m(route, xy[::10]).max() < 0.15
    # The base stays at the trot's height (0.28 m commanded; no fall, no sag).
    assert gt.positions[:, 2].min() > 0.2
    # The dead-reckoned estimate is written next to the ground truth and stays close to it.
    est = read_tum(out / "a1_leg_odometry.tum")
    assert len(est.stamps_s) == len(gt.stamps_s)
    assert saved["motion_eval"]["drift_max_m"] < 0.3


def test_walking_recording_imu_shows_the_gait(walking_recording) -> None:
    from msotq.io import open_dataset

    out = walking_recording[0]
    with open_dataset(out) as ds:
        imu = ds.imu()
    t = imu.stamp_s
    trot = t > 1.5  # standing up and settling take the first ~0.6 s; leave margin
    acc = imu.accel_mps2[trot] - imu.accel_mps2[trot].mean(axis=0)
    rate = 1.0 / np.median(np.diff(t))
    lateral = acc[:, 1]
    win = np.hanning(len(lateral))
    amp = np.abs(np.fft.rfft(lateral * win)) * 2.0 / win.sum()
    f = np.fft.rfftfreq(len(lateral), 1.0 / rate)
    gait_hz = 1.0 / load_config().locomotion.gait.cycle_s
    band = (f > 0.5) & (f < 20.0)
    near = band & (np.abs(f - gait_hz) < 0.4)
    # The body sways once per gait cycle: a lateral line at the gait frequency (about 1.9 m/s² in
    # bench.locomotion) far above the floor; foot strikes shake z at about 2 m/s² RMS.
    assert amp[near].max() > 0.8 and amp[near].max() > 10.0 * np.median(amp[band])
    assert acc[:, 2].std() > 1.0


def test_walking_needs_the_imu(tmp_path) -> None:
    from msotq.locomotion.walking import make_base_motion

    with pytest.raises(InputError, match="needs the imu"):
        make_base_motion(load_config(), sensors=frozenset({"lidar"}))
