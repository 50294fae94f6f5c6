"""`--mode rgbd`: the VO with depth from a depth image, on the synthetic room (exact depth)."""

from __future__ import annotations

import numpy as np
import pytest

from msotq.calibration import Calibration
from msotq.config.vo import VoConfig
from msotq.errors import InputError
from msotq.eval.ape import ape
from msotq.slam.vo import VoState
from msotq.slam.vo_rgbd import RgbdVO, depth_at
from msotq.slam.vo_synth import make_sequence
from msotq.types import CameraInfo, DepthImage, Image, RgbdFrame, Trajectory


@pytest.fixture(scope="module")
def seq():
    # 4 s of walking at 0.5 m/s (2 m of path), 40 frames at 10 Hz, 320x240: the stereo test's walk.
    return make_sequence(40, seed=1, supersample=1)


def _rgbd(seq) -> tuple[Calibration, list[RgbdFrame]]:
    cam = seq.calibration.cam_left
    info = CameraInfo(cam.width, cam.height, cam.K, np.zeros(5), "cam_rgbd")
    cal = Calibration(T_base_cam_rgbd=seq.calibration.T_base_cam_left, cam_rgbd=info)
    frames = []
    for pair, depth in zip(seq.pairs, seq.depths):
        d = np.where(np.isfinite(depth), depth, np.nan).astype(np.float32)
        frames.append(RgbdFrame(Image(pair.stamp_s, pair.left), DepthImage(pair.stamp_s, d), info))
    return cal, frames


def test_rgbd_vo_tracks_the_walk_within_ape(seq):
    cal, frames = _rgbd(seq)
    vo = RgbdVO.from_config(VoConfig(), cal)
    ests, states = [], []
    for f in frames:
        ests.append(vo.process(f))
        states.append(vo.status.state)
    assert VoState.LOST not in states and all(e.valid for e in ests)
    est = Trajectory.from_poses([e.stamp_s for e in ests], [e.T_world_base for e in ests])
    gt = Trajectory.from_poses([f.stamp_s for f in frames], seq.gt_T_world_base)
    res = ape(gt, est)
    # Exact depth (no stereo matching noise) and 1 px image noise over 2 m: the stereo VO's
    # own bar on this walk (3 cm, 1.5 % of the path) holds.
    assert res.n == len(frames) and res.rmse < 0.03, res


def test_depth_at_rejects_holes_and_edges():
    depth = np.full((20, 20), 2.0, dtype=np.float32)
    depth[:, 10:] = 4.0  # a depth edge between columns 9 and 10
    depth[5, 5] = np.nan
    z = depth_at(depth, np.array([[3.0, 3.0], [5.2, 4.6], [9.4, 12.0], [15.0, 15.0]]), max_step=0.05)
    assert z[0] == pytest.approx(2.0) and z[3] == pytest.approx(4.0)
    assert np.isnan(z[1]) and np.isnan(z[2])  # next to a hole; on the edge


def test_rgbd_vo_refuses_distorted_or_mis_sized_input(seq):
    cal, frames = _rgbd(seq)
    bad = Calibration(cam_rgbd=CameraInfo(320, 240, cal.cam_rgbd.K, np.array([0.1, 0, 0, 0, 0])))
    with pytest.raises(InputError, match="distortion"):
        RgbdVO.from_config(VoConfig(), bad)
    vo = RgbdVO.from_config(VoConfig(), cal)
    f = frames[0]
    small = RgbdFrame(f.image, DepthImage(f.stamp_s, f.depth.depth_m[:100]), f.info)
    with pytest.raises(InputError, match="expected 320x240"):
        vo.process(small)
