"""The C++ window bundle adjustment (`_core.stereo_window_ba`, backend "core") against the
GTSAM graph it replaces (backend "gtsam"), both through `optimise_window`; bad input."""

from __future__ import annotations

import numpy as np
import pytest

from msotq import _core
from msotq.geometry.se3 import exp_so3, log_so3, make_T
from msotq.slam.vo_window import Keyframe, optimise_window

# The sim's stereo camera: 320x240, 87° HFOV, 12 cm baseline.
W, H, FX, FY, CX, CY, B = 320, 240, 168.0, 168.0, 160.0, 120.0, 0.12
SIGMA_PX, HUBER_PX, ITERS, GYRO_RADPS = 1.0, 1.5, 5, 0.02


def _project(T: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pc = (X - T[:3, 3]) @ T[:3, :3]
    z = pc[:, 2]
    return np.stack([FX * pc[:, 0] / z + CX, FX * (pc[:, 0] - B) / z + CX, FY * pc[:, 1] / z + CY], 1), z


def _window(seed: int = 0, n_points: int = 120, mono: bool = True, outliers: bool = True, gyro: bool = True):
    """Five keyframes walking forward ~0.3 m apart with small turns, landmarks 2-10 m ahead,
    0.5 px noise; starts perturbed by ~2 cm / 0.5° (poses 1..4) and ~5 cm (points).
    Returns (keyframes at the start, landmarks at the start, true poses, true points)."""
    rng = np.random.default_rng(seed)
    truth = [make_T(exp_so3(np.array([0.01, 0.03, 0.005]) * k + rng.normal(0, 0.005, 3)),
                    np.array([0.02, 0.01, 0.3]) * k + rng.normal(0, 0.01, 3)) for k in range(5)]
    z = rng.uniform(2, 10, n_points)
    pts = np.stack([rng.uniform(-0.6, 0.6, n_points) * z, rng.uniform(-0.4, 0.4, n_points) * z, z], 1)
    kfs = []
    for k, T in enumerate(truth):
        uv, zc = _project(T, pts)
        ids = np.flatnonzero((zc > 0.5) & (uv[:, 0] > 0) & (uv[:, 0] < W) & (uv[:, 1] > 0)
                             & (uv[:, 2] > 0) & (uv[:, 2] < H))
        obs = uv[ids] + rng.normal(0, 0.5, (len(ids), 3))
        if mono:
            obs[rng.random(len(ids)) < 0.15, 1] = np.nan
        if outliers:  # gross mismatches, 10-30 px off: the Huber kernel must hold them down
            bad = rng.choice(len(ids), 3, replace=False)
            obs[bad] += rng.choice([-1, 1], (3, 3)) * rng.uniform(10, 30, (3, 3))
        R_gyro = None
        if gyro and k > 0:
            R_gyro = truth[k - 1][:3, :3].T @ T[:3, :3] @ exp_so3(rng.normal(0, 5e-4, 3))
        kfs.append(Keyframe(k, T.copy(), ids, obs, R_prev_cur_gyro=R_gyro, dt_from_prev_s=0.1))
    for kf, T in zip(kfs[1:], truth[1:]):  # keyframe 0 is the gauge: it stays true
        kf.T_world_cam = make_T(T[:3, :3] @ exp_so3(rng.normal(0, np.deg2rad(0.5) / np.sqrt(3), 3)),
                                T[:3, 3] + rng.normal(0, 0.02 / np.sqrt(3), 3))
    lm = {j: pts[j] + rng.normal(0, 0.05 / np.sqrt(3), 3) for j in range(n_points)}
    return kfs, lm, truth, pts


def _triangulated(kfs: list[Keyframe]) -> dict[int, np.ndarray]:
    """Each landmark from its first stereo observation, as the VO triangulates it."""
    lm: dict[int, np.ndarray] = {}
    for kf in kfs:
        for j, (ul, ur, v) in zip(kf.landmark_ids.tolist(), kf.obs_px):
            if j not in lm and np.isfinite(ur) and ul - ur > 1.0:
                z = FX * B / (ul - ur)
                lm[j] = kf.T_world_cam[:3, :3] @ np.array([(ul - CX) * z / FX, (v - CY) * z / FY, z]) \
                    + kf.T_world_cam[:3, 3]
    return lm


def _run(kfs, lm, backend: str, gyro: bool = True):
    return optimise_window(kfs, lm, FX, FY, CX, CY, B, SIGMA_PX, HUBER_PX, ITERS,
                           GYRO_RADPS if gyro else None, backend=backend)


def _pose_errors(poses, truth) -> tuple[float, float]:
    """Mean translation (m) and rotation (deg) error of keyframes 1..K-1."""
    dt = [np.linalg.norm(P[:3, 3] - T[:3, 3]) for P, T in zip(poses[1:], truth[1:])]
    dr = [np.linalg.norm(log_so3(P[:3, :3].T @ T[:3, :3])) for P, T in zip(poses[1:], truth[1:])]
    return float(np.mean(dt)), float(np.rad2deg(np.mean(dr)))


def _assert_backends_agree(core, ref, point_tol_m: float) -> None:
    (Pc, Xc), (Pg, Xg) = core, ref
    assert Xc.keys() == Xg.keys() and len(Xc) > 0
    for a, b in zip(Pc, Pg):
        assert np.linalg.norm(a[:3, 3] - b[:3, 3]) < 1e-3
        assert np.rad2deg(np.linalg.norm(log_so3(a[:3, :3].T @ b[:3, :3]))) < 0.05
    assert max(np.linalg.norm(Xc[j] - Xg[j]) for j in Xc) < point_tol_m


# Tolerances: both backends minimise the same cost with the same LM schedule; they differ
# only in the pose retraction (GTSAM's Pose3 Expmap couples the translation update with the
# rotation, ours is t + R ρ) and rounding, which vanish as the steps do. Poses must agree to
# 1 mm / 0.05°. Points get 3 mm: a landmark 10 m away is pinned in depth only to ~±2.5 m per
# view (0.5 px of disparity), so a last step that differs by a hair moves it much more along
# its ray than any pose moves.
POINT_TOL_M = 3e-3


def test_matches_gtsam_with_mono_outliers_and_gyro() -> None:
    kfs, lm, truth, pts = _window(seed=0)
    core, ref = _run(kfs, lm, "core"), _run(kfs, lm, "gtsam")
    _assert_backends_agree(core, ref, POINT_TOL_M)
    t0, r0 = _pose_errors([kf.T_world_cam for kf in kfs], truth)
    for poses, _ in (core, ref):
        t1, r1 = _pose_errors(poses, truth)
        assert t1 < 0.6 * t0 and r1 < 0.5 * r0
    # The points start 5 cm off, closer to the truth than 0.5 px can pin a landmark 10 m away
    # (see POINT_TOL_M), so the view moves them off it: their gain is judged from a VO-like
    # start in test_points_from_single_view_triangulation.


def test_points_from_single_view_triangulation() -> None:
    kfs, _, truth, pts = _window(seed=0)
    lm = _triangulated(kfs)
    core, ref = _run(kfs, lm, "core"), _run(kfs, lm, "gtsam")
    _assert_backends_agree(core, ref, POINT_TOL_M)
    err0 = np.median([np.linalg.norm(lm[j] - pts[j]) for j in core[1]])
    for _, points in (core, ref):
        assert np.median([np.linalg.norm(points[j] - pts[j]) for j in points]) < 0.3 * err0


def test_matches_gtsam_stereo_only_without_gyro() -> None:
    kfs, lm, truth, _ = _window(seed=1, mono=False, gyro=False)
    core, ref = _run(kfs, lm, "core", gyro=False), _run(kfs, lm, "gtsam", gyro=False)
    _assert_backends_agree(core, ref, POINT_TOL_M)
    t0, r0 = _pose_errors([kf.T_world_cam for kf in kfs], truth)
    for poses, _ in (core, ref):
        t1, r1 = _pose_errors(poses, truth)
        assert t1 < 0.8 * t0 and r1 < 0.5 * r0


@pytest.mark.parametrize("backend", ["core", "gtsam"])
def test_too_few_landmarks_returns_the_inputs(backend: str) -> None:
    kfs, lm, _, _ = _window(seed=2)
    seen_twice = sorted(set(kfs[0].landmark_ids.tolist()) & set(kfs[1].landmark_ids.tolist()))
    few = {j: lm[j] for j in seen_twice[:9]}  # 9 < 10 usable landmarks
    poses, points = _run(kfs, few, backend)
    assert points == {}
    assert all(P is kf.T_world_cam for P, kf in zip(poses, kfs))


def test_landmark_behind_the_cameras_is_switched_off_as_in_gtsam() -> None:
    """GTSAM does not throw for a landmark behind a camera: its projection factors return a
    constant residual with zero Jacobians (cheirality), so the landmark stays put and the rest
    is refined. The core does the same."""
    kfs, lm, truth, _ = _window(seed=3)
    j_bad = int(kfs[0].landmark_ids[0])
    lm = dict(lm)
    lm[j_bad] = np.array([0.0, 0.0, -5.0])  # behind every keyframe of the window
    core, ref = _run(kfs, lm, "core"), _run(kfs, lm, "gtsam")
    assert core[1] and ref[1]  # neither gave up
    _assert_backends_agree(core, ref, POINT_TOL_M)
    np.testing.assert_array_equal(core[1][j_bad], lm[j_bad])
    np.testing.assert_allclose(ref[1][j_bad], lm[j_bad], atol=1e-12)
    t0, _ = _pose_errors([kf.T_world_cam for kf in kfs], truth)
    assert _pose_errors(core[0], truth)[0] < 0.6 * t0


def _core_args(**over):
    kfs, lm, _, _ = _window(seed=4, n_points=30)
    ids = sorted(lm)
    obs_index = np.concatenate([np.stack([np.full(len(kf.landmark_ids), k), kf.landmark_ids], 1)
                                for k, kf in enumerate(kfs)])
    args = dict(poses=np.stack([kf.T_world_cam for kf in kfs]), points=np.stack([lm[j] for j in ids]),
                obs_index=obs_index, obs_px=np.concatenate([kf.obs_px for kf in kfs]),
                gyro_R_prev_cur=np.stack([kf.R_prev_cur_gyro for kf in kfs[1:]]),
                gyro_sigma_rad=np.full(4, 2e-3), fx=FX, fy=FY, cx=CX, cy=CY, baseline_m=B,
                pixel_sigma_px=SIGMA_PX, huber_px=HUBER_PX, max_iterations=ITERS)
    args.update(over)
    return args


def test_core_direct_call_reduces_the_cost() -> None:
    out = _core.stereo_window_ba(**_core_args())
    assert out["ok"] and 1 <= out["iterations"] <= ITERS
    assert out["cost"] < 0.8 * out["initial_cost"]  # most of what is left is the outliers' Huber cost
    assert out["poses"].shape == (5, 4, 4) and out["points"].shape == (30, 3)
    np.testing.assert_array_equal(out["poses"][0], _core_args()["poses"][0])  # the gauge


@pytest.mark.parametrize("over, message", [
    (dict(poses=np.zeros((5, 3, 4))), "poses"),
    (dict(poses=np.stack([np.eye(4)]), gyro_R_prev_cur=None, gyro_sigma_rad=None), "K >= 2"),
    (dict(obs_index=np.array([[5, 0]] * 3), obs_px=np.full((3, 3), 100.0)), "kf index"),
    (dict(obs_index=np.array([[0, 30]]), obs_px=np.full((1, 3), 100.0)), "point index"),
    (dict(pixel_sigma_px=0.0), "pixel_sigma_px"),
    (dict(huber_px=-1.0), "huber_px"),
    (dict(gyro_sigma_rad=np.full(3, 1e-3)), "gyro_sigma_rad"),
    (dict(points=np.full((30, 3), np.nan)), "points"),
])
def test_core_rejects_bad_input(over, message) -> None:
    with pytest.raises(ValueError, match=message):
        _core.stereo_window_ba(**_core_args(**over))


def test_unknown_backend_is_rejected() -> None:
    kfs, lm, _, _ = _window(seed=0)
    with pytest.raises(ValueError, match="backend"):
        _run(kfs, lm, "ceres")
