"""The LO back end's pose graph: odometry chain plus verified loops, solved by GTSAM's Levenberg-Marquardt."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np

from msotq.config.lio import LoopClosureConfig
from msotq.slam.loop_closure import LoopEdge


def build_graph(poses: np.ndarray, edges: list[LoopEdge],
                cfg: LoopClosureConfig) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Between factors of each step (std growing with its length), loop factors, the first pose fixed."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(poses[0]), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    for k, T in enumerate(poses):
        values.insert(k, gtsam.Pose3(T))
        if k == 0:
            continue
        rel = np.linalg.inv(poses[k - 1]) @ T
        step_m = max(float(np.linalg.norm(rel[:3, 3])), 1.0)
        sig = np.r_[np.full(3, cfg.odom_rot_std_per_m * step_m), np.full(3, cfg.odom_trans_std_per_m * step_m)]
        graph.add(gtsam.BetweenFactorPose3(k - 1, k, gtsam.Pose3(rel), gtsam.noiseModel.Diagonal.Sigmas(sig)))
    # Gaussian: after metres of drift a robust kernel would discount the very loops that remove it; the
    # ICP's fitness gate is the outlier test.
    loop_noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, cfg.loop_rot_std_rad), np.full(3, cfg.loop_trans_std_m)])
    for e in edges:
        graph.add(gtsam.BetweenFactorPose3(e.i, e.j, gtsam.Pose3(e.T_i_j), loop_noise))
    return graph, values


def optimise(poses: np.ndarray, edges: list[LoopEdge], cfg: LoopClosureConfig,
             g2o_path: str | Path | None = None) -> np.ndarray:
    """The poses (N, 4, 4) after the graph is solved (as given without loops); `g2o_path`: the graph and the
    solved poses as g2o."""
    graph, values = build_graph(np.asarray(poses, dtype=np.float64), edges, cfg)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize() if edges else values
    if g2o_path is not None:
        gtsam.writeG2o(graph, result, str(g2o_path))
    return np.array([result.atPose3(k).matrix() for k in range(len(poses))])


def write_loop_edges(path: str | Path, edges: list[LoopEdge]) -> Path:
    """One row per loop: i, j, Scan Context distance, fitness, inlier RMSE and T_i_j (x y z qx qy qz qw)."""
    lines = ["i,j,descriptor_distance,fitness,rmse_m,x,y,z,qx,qy,qz,qw"]
    for e in edges:
        q = gtsam.Rot3(e.T_i_j[:3, :3]).toQuaternion()
        t = e.T_i_j[:3, 3]
        lines.append(f"{e.i},{e.j},{e.descriptor_distance:.4f},{e.fitness:.4f},{e.rmse_m:.4f},"
                     f"{t[0]:.6f},{t[1]:.6f},{t[2]:.6f},{q.x():.8f},{q.y():.8f},{q.z():.8f},{q.w():.8f}")
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)
