"""The closed loop's global map (`map.pcd`) from de-skewed sweeps against raw ones.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.map_deskew --seed 1 --duration 60

One closed-loop run (`msotq.mission.Mission`, the default config). The global map is built
as `FusedDriver` builds it, each sweep downsampled and placed with its keyframe's smoothed
pose, twice from the same run and poses: from the sweeps as the LIO de-skewed them (what the
map holds) and from the raw sweeps (the alternative). Each is scored by
`msotq.eval.map_accuracy` against the true world in the simulator's frame (evaluation only):
each point's distance to the nearest box or the floor. The trot pitches the body by 2-3° at
about 3 Hz, so a raw sweep is smeared by centimetres at a few metres; the run's APE is given
too, since the map's error holds the pose error as well. Of the points farther than 0.1 m from
every surface, the share within 0.8 m of the Husky's true path is its trail (the global map
keeps every sweep's hits on the moving target).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from bench._common import markdown_table, save_results
from msotq.config import load_config
from msotq.eval.map_accuracy import map_accuracy, surface_distance_m
from msotq.geometry import transform_points, voxel_downsample
from msotq.eval.report import anchor_yaw_translation
from msotq.mission import Mission, write_outputs
from msotq.slam import fused_driver
from msotq.types import LidarScan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=Path("/tmp/msotq_bench_map_deskew"))
    ap.add_argument("--name", default="map_deskew")
    args = ap.parse_args()

    raw: dict[float, np.ndarray] = {}
    feed = fused_driver.FusedDriver.feed

    def feed_keeping_raw(self, event):  # the raw sweep, downsampled as the driver does its own
        if isinstance(event, LidarScan) and len(event):
            raw[float(event.end_stamp_s)] = voxel_downsample(event.points_m, fused_driver._MAP_SCAN_VOXEL_M)
        return feed(self, event)

    fused_driver.FusedDriver.feed = feed_keeping_raw
    mission = Mission(load_config(), args.seed, args.duration)
    mission.run(progress=False)
    result = write_outputs(mission, args.out)
    slam = mission.slam

    # The raw map as `FusedDriver.map_points` builds its own, and into the simulator's frame as
    # `write_outputs` puts the map (the first pose's yaw and position).
    stamps, poses = slam.smoothed_trajectory()
    smoothed = dict(zip(stamps.tolist(), poses))
    clouds = [transform_points(smoothed.get(t, T) @ slam.T_base_lidar, raw[t])
              for t, T, _ in slam._keyframe_scans if len(raw.get(t, ()))]
    raw_map = voxel_downsample(np.concatenate(clouds), fused_driver._MAP_VOXEL_M)
    gt_T, est_T = np.stack(mission.log.gt_T_world_base), np.stack(mission.log.est_T_world_base)
    have = np.isfinite(est_T[:, 0, 0])
    i0 = int(np.argmax(have))
    T_sim_est = anchor_yaw_translation(gt_T[i0], est_T[i0])
    maps_sim = {"de-skewed (the map now)": transform_points(T_sim_est, slam.map_points()),
                "raw": transform_points(T_sim_est, raw_map)}
    target_path = cKDTree(np.stack(mission.log.gt_target_xyz)[:, :2])
    scores = {}
    for name, pts in maps_sim.items():
        a = map_accuracy(pts, mission.sim.spec.boxes)
        # Of the points off every static surface, those near the Husky's path: its trail.
        far = pts[surface_distance_m(pts, mission.sim.spec.boxes) > a["within_m"]]
        a["far_near_target_path_fraction"] = float(np.mean(target_path.query(far[:, :2])[0] <= 0.8)) \
            if len(far) else float("nan")
        scores[name] = a
    rows = [[name, a["n_points"], 1e3 * a["median_m"], 1e3 * a["p90_m"], 1e3 * a["p95_m"],
             100 * a["within_fraction"], 100 * a["far_near_target_path_fraction"]] for name, a in scores.items()]
    print(f"seed {args.seed}, {args.duration:.0f} s; APE RMSE {1e3 * result.report['slam_ape_m']['rmse']:.1f} mm")
    print(markdown_table(["sweeps", "map points", "median [mm]", "p90 [mm]", "p95 [mm]", "within 0.1 m [%]",
                          "of the rest, within 0.8 m of the Husky's path [%]"], rows))
    path = save_results(args.name, {"seed": args.seed, "duration_s": args.duration, "maps": scores,
                                    "slam_ape_m": result.report["slam_ape_m"]})
    print(f"saved {path}")


if __name__ == "__main__":
    main()
