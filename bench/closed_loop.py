"""Closed-loop runs: tracking, safety, SLAM APE and the stack's compute per stage.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.closed_loop --seed 1 --duration 14 60

Each duration is one `run_mission` on the default scenario (what `msotq track` runs), its
outputs under out/bench_closed_loop/. Compute is wall-clock seconds per simulated second
with the simulator's physics and rendering excluded: a shared machine inflates it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench._common import markdown_table, save_results


def main() -> None:
    from msotq.config import load_config
    from msotq.mission import run_mission

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, nargs="+", default=[14.0])
    ap.add_argument("--out", type=Path, default=Path("out/bench_closed_loop"))
    args = ap.parse_args()
    results = []
    for duration in args.duration:
        r = run_mission(load_config(), args.seed, duration, args.out / f"seed{args.seed}_{duration:g}s",
                        progress=False).report
        results.append({"seed": args.seed, "duration_s": duration, "tracking": r["tracking"],
                        "safety": r["safety"], "slam_ape_m": r.get("slam_ape_m"),
                        "compute_s_per_sim_s": r["compute_s_per_sim_s"], "wall_s": r["wall_s"]})
    print(markdown_table(
        ["duration [s]", "tracked %", "longest [s]", "losses", "mean distance [m]", "collisions", "falls",
         "APE RMSE [m]", "stack s/s", "wall [s]"],
        [[x["duration_s"], 100 * x["tracking"]["tracked_fraction"], x["tracking"]["longest_tracked_s"],
          x["tracking"]["losses"], x["tracking"]["mean_following_distance_m"], x["safety"]["collisions"],
          x["safety"]["falls"], (x["slam_ape_m"] or {}).get("rmse", float("nan")),
          x["compute_s_per_sim_s"]["stack_total"], x["wall_s"]] for x in results]))
    print()
    stages = list(results[0]["compute_s_per_sim_s"])
    print(markdown_table(["stage"] + [f"{x['duration_s']:g} s run" for x in results],
                         [[k] + [x["compute_s_per_sim_s"][k] for x in results] for k in stages]))
    print(f"saved {save_results('closed_loop', results)}")


if __name__ == "__main__":
    main()
