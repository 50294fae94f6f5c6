"""Local bundle adjustment over the last K keyframes (stereo and monocular projection factors).

The oldest keyframe fixes the gauge; landmarks seen twice in the window take part, and a gyro ties
consecutive keyframes by integrated rotation. Backends: "core" (C++ Schur-complement LM, ~1 ms) and
"gtsam" (its reference, ~25x slower); both drop observations behind the camera rather than fail.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import gtsam
import numpy as np

from msotq import _core
from msotq.geometry.se3 import inv_se3


@dataclass
class Keyframe:
    """A keyframe's pose and what it saw: landmark ids with (uL, uR, v); uR is NaN for a
    landmark seen in the left image only."""

    index: int
    T_world_cam: np.ndarray
    landmark_ids: np.ndarray
    obs_px: np.ndarray  # (N, 3): uL, uR, v
    R_prev_cur_gyro: np.ndarray | None = None  # gyro rotation from the previous keyframe
    dt_from_prev_s: float = 0.1
    new_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # triangulated here


def optimise_window(keyframes: list[Keyframe], landmarks_world: dict[int, np.ndarray],
                    fx: float, fy: float, cx: float, cy: float, baseline_m: float,
                    pixel_sigma_px: float, huber_px: float, max_iterations: int,
                    gyro_sigma_radps: float | None,
                    backend: Literal["core", "gtsam"] = "core") -> tuple[list[np.ndarray], dict[int, np.ndarray]]:
    """Refined `T_world_cam` per keyframe and landmark positions; the inputs unchanged when too little to
    optimise or indeterminate (the core's system does not factor; GTSAM raises)."""
    poses_in = [kf.T_world_cam for kf in keyframes]
    if len(keyframes) < 2:
        return poses_in, {}
    counts: dict[int, int] = {}
    for kf in keyframes:
        for j in kf.landmark_ids.tolist():
            counts[j] = counts.get(j, 0) + 1
    used = {j for j, c in counts.items() if c >= 2 and j in landmarks_world}
    if len(used) < 10:
        return poses_in, {}
    if backend == "core":
        return _optimise_core(keyframes, landmarks_world, used, fx, fy, cx, cy, baseline_m, pixel_sigma_px,
                              huber_px, max_iterations, gyro_sigma_radps)
    if backend == "gtsam":
        return _optimise_gtsam(keyframes, landmarks_world, used, fx, fy, cx, cy, baseline_m, pixel_sigma_px,
                               huber_px, max_iterations, gyro_sigma_radps)
    raise ValueError(f"optimise_window: unknown backend {backend!r}")


def _gyro_sigma_rad(kf: Keyframe, gyro_sigma_radps: float | None) -> float | None:
    if gyro_sigma_radps is None or kf.R_prev_cur_gyro is None:
        return None
    return max(gyro_sigma_radps * kf.dt_from_prev_s, 1e-6)


def _optimise_core(keyframes: list[Keyframe], landmarks_world: dict[int, np.ndarray], used: set[int],
                   fx: float, fy: float, cx: float, cy: float, baseline_m: float,
                   pixel_sigma_px: float, huber_px: float, max_iterations: int,
                   gyro_sigma_radps: float | None) -> tuple[list[np.ndarray], dict[int, np.ndarray]]:
    ids = np.array(sorted(used), dtype=np.int64)
    obs_index, obs_px = [], []
    for k, kf in enumerate(keyframes):
        lid = np.asarray(kf.landmark_ids, dtype=np.int64)
        row = np.minimum(np.searchsorted(ids, lid), len(ids) - 1)
        keep = ids[row] == lid
        obs_index.append(np.stack([np.full(int(keep.sum()), k, dtype=np.int64), row[keep]], axis=1))
        obs_px.append(np.asarray(kf.obs_px, dtype=float).reshape(-1, 3)[keep])
    n_ties = len(keyframes) - 1
    tie_R = np.tile(np.eye(3), (n_ties, 1, 1))
    tie_sigma = np.full(n_ties, np.nan)  # NaN: no tie
    for k, kf in enumerate(keyframes[1:], start=1):
        sigma = _gyro_sigma_rad(kf, gyro_sigma_radps)
        if sigma is not None:
            tie_R[k - 1] = kf.R_prev_cur_gyro
            tie_sigma[k - 1] = sigma
    out = _core.stereo_window_ba(
        np.stack([kf.T_world_cam for kf in keyframes]), np.stack([landmarks_world[j] for j in ids.tolist()]),
        np.concatenate(obs_index), np.concatenate(obs_px), tie_R, tie_sigma, fx=fx, fy=fy, cx=cx, cy=cy,
        baseline_m=baseline_m, pixel_sigma_px=pixel_sigma_px, huber_px=huber_px, max_iterations=max_iterations)
    if not out["ok"]:  # the reduced system did not factor: as the GTSAM path does on its error
        return [kf.T_world_cam for kf in keyframes], {}
    points = out["points"]
    return list(out["poses"]), {j: points[i] for i, j in enumerate(ids.tolist())}


def _optimise_gtsam(keyframes: list[Keyframe], landmarks_world: dict[int, np.ndarray], used: set[int],
                    fx: float, fy: float, cx: float, cy: float, baseline_m: float,
                    pixel_sigma_px: float, huber_px: float, max_iterations: int,
                    gyro_sigma_radps: float | None) -> tuple[list[np.ndarray], dict[int, np.ndarray]]:
    poses_in = [kf.T_world_cam for kf in keyframes]
    X = gtsam.symbol_shorthand.X
    L = gtsam.symbol_shorthand.L
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    K_stereo = gtsam.Cal3_S2Stereo(fx, fy, 0.0, cx, cy, baseline_m)
    K_mono = gtsam.Cal3_S2(fx, fy, 0.0, cx, cy)
    huber = gtsam.noiseModel.mEstimator.Huber.Create(huber_px / pixel_sigma_px)
    stereo_noise = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Isotropic.Sigma(3, pixel_sigma_px))
    mono_noise = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Isotropic.Sigma(2, pixel_sigma_px))

    for k, kf in enumerate(keyframes):
        values.insert(X(k), gtsam.Pose3(kf.T_world_cam))
        for j, (ul, ur, v) in zip(kf.landmark_ids.tolist(), kf.obs_px):
            if j not in used:
                continue
            if np.isfinite(ur):
                graph.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(ul, ur, v), stereo_noise,
                                                      X(k), L(j), K_stereo))
            else:
                graph.add(gtsam.GenericProjectionFactorCal3_S2(np.array([ul, v]), mono_noise,
                                                               X(k), L(j), K_mono))
        if k > 0 and gyro_sigma_radps is not None and kf.R_prev_cur_gyro is not None:
            # Rotation-only tie: translation sigma so large that it carries no information.
            rot_sigma = max(gyro_sigma_radps * kf.dt_from_prev_s, 1e-6)
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([rot_sigma] * 3 + [1e3] * 3))
            T_rel = np.eye(4)
            T_rel[:3, :3] = kf.R_prev_cur_gyro
            T_rel[:3, 3] = (inv_se3(keyframes[k - 1].T_world_cam) @ kf.T_world_cam)[:3, 3]
            graph.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(T_rel), noise))
    graph.add(gtsam.NonlinearEqualityPose3(X(0), gtsam.Pose3(keyframes[0].T_world_cam)))
    for j in used:
        values.insert(L(j), gtsam.Point3(landmarks_world[j]))

    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    try:
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    except RuntimeError:  # an indeterminate system (e.g. a landmark behind a camera)
        return poses_in, {}
    poses = [result.atPose3(X(k)).matrix() for k in range(len(keyframes))]
    points = {j: np.asarray(result.atPoint3(L(j))) for j in used}
    return poses, points
