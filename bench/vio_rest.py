"""VIO at rest and moving on the simulator's EuRoC-like rig (and the default rig): drift, APE, stationary frames.

Records the A1 standing 10 s and walking kinematically 12 s (stereo + IMU, seed 1) on each rig, then runs
`--mode vio` with and without the zero-velocity update and `--mode vo`, all in the same run.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from bench._common import markdown_table, save_results
from msotq.config import load_config
from msotq.eval.ape import ape
from msotq.io import open_dataset
from msotq.sim.a1_motion import StandStill
from msotq.sim.bag_recorder import record_run
from msotq.sim.rigs import euroc_like_mounts
from msotq.slam.runner import run_odometry
from msotq.types import Trajectory

CASES = {"standing": (10.0, {}), "moving": (12.0, {"a1_motion": {"mode": "kinematic"}})}
RUNS = (("vio", True), ("vio", False), ("vo", True))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--name", default="vio_rest", help="results file bench/results/<name>.json")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for case, (duration_s, motion) in CASES.items():
            for rig, mounts in (("euroc-like", euroc_like_mounts()), ("default", {})):
                ov = {"sim": {"mounts": mounts, **motion}}
                rec = Path(tmp) / f"{case}_{rig}"
                record_run(load_config(overrides=ov), seed=args.seed, duration_s=duration_s, out_dir=rec,
                           progress=False, base_motion=StandStill() if case == "standing" else None,
                           sensors=frozenset({"stereo", "imu"}))
                ds = open_dataset(rec)
                gt = ds.ground_truth()
                for mode, zupt in RUNS:
                    out = rec.with_name(f"{rec.name}_{mode}_{zupt}")
                    res = run_odometry(ds, mode, load_config(overrides={**ov, "vo": {"zupt": {"enabled": zupt}}}),
                                       out, progress=False)
                    stats = json.loads((out / "stats.json").read_text())
                    p = np.array([T[:3, 3] for T in res.poses])
                    rows.append({"case": case, "rig": rig, "mode": mode, "zupt": zupt,
                                 "path_m": gt.path_length_m(),
                                 "max_drift_m": float(np.max(np.linalg.norm(p - p[0], axis=1))),
                                 "ape_rmse_m": ape(gt, Trajectory.from_poses(res.stamps_s, res.poses),
                                                   max_time_diff_s=0.02).rmse,
                                 "stationary_frames": stats["odometry_stationary_frames"],
                                 "frames": stats["odometry_frames"], "frames_lost": stats["odometry_frames_lost"]})
    print(markdown_table(["case", "rig", "mode", "zupt", "path [m]", "max drift [mm]", "APE RMSE [mm]",
                          "stationary / frames"],
                         [[r["case"], r["rig"], r["mode"], "on" if r["zupt"] else "off", f"{r['path_m']:.2f}",
                           f"{r['max_drift_m'] * 1e3:.2f}", f"{r['ape_rmse_m'] * 1e3:.2f}",
                           f"{r['stationary_frames']} / {r['frames']}"] for r in rows]))
    print(f"saved {save_results(args.name, {'rows': rows})}")


if __name__ == "__main__":
    main()
