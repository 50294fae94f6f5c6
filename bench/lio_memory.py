"""Peak memory of the LIO over a long run against a short one (issue #4: within 1.5x).

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.lio_memory --synthetic-min 1 10
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.lio_memory --data /work/data_slam/lio_mem_1min /work/data_slam/lio_mem_10min

Each run is its own subprocess, and its peak RSS is the kernel's ru_maxrss of that child
(os.wait4), so one run's memory never counts against another's.

- `--data`: `msotq slam DIR --mode lio` on LiDAR+IMU sim recordings
  (`msotq sim record --sensors lidar,imu --duration 60|600`).
- `--synthetic-min`: a LiDAR+IMU stream generated on the fly inside the child (no bag, so
  nothing but the odometry grows): the ray caster of tests/lio_synth.py in a 320 m corridor of
  pillars and blocks, driven along at 0.5 m/s with a trot-like bounce, sweeps at
  10 Hz (16 x 256 rays: the ray caster is the cost) and a 200 Hz IMU with BMI088-class noise. Ten minutes cover 300 m, well past the
  map radius (`lio.map_radius_m`, 100 m), so the far-region removal has to bound the map.

The ratio is the long run's peak RSS over the short one's, each with the same config.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench._common import markdown_table, save_results
from msotq.calibration import Calibration
from msotq.config import load_config
from msotq.slam.lio import LioOdometry

CORRIDOR_LENGTH_M = 320.0
SPEED_MPS = 0.5
SWEEP_S = 0.1


def corridor_boxes(rng: np.random.Generator) -> np.ndarray:
    """(B, 2, 3) boxes: a floor in 10 m tiles, walls at y = ±4 m in 6 m panels with 1 m gaps,
    and a pillar or block every few metres on either side (structure along the corridor, so
    that registration is not degenerate along it)."""
    boxes = []
    for x0 in np.arange(-20.0, CORRIDOR_LENGTH_M, 10.0):
        boxes.append([[x0, -4.0, -0.2], [x0 + 10.0, 4.0, 0.0]])
    for x0 in np.arange(-20.0, CORRIDOR_LENGTH_M, 7.0):
        for y in (-4.2, 4.0):
            boxes.append([[x0, y, 0.0], [x0 + 6.0, y + 0.2, 1.5 + 0.5 * rng.random()]])
    x = -15.0
    while x < CORRIDOR_LENGTH_M:
        side = rng.choice([-1.0, 1.0])
        w, d, h = rng.uniform(0.3, 1.0), rng.uniform(0.3, 1.0), rng.uniform(0.5, 1.6)
        y0 = side * rng.uniform(1.8, 3.2)
        boxes.append([[x, y0 - d / 2, 0.0], [x + w, y0 + d / 2, h]])
        x += rng.uniform(1.5, 4.0)
    return np.array(boxes)


def corridor_motion():
    from tests.lio_synth import Motion

    @dataclass(frozen=True)
    class CorridorMotion(Motion):
        """Along +x at SPEED_MPS (eased start), a slow weave in y and yaw, the trot bounce."""

        def position(self, t):
            s = self._s(t)
            base = super().position(t)
            return np.stack([SPEED_MPS * s, 0.6 * np.sin(0.05 * s), base[..., 2]], axis=-1)

        def rpy(self, t):
            s = self._s(t)
            r = super().rpy(t)
            return np.stack([r[..., 0], r[..., 1], 0.25 * np.sin(0.05 * s)], axis=-1)

    return CorridorMotion()


def vm_hwm_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return float(line.split()[1]) / 1024.0
    return float("nan")


def child_synthetic(minutes: float) -> None:
    """Generate the stream scan by scan and run the LIO on it; print one JSON line."""
    from tests.lio_synth import make_imu, make_scan

    duration_s = 60.0 * minutes
    rng = np.random.default_rng(7)
    boxes = corridor_boxes(np.random.default_rng(3))
    motion = corridor_motion()
    odo = LioOdometry.from_config(load_config(None).lio, Calibration(), mode="lio")
    err, map_peak, t0 = [], 0, time.process_time()
    p_start = motion.position(np.array([0.0]))[0]  # the LIO's world origin (level, heading +x)
    centres = boxes.mean(axis=1)
    imu_t = -np.inf
    for k in range(int(duration_s / SWEEP_S)):
        t_start = k * SWEEP_S
        here = motion.position(np.array([t_start]))[0]
        near = boxes[np.abs(centres[:, 0] - here[0]) < 30.0]  # the ray caster's cost is rays x boxes
        scan, _ = make_scan(motion, t_start, near, sweep_s=SWEEP_S, n_azimuth=256, rng=rng, range_noise_m=0.02)
        t_end = scan.end_stamp_s
        imu = make_imu(motion, max(imu_t + 0.005, 0.0) if k else 0.0, t_end, rng=rng)
        imu_t = float(imu.stamp_s[-1]) if len(imu) else imu_t
        est = odo.process(scan, imu)
        if est.valid:
            err.append(float(np.linalg.norm(est.T_world_base[:3, 3] - (motion.position(np.array([t_end]))[0] - p_start))))
        if k % 100 == 0:
            map_peak = max(map_peak, len(odo.map))
    print(json.dumps({"scans": k + 1, "path_m": float(motion.position(np.array([duration_s]))[0, 0]),
                      "map_points_end": len(odo.map), "map_points_peak": map_peak,
                      "final_position_error_m": err[-1] if err else None, "cpu_s": time.process_time() - t0,
                      "vm_hwm_mb": vm_hwm_mb(), "stats": odo.stats}), flush=True)


def run_child(cmd: list[str]) -> tuple[float, str, float]:
    """(peak RSS MB of that child alone, its stdout, wall s)."""
    t0 = time.perf_counter()
    with tempfile.TemporaryFile(mode="w+") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True,
                                env={**os.environ, "OMP_NUM_THREADS": "1"})
        out = proc.stdout.read()
        # wait4 reaps the child and gives its own rusage (not the max over every child).
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            err.seek(0)
            raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{err.read()[-2000:]}")
    return usage.ru_maxrss / 1024.0, out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="*", type=Path, default=[], help="LiDAR+IMU sim recordings, short first")
    ap.add_argument("--synthetic-min", nargs="*", type=float, default=[], help="synthetic run lengths, short first")
    ap.add_argument("--child-synthetic", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--name", default="lio_memory")
    args = ap.parse_args()
    if args.child_synthetic is not None:
        child_synthetic(args.child_synthetic)
        return
    rows = []
    for path in args.data:
        with tempfile.TemporaryDirectory() as tmp:
            msotq = str(Path(sys.executable).with_name("msotq"))
            rss, _, wall = run_child([msotq, "slam", str(path), "--mode", "lio",
                                      "--out", str(Path(tmp) / "out"), "--no-progress"])
            timing = json.loads((Path(tmp) / "out" / "timing.json").read_text())
            stats = json.loads((Path(tmp) / "out" / "stats.json").read_text())
        summary = json.loads((path / "summary.json").read_text()) if (path / "summary.json").exists() else {}
        rows.append({"run": f"msotq slam {path.name}", "sim_s": summary.get("recorded_s"),
                     "path_m": summary.get("a1_path_length_m"), "peak_rss_mb": rss, "wall_s": wall,
                     "scans": len(timing["per_scan"]), "map_points_end": stats.get("map_points", "-")})
        print(f"{path.name}: peak RSS {rss:.1f} MB", flush=True)
    for minutes in args.synthetic_min:
        rss, out, wall = run_child([sys.executable, "-m", "bench.lio_memory", "--child-synthetic", str(minutes)])
        info = json.loads(out.strip().splitlines()[-1])
        rows.append({"run": f"synthetic corridor {minutes:g} min", "sim_s": 60.0 * minutes, "path_m": info["path_m"],
                     "peak_rss_mb": rss, "wall_s": wall, "scans": info["scans"], **info})
        print(f"synthetic {minutes:g} min: peak RSS {rss:.1f} MB, map {info['map_points_end']} points", flush=True)
    for group in ("msotq slam", "synthetic"):
        g = [r for r in rows if r["run"].startswith(group)]
        for r in g:
            r["ratio_to_shortest"] = r["peak_rss_mb"] / g[0]["peak_rss_mb"]
    print(markdown_table(["run", "sim s", "path m", "scans", "map points (end)", "peak RSS MB", "ratio to shortest"],
                         [[r["run"], r["sim_s"], r["path_m"], r["scans"], r.get("map_points_end", "-"),
                           r["peak_rss_mb"], r["ratio_to_shortest"]] for r in rows]))
    print(f"saved {save_results(args.name, {'rows': rows})}")


if __name__ == "__main__":
    main()
