"""View anchors of the RGB-D VO: a revisited view gives its pose back, and corrections are partial."""

from __future__ import annotations

import numpy as np
import pytest

from msotq.config.vo import OrbConfig, RgbdAnchorConfig
from msotq.geometry.se3 import exp_so3, inv_se3, log_so3, make_T
from msotq.slam.vo_anchors import ViewAnchors, partial_correction
from msotq.slam.vo_features import OrbDetector
from msotq.slam.vo_rgbd import depth_at
from msotq.slam.vo_synth import StereoRenderer, pinhole, room_scene

# A camera 2.5 m from the room's +x wall, looking at it (optical z along world +x, y down).
R_WORLD_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
T_FIRST = make_T(R_WORLD_CAM, np.array([2.5, 0.3, 0.9]))


def _angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(log_so3(R))))


@pytest.fixture(scope="module")
def renderer():
    cam = pinhole(640, 480, 62.0)
    return cam, StereoRenderer(room_scene(np.random.default_rng(3)), cam, 0.1, seed=3, supersample=1)


def _view(renderer, T_world_cam):
    """ORB pixels, camera-frame points (exact depth) and descriptors of one rendered view."""
    cam, r = renderer
    grey, depth = r.render_view(T_world_cam)
    f = OrbDetector(OrbConfig()).detect(grey)
    z = depth_at(np.where(np.isfinite(depth), depth, np.nan), f.xy_px, 0.05)
    ok = np.isfinite(z) & (z < 4.0)
    xy, z = f.xy_px[ok], z[ok]
    X = np.column_stack([(xy[:, 0] - cam.cx) / cam.fx * z, (xy[:, 1] - cam.cy) / cam.fy * z, z])
    return xy, X, f.descriptors[ok]


def test_partial_correction_moves_the_camera_the_given_fraction():
    rng = np.random.default_rng(0)
    for _ in range(5):
        T = make_T(exp_so3(rng.normal(0, 0.5, 3)), rng.normal(0, 1, 3))
        T_meas = make_T(exp_so3(rng.normal(0, 0.05, 3)), rng.normal(0, 0.05, 3)) @ T
        np.testing.assert_allclose(partial_correction(T, T_meas, 1.0) @ T, T_meas, atol=1e-9)
        half = partial_correction(T, T_meas, 0.5) @ T
        np.testing.assert_allclose(half[:3, 3], 0.5 * (T[:3, 3] + T_meas[:3, 3]), atol=1e-9)
        assert _angle_deg(half[:3, :3] @ T[:3, :3].T) == pytest.approx(
            0.5 * _angle_deg(T_meas[:3, :3] @ T[:3, :3].T), rel=1e-6)


def test_a_revisited_view_gives_back_its_pose(renderer):
    cam, _ = renderer
    anchors = ViewAnchors(RgbdAnchorConfig(), cam.K, ransac_reproj_px=2.0, huber_px=1.5)
    assert anchors.add_if_new(T_FIRST, *_view(renderer, T_FIRST)[1:])
    # The camera comes back 6 deg turned and 4 cm moved; the VO believes it drifted 2 deg and 3 cm.
    T_true = T_FIRST @ make_T(exp_so3(np.radians([1.0, 6.0, 0.5])), np.array([0.04, -0.01, 0.02]))
    T_drifted = make_T(exp_so3(np.radians([0.0, 2.0, 0.0])), np.array([0.03, 0.0, 0.0])) @ T_true
    xy, X, desc = _view(renderer, T_true)
    T_found = anchors.locate(T_drifted, xy, X, desc)
    assert T_found is not None
    # Exact depth and 1 grey-level image noise: a PnP on a few hundred corners is good to a few mm.
    D = inv_se3(T_true) @ T_found
    assert np.linalg.norm(D[:3, 3]) < 0.01 and _angle_deg(D[:3, :3]) < 0.2
    # spacing_deg is 5: a view 2 deg from the anchor adds none, this one (6 deg away) does.
    T_near = T_FIRST @ make_T(exp_so3(np.radians([0.0, 2.0, 0.0])), np.zeros(3))
    assert not anchors.add_if_new(T_near, X, desc)
    assert anchors.add_if_new(T_found, X, desc) and len(anchors.anchors) == 2


def test_a_wrong_match_far_from_the_vo_pose_is_refused(renderer):
    cam, _ = renderer
    anchors = ViewAnchors(RgbdAnchorConfig(), cam.K, ransac_reproj_px=2.0, huber_px=1.5)
    anchors.add_if_new(T_FIRST, *_view(renderer, T_FIRST)[1:])
    xy, X, desc = _view(renderer, T_FIRST)
    # The VO's pose 15 deg off (past max_turn_deg 10) but the view still in range of the anchor.
    T_vo = T_FIRST @ make_T(exp_so3(np.radians([0.0, 15.0, 0.0])), np.zeros(3))
    assert anchors.locate(T_vo, xy, X, desc) is None
    assert anchors.locate(T_FIRST, xy, X, desc) is not None
