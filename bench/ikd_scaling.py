"""ikd-tree scaling: LiDAR-like scans streamed into a growing map, against a static tree.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.ikd_scaling

Each scan of a synthetic warehouse corridor (walls with relief, floor, ceiling, pillars; point
density falling with range like a spinning LiDAR's) is voxel-downsampled, its points query
their 5 nearest map points (what the LIO does once per iteration), and are then inserted with
on-insert downsampling: the FAST-LIO2 loop without the filter. The robot drives on, so the map
grows from 1e5 to 1e6 points; per-scan times are binned by map size.

The peer is a static k-d tree (scipy cKDTree, one worker) rebuilt over the same map each scan,
as a map without incremental updates must be; it is timed on every `--static-every`-th scan
(its rebuild is what is slow). Raw insert, delete, crop and query timings on the final map
follow. Writes bench/results/ikd_scaling.json and prints markdown tables.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from bench._common import markdown_table, save_results
from msotq.geometry import voxel_downsample
from msotq.slam.ikdtree import IkdTree
from msotq.slam.lio_kernel import point_to_plane_terms
from msotq.slam.lio_reference import point_to_plane_terms as numpy_point_to_plane_terms

CORRIDOR_HALF_WIDTH_M = 3.0
CORRIDOR_HEIGHT_M = 3.0
PILLAR_SPACING_M = 5.0
PILLAR_HALF_SIDE_M = 0.25


def _wall_y(x: np.ndarray, side: float) -> np.ndarray:
    """Wall with relief (shelving): a flat wall would make every neighbourhood alike."""
    return side * (CORRIDOR_HALF_WIDTH_M + 0.2 * np.sin(0.7 * x + (1.0 if side > 0 else 0.0))
                   + 0.1 * np.sign(np.sin(2.1 * x)))


def corridor_scan(x_robot_m: float, rng: np.random.Generator, n_points: int, range_m: float) -> np.ndarray:
    """n_points world points on the corridor's surfaces around the robot, density ~ 1/range."""
    # |dx| log-uniform on [0.5, range]: the 1/r fall-off of a spinning LiDAR's returns.
    dx = np.exp(rng.uniform(np.log(0.5), np.log(range_m), n_points)) * rng.choice([-1.0, 1.0], n_points)
    x = x_robot_m + dx
    u = rng.uniform(size=n_points)
    v = rng.uniform(size=n_points)
    face = rng.choice(5, size=n_points, p=[0.25, 0.15, 0.25, 0.25, 0.10])
    pts = np.empty((n_points, 3))
    floor, ceil, left, right, pillar = (face == i for i in range(5))
    pts[floor] = np.c_[x[floor], (2 * u[floor] - 1) * CORRIDOR_HALF_WIDTH_M, np.zeros(floor.sum())]
    pts[ceil] = np.c_[x[ceil], (2 * u[ceil] - 1) * CORRIDOR_HALF_WIDTH_M, np.full(ceil.sum(), CORRIDOR_HEIGHT_M)]
    pts[left] = np.c_[x[left], _wall_y(x[left], -1.0), v[left] * CORRIDOR_HEIGHT_M]
    pts[right] = np.c_[x[right], _wall_y(x[right], 1.0), v[right] * CORRIDOR_HEIGHT_M]
    # Pillars: the four faces of a square post at every PILLAR_SPACING_M on each side.
    k = np.round(x[pillar] / PILLAR_SPACING_M) * PILLAR_SPACING_M
    side = np.where(u[pillar] < 0.5, -1.0, 1.0) * (CORRIDOR_HALF_WIDTH_M - 0.8)
    s = (4 * u[pillar] * 2) % 4  # which face and where on it
    f = np.floor(s)
    t = (s - f) * 2 - 1
    h = PILLAR_HALF_SIDE_M
    px = np.where(f == 0, -h, np.where(f == 1, h, t * h))
    py = np.where(f == 2, -h, np.where(f == 3, h, t * h))
    pts[pillar] = np.c_[k + px, side + py, v[pillar] * CORRIDOR_HEIGHT_M]
    return pts + rng.normal(scale=0.01, size=pts.shape)


# Thread CPU time, not wall time: the benchmark machine is shared, and other processes stretch
# wall time by whatever share of the cores they take. Wall time is recorded per scan too.
_clock = time.thread_time


def _ms(t0: float) -> float:
    return (_clock() - t0) * 1e3


def stream(args: argparse.Namespace) -> dict[str, Any]:
    rng = np.random.default_rng(args.seed)
    tree = IkdTree(args.map_res_m)
    per_scan: list[dict[str, float]] = []
    x = 0.0
    scan_i = 0
    while len(tree) < args.max_map_points and scan_i < args.max_scans:
        raw = corridor_scan(x, rng, args.scan_points, args.range_m)
        pts = voxel_downsample(raw, args.scan_res_m)
        rec: dict[str, float] = {"scan": scan_i, "map_points_before": len(tree), "scan_points": len(pts)}
        wall0 = time.perf_counter()
        if len(tree) > 0:
            t0 = _clock()
            tree.knn(pts, 5)
            rec["knn_ms"] = _ms(t0)
        else:
            rec["knn_ms"] = 0.0
        t0 = _clock()
        rec["inserted"] = tree.add_points(pts)
        rec["insert_ms"] = _ms(t0)
        rec["total_ms"] = rec["knn_ms"] + rec["insert_ms"]
        rec["total_wall_ms"] = (time.perf_counter() - wall0) * 1e3
        if len(tree) > 0 and scan_i % args.static_every == 0 and rec["map_points_before"] > 0:
            # The static peer over the same map (its content as before this scan's insert is
            # equivalent in size; the current one is used): rebuild + the same queries.
            m = tree.points()
            t0 = _clock()
            static = cKDTree(m)
            rec["static_build_ms"] = _ms(t0)
            t0 = _clock()
            static.query(pts, 5, workers=1)
            rec["static_knn_ms"] = _ms(t0)
            rec["static_total_ms"] = rec["static_build_ms"] + rec["static_knn_ms"]
        rec["map_points_after"] = len(tree)
        per_scan.append(rec)
        x += args.step_m
        scan_i += 1
        if scan_i % 50 == 0:
            print(f"  scan {scan_i}: map {len(tree)} points, {rec['total_ms']:.2f} ms", flush=True)
    return {"tree": tree, "per_scan": per_scan, "x_end_m": x}


def bins_table(per_scan: list[dict[str, float]], edges: list[float]) -> list[dict[str, Any]]:
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = [r for r in per_scan if lo <= r["map_points_before"] < hi]
        if not sel:
            continue
        tot = np.array([r["total_ms"] for r in sel])
        st = np.array([r["static_total_ms"] for r in sel if "static_total_ms" in r])
        rows.append({
            "map_points_lo": lo, "map_points_hi": hi, "scans": len(sel),
            "scan_points_mean": float(np.mean([r["scan_points"] for r in sel])),
            "knn_ms_median": float(np.median([r["knn_ms"] for r in sel])),
            "insert_ms_median": float(np.median([r["insert_ms"] for r in sel])),
            "total_ms_median": float(np.median(tot)), "total_ms_mean": float(tot.mean()),
            "total_ms_max": float(tot.max()),
            "total_wall_ms_median": float(np.median([r["total_wall_ms"] for r in sel])),
            "static_total_ms_median": float(np.median(st)) if len(st) else float("nan"),
        })
    return rows


def raw_timings(tree: IkdTree, x_end_m: float, args: argparse.Namespace) -> list[dict[str, Any]]:
    """Single operations on the final map, each against the matching cKDTree figure if any."""
    rng = np.random.default_rng(args.seed + 1)
    out = []
    m = tree.points()
    n_map = len(m)
    q = corridor_scan(x_end_m * rng.uniform(0.2, 0.9), rng, 10000, args.range_m)
    t0 = _clock()
    tree.knn(q, 5)
    ikd_q = _ms(t0)
    static = cKDTree(m)
    t0 = _clock()
    static.query(q, 5, workers=1)
    st_q = _ms(t0)
    out.append({"op": "kNN k=5, 10000 queries (us/query)", "ikd": ikd_q * 1e3 / 10000, "static": st_q * 1e3 / 10000})
    t0 = _clock()
    fresh = IkdTree(args.map_res_m)
    fresh.add_points(m, downsample=False)
    ikd_b = _ms(t0)
    t0 = _clock()
    cKDTree(m)
    st_b = _ms(t0)
    out.append({"op": f"build from {n_map} points (ms)", "ikd": ikd_b, "static": st_b})
    # Fresh surface points spread over the mapped corridor (no downsampling: every one is a new
    # node), then a scan-like batch with downsampling. Rebuilds they trigger are included.
    new = np.vstack([corridor_scan(x, rng, 100, args.range_m) for x in np.linspace(0, x_end_m, 100)])
    rb0 = tree.rebuild_count
    t0 = _clock()
    tree.add_points(new, downsample=False)
    out.append({"op": f"insert 10000 points, no downsampling ({tree.rebuild_count - rb0} rebuilds) (us/point)",
                "ikd": _ms(t0) * 1e3 / 10000, "static": float("nan")})
    new = corridor_scan(x_end_m * 0.5, rng, 10000, args.range_m)
    t0 = _clock()
    tree.add_points(new, downsample=True)
    out.append({"op": "insert 10000 points, downsampled (us/point)", "ikd": _ms(t0) * 1e3 / 10000, "static": float("nan")})
    # The LIO hot path on this map: C++ kernel against the NumPy backend on the same tree.
    scan = voxel_downsample(corridor_scan(x_end_m * 0.5, rng, args.scan_points, args.range_m), args.scan_res_m)
    p_world = np.array([x_end_m * 0.5, 0.0, 1.5])
    body = scan - p_world
    t0 = _clock()
    terms = point_to_plane_terms(tree, body, np.eye(3), p_world)
    cpp_ms = _ms(t0)
    t0 = _clock()
    numpy_point_to_plane_terms(tree, body, np.eye(3), p_world)
    np_ms = _ms(t0)
    out.append({"op": f"point_to_plane_terms, {len(body)} points, {terms.n_valid} valid (ms) [peer: NumPy backend]",
                "ikd": cpp_ms, "static": np_ms})
    xc = x_end_m * 0.5
    t0 = _clock()
    n_del = tree.delete_box([xc - 2, -5, -1], [xc + 2, 5, 4])
    out.append({"op": f"delete_box 4 m of corridor ({n_del} points) (ms)", "ikd": _ms(t0), "static": float("nan")})
    t0 = _clock()
    n_crop = tree.crop_outside([x_end_m, 0, 1.5], 50.0)
    out.append({"op": f"crop_outside 50 m cube ({n_crop} points deleted) (ms)", "ikd": _ms(t0), "static": float("nan")})
    out.append({"op": "map points after crop / tree nodes", "ikd": float(len(tree)), "static": float(tree.n_nodes)})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map-res-m", type=float, default=0.1)
    ap.add_argument("--scan-res-m", type=float, default=0.25)
    ap.add_argument("--scan-points", type=int, default=16384)
    ap.add_argument("--range-m", type=float, default=30.0)
    ap.add_argument("--step-m", type=float, default=1.0, help="robot travel per scan")
    ap.add_argument("--max-map-points", type=int, default=1_000_000)
    ap.add_argument("--max-scans", type=int, default=5000)
    ap.add_argument("--static-every", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="results folder (default bench/results)")
    args = ap.parse_args()

    t_run = time.perf_counter()
    s = stream(args)
    per_scan, tree = s["per_scan"], s["tree"]
    edges = [1e5, 2e5, 3e5, 4e5, 5e5, 6e5, 7e5, 8e5, 9e5, 1.0001e6]
    bins = bins_table(per_scan, edges)
    raw = raw_timings(tree, s["x_end_m"], args)
    first, last = bins[0], bins[-1]
    summary = {
        "scans": len(per_scan),
        "final_map_points": per_scan[-1]["map_points_after"],
        "final_depth": tree.depth(),
        "rebuilds": tree.rebuild_count,
        "median_ratio_last_over_first_bin": last["total_ms_median"] / first["total_ms_median"],
        "median_ratio_max_bin_over_first_bin": max(b["total_ms_median"] for b in bins) / first["total_ms_median"],
        "mean_ratio_last_over_first_bin": last["total_ms_mean"] / first["total_ms_mean"],
        "static_over_ikd_median_last_bin": last["static_total_ms_median"] / last["total_ms_median"],
        "wall_s": time.perf_counter() - t_run,
    }
    cfg = {k: v for k, v in vars(args).items() if k != "out"}
    from pathlib import Path

    path = save_results("ikd_scaling", {"config": cfg, "summary": summary, "bins": bins, "raw": raw,
                                        "per_scan": per_scan}, Path(args.out) if args.out else None)
    headers = ["map points", "scans", "scan pts", "kNN ms (med)", "insert ms (med)", "ikd total ms (med)",
               "ikd mean", "ikd max", "static rebuild+kNN ms (med)"]
    rows = [[f"{b['map_points_lo']:.0e}–{min(b['map_points_hi'], 1e6):.0e}", b["scans"],
             round(b["scan_points_mean"]), b["knn_ms_median"], b["insert_ms_median"], b["total_ms_median"],
             b["total_ms_mean"], b["total_ms_max"], b["static_total_ms_median"]] for b in bins]
    print(markdown_table(headers, rows))
    print()
    print(markdown_table(["operation", "ikd-tree (C++)", "peer: static cKDTree"], [[r["op"], r["ikd"], r["static"]] for r in raw]))
    print()
    print(markdown_table(["summary", "value"], [[k, v] for k, v in summary.items()]))
    print(f"\nsaved {path}")


if __name__ == "__main__":
    main()
