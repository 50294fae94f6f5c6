"""Closed-loop runs: tracking, safety, SLAM APE and the stack's compute per stage.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.closed_loop --seed 1 --duration 14 60

Each duration is one `run_mission` on the default scenario (what `msotq track` runs), its
outputs under out/bench_closed_loop/. Compute is seconds per simulated second with the
simulator's physics and rendering excluded, per stage: CPU (process time, which a machine
shared with other jobs does not inflate, the figure to quote) and wall clock (which it
does). `--faults` injects faults as `msotq track --faults` does. `--report` tabulates runs
made elsewhere (`msotq track`, the slow fault test) from their report.json instead of running;
`--from-json` prints the tables of a results file this bench saved, e.g. bench/results/closed_loop_sweep300.json.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from bench._common import markdown_table, save_results
from msotq.config import changes_from_defaults, load_config
from msotq.eval.faults import fault_overrides, parse_faults
from msotq.mission import run_mission


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, nargs="+", default=[14.0])
    ap.add_argument("--faults", default="none", help="none | standard | NAME@START[:DURATION],...")
    ap.add_argument("--out", type=Path, default=Path("out/bench_closed_loop"))
    ap.add_argument("--report", type=Path, nargs="*", default=[], help="report.json files to tabulate instead")
    ap.add_argument("--from-json", type=Path, default=None, help="print the tables of a saved results JSON, run nothing")
    ap.add_argument("--name", default=None, help="results file name (default: closed_loop, closed_loop_faults "
                                                 "or closed_loop_reports)")
    args = ap.parse_args()
    results = json.loads(args.from_json.read_text())["results"] if args.from_json else []
    for path in args.report:
        r = json.loads(path.read_text())
        results.append(_row(r, "from report", [float("nan"), float("nan")], str(path), path.parent))
    for duration in [] if args.report or args.from_json else args.duration:
        cfg = load_config(overrides=fault_overrides(parse_faults(args.faults, duration)))
        load_before = os.getloadavg()[0]
        run_dir = args.out / f"seed{args.seed}_{duration:g}s"
        r = run_mission(cfg, args.seed, duration, run_dir, progress=False).report
        results.append(_row(r, args.faults, [load_before, os.getloadavg()[0]], run_dir=run_dir))
    print(markdown_table(
        ["code", "seed", "duration [s]", "tracked %", "longest [s]", "losses", "median reacquire [s]", "mean distance [m]",
         "collisions", "falls", "search fixes", "found on LiDAR", "APE RMSE [m]", "max |roll| [rad]", "stack CPU s/s", "wall [s]", "load avg",
         "BLAS kernels", "settings"],
        [[_code(x), x["seed"], x["duration_s"], 100 * x["tracking"]["tracked_fraction"], x["tracking"]["longest_tracked_s"],
          x["tracking"]["losses"], x["tracking"]["median_reacquire_s"], x["tracking"]["mean_following_distance_m"],
          x["safety"]["collisions"], x["safety"]["falls"], _or_dash(x.get("lidar_search_fixes")),
          len(x["found_on_lidar_s"]),
          (x["slam_ape_m"] or {}).get("rmse", float("nan")),
          x["max_abs_roll_rad"], x["compute_cpu_s_per_sim_s"]["stack_total"], x["wall_s"],
          "–" if x["load_average_1min"][0] != x["load_average_1min"][0] else
          f"{x['load_average_1min'][0]:.1f}-{x['load_average_1min'][1]:.1f}",
          (x["machine"] or {}).get("blas_core") or "–", _settings(x)] for x in results]))
    print()
    stages = list(results[0]["compute_cpu_s_per_sim_s"])
    # Runs of several versions of the code (an A/B) are told apart by their commit.
    print(markdown_table(["stage"] + [f"{_code(x)} {x['duration_s']:g} s: CPU s/s" for x in results]
                         + [f"{_code(x)} {x['duration_s']:g} s: wall s/s" for x in results],
                         [[k] + [x["compute_cpu_s_per_sim_s"][k] for x in results]
                          + [x["compute_s_per_sim_s"][k] for x in results] for k in stages]
                         + [[f"slam: {k}"] + [(x.get("slam_cpu_s_per_sim_s") or {}).get(k, float("nan")) for x in results]
                            + [float("nan")] * len(results) for k in ("lio", "vo", "fusion", "map")]))
    faults = [(x["duration_s"], f) for x in results for f in x["fault_reports"]]
    if faults:
        print()
        print(markdown_table(
            ["run [s]", "fault", "start [s]", "tracked 2 s before %", "tracked during %", "tracked again after [s]", "max dead reckoning [s]",
             "pose error max during / after [m]", "recovered"],
            [[d, f["fault"], f["start_s"], 100 * f.get("tracked_before_fraction", float("nan")),
              100 * f.get("tracked_during_fraction", float("nan")),
              f.get("tracked_again_after_end_s", float("nan")), f.get("slam", {}).get("max_dead_reckoning_s", float("nan")),
              f"{f.get('slam', {}).get('position_error_max_during_m', float('nan')):.2f} / "
              f"{f.get('slam', {}).get('position_error_max_after_m', float('nan')):.2f}", f.get("recovered", False)]
             for d, f in faults]))
    if len(results) > 1:
        print()
        print(_pooled_line(results))
    if args.from_json:
        return
    name = "closed_loop" if args.faults == "none" else "closed_loop_faults"
    if args.report:
        name = "closed_loop_faults" if faults else "closed_loop_reports"
    print(f"saved {save_results(args.name or name, results)}")


def _pooled_line(results: list[dict]) -> str:
    """What the sweep's bars ask of the runs together (as `msotq bench track` aggregates them):
    every reacquisition of every run pooled, so that runs of two sweeps can be put together."""
    import numpy as np

    pooled = [x for r in results for x in r["tracking"].get("reacquire_s") or []]
    med = f"{np.median(pooled):.2f} s" if pooled else "–"
    return (f"{len(results)} runs ({', '.join(sorted({_code(x) for x in results}))}): "
            f"{sum(r['safety']['falls'] == 0 for r in results)} without a fall, "
            f"{sum(r['safety']['collisions'] == 0 for r in results)} without a collision, "
            f"least tracked {100 * min(r['tracking']['tracked_fraction'] for r in results):.2f} %, "
            f"{len(pooled)} reacquisitions, pooled median {med}")


def _or_dash(value: object) -> object:
    return "–" if value is None else value


def _settings(row: dict) -> str:
    """The run's settings other than the defaults, short: "defaults", or key=value, ..."""
    changes = row.get("config_changes")
    if changes is None:
        return "?"
    return ", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in changes.items()) or "defaults"


def _code(row: dict) -> str:
    """The commit that made the run, or "?" (older reports lack it)."""
    return str((row.get("code") or {}).get("git_commit") or "?")


def _max_tilt_rad(run_dir: Path | None) -> tuple[float, float]:
    """The largest |roll| and |pitch| of the A1's trunk over a run, from its robot_gt.tum
    (ground truth: evaluation only, how near the trot came to tipping; a fall is 0.7 rad);
    NaN without the file."""
    path = None if run_dir is None else Path(run_dir) / "robot_gt.tum"
    if path is None or not path.is_file():
        return float("nan"), float("nan")
    import numpy as np

    qx, qy, qz, qw = np.loadtxt(path, ndmin=2)[:, 4:8].T  # TUM: t x y z qx qy qz qw
    roll = np.arctan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    pitch = np.arcsin(np.clip(2 * (qw * qy - qz * qx), -1.0, 1.0))
    return float(np.max(np.abs(roll))), float(np.max(np.abs(pitch)))


def _row(r: dict, faults: str, load_average: list[float], source: str = "", run_dir: Path | None = None) -> dict:
    roll, pitch = _max_tilt_rad(run_dir)
    return {"seed": r["seed"], "duration_s": r["duration_s"], "faults": faults, "tracking": r["tracking"],
            "max_abs_roll_rad": roll, "max_abs_pitch_rad": pitch,
            "safety": r["safety"], "slam_ape_m": r.get("slam_ape_m"),
            # fixes the tracker took from the LiDAR follower and its search (None in older reports)
            "lidar_follow_fixes": r.get("lidar_follow_fixes"), "lidar_search_fixes": r.get("lidar_search_fixes"),
            "found_on_lidar_s": [e["t_s"] for e in r.get("events", []) if e.get("event") == "target found on LiDAR"],
            "compute_cpu_s_per_sim_s": r["compute_cpu_s_per_sim_s"], "compute_s_per_sim_s": r["compute_s_per_sim_s"],
            "slam_cpu_s_per_sim_s": r.get("slam_cpu_s_per_sim_s"),  # its parts (None in older reports)
            "sim_cpu_s_per_sim_s": r["sim_cpu_s_per_sim_s"], "fault_reports": r.get("faults", []),
            "wall_s": r["wall_s"], "load_average_1min": load_average, "source": source,
            "code": r.get("code"),  # the code that made the run (None in older reports)
            # and the machine: a run depends on its BLAS kernels (None in older reports)
            "machine": r.get("machine"),
            # and its settings: what its config.yaml sets otherwise than the defaults of the
            # code that wrote this table (an A/B's arms differ here, not in their commit)
            "config_changes": _config_changes(run_dir)}


def _config_changes(run_dir: Path | None) -> dict | None:
    """`msotq.config.changes_from_defaults` of the run's config.yaml; None without one."""
    path = None if run_dir is None else Path(run_dir) / "config.yaml"
    return changes_from_defaults(path) if path is not None and path.is_file() else None


if __name__ == "__main__":
    main()
