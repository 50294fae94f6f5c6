"""The stack's heaviest calls, one at a time, on sim sensor data: what the real-time work rests on.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.stack_parts

Steps the default scenario (seed 3) for 3 simulated seconds, keeps its LiDAR sweeps (in the
world, through the ground-truth pose: the inputs only need to look like the closed loop's)
and its last stereo pair, then times, in CPU time (`process_time`, all threads):
- the VO's forward-backward KLT of ORB keypoints with OpenCV's pool at 1 and at 2 threads
  (`vo.opencv_threads`), and `OrbDetector.detect` (one of a keyframe's two);
- the core's `voxel_downsample` on a sweep against a NumPy reference (`np.unique`);
- one OctoMap LiDAR insertion (`OccupancyMap.update`) and its parts: pyoctomap's
  `insertPointCloud` alone, the same with the points past `max_range_m` left out (a peer
  that clears less free space), and the cache bookkeeping (`OccupancyMap._note_insertion`:
  the core's ray tracing through the cache box and the cell updates);
- one trot controller tick of `CoreLocomotion` (the C++ port) against the Python reference
  `Locomotion`, replaying the inputs a 4 s walk gave the reference (checked bit-identical).
Peers run in the same process on the same data, alternating with ours over `--rounds`
rounds: the table gives the median of each and the median of the rounds' ratios, which is
what holds on this shared, drifting machine (one call's time varies by 2x between runs).
Writes bench/results/stack_parts.json.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from bench._common import markdown_table, save_results
from msotq.config import load_config
from msotq.geometry.se3 import transform_points
from msotq.geometry.voxel import voxel_downsample
from msotq.locomotion.controller import Locomotion
from msotq.locomotion.core_controller import CoreLocomotion
from msotq.planning.occupancy import OccupancyMap
from msotq.sim.simulation import Simulation
from msotq.slam.vo_features import OrbDetector


def cpu_ms(fn, repeats: int) -> float:
    fn()  # warm caches and lazy allocations
    t = time.process_time()
    for _ in range(repeats):
        fn()
    return (time.process_time() - t) / repeats * 1e3


def paired(ours, peer, repeats: int, rounds: int) -> tuple[float, float, float]:
    """Median CPU ms of ours and of the peer, and the median of peer / ours per round."""
    a, b = [], []
    for _ in range(rounds):
        a.append(ours(repeats))
        b.append(peer(repeats) if peer is not None else float("nan"))
    a, b = np.array(a), np.array(b)
    return float(np.median(a)), float(np.median(b)), float(np.median(b / a))


def numpy_voxel(points: np.ndarray, voxel_m: float) -> np.ndarray:
    keys = np.floor(points / voxel_m).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    sums = np.zeros((first.size, 3))
    np.add.at(sums, inverse.reshape(-1), points)
    return sums / np.bincount(inverse.reshape(-1))[:, None]


def record_trot_ticks(duration_s: float) -> list:
    """The controller's inputs over a walk that turns, side-steps and changes speed (the A1 in
    physics under the reference controller): (set_command args or None, step args) per tick."""
    from msotq.locomotion.harness import make_walk_world
    from msotq.types import VelocityCommand

    ctrl = Locomotion()
    world = make_walk_world(ctrl, seed=1)
    ticks, pending = [], []
    step, set_command = ctrl.step, ctrl.set_command
    ctrl.set_command = lambda cmd: (pending.append(cmd), set_command(cmd))
    ctrl.step = lambda *a: (ticks.append((list(pending), a)), pending.clear(), step(*a))[2]
    for i in range(int(round(duration_s / 0.002))):
        t = world.t_s
        if i % 25 == 0:
            ctrl.set_command(VelocityCommand(0.8 * np.sin(0.8 * t), 0.25 * np.sin(1.3 * t + 1.0), np.sin(0.6 * t), t))
        world.step()
    world.close()
    return ticks


def replay(ctrl, ticks: list) -> np.ndarray:
    """Feed recorded inputs to a fresh controller; its torques per tick."""
    out = np.empty((len(ticks), 12))
    for k, (cmds, args) in enumerate(ticks):
        for cmd in cmds:
            ctrl.set_command(cmd)
        out[k] = ctrl.step(*args).torque_nm
    return out


def main() -> None:
    import pyoctomap

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    cfg = load_config()
    sim = Simulation(cfg, 3, horizon_s=5.0)
    sweeps, pair = [], None
    while sim.t_s < 3.0:
        s = sim.step()
        if s.lidar is not None:
            T = s.gt.T_world_base @ sim.calibration.T_base_lidar  # ground truth: inputs only
            sweeps.append((transform_points(T, s.lidar.points_m), T[:3, 3].copy()))
        if s.stereo is not None:
            pair = s.stereo
    sim.close()
    rows = []

    def row(part: str, ours, peer_name: str = "", peer=None, repeats: int = 10) -> None:
        a, b, ratio = paired(ours, peer, repeats, args.rounds)
        rows.append({"part": part, "cpu_ms": a, "peer": peer_name, "peer_cpu_ms": b, "peer_over_ours": ratio})

    grey_l, grey_r = pair.left, pair.right
    det = OrbDetector(cfg.vo.orb)
    p0 = det.detect(grey_l).xy_px.astype(np.float32).reshape(-1, 1, 2)
    c = cfg.vo.klt
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, c.max_iterations, 0.01)

    def klt(threads: int, p0: np.ndarray = p0):
        def run(repeats: int) -> float:
            cv2.setNumThreads(threads)
            def once() -> None:
                p1, _, _ = cv2.calcOpticalFlowPyrLK(grey_l, grey_r, p0, None, winSize=(c.window_px,) * 2,
                                                    maxLevel=c.pyramid_levels, criteria=crit)
                cv2.calcOpticalFlowPyrLK(grey_r, grey_l, p1, None, winSize=(c.window_px,) * 2,
                                         maxLevel=c.pyramid_levels, criteria=crit)
            return cpu_ms(once, repeats)
        return run

    def orb(threads: int):
        def run(repeats: int) -> float:
            cv2.setNumThreads(threads)
            return cpu_ms(lambda: det.detect(grey_l), repeats)
        return run

    before = cv2.getNumThreads()
    row(f"VO KLT forward-backward, left to right, {len(p0)} points, OpenCV pool 1 thread", klt(1),
        "the pool at 2 threads", klt(2))
    many = np.array([k.pt for k in det._orb.detect(grey_l, None)], np.float32).reshape(-1, 1, 2)
    row(f"  the same with every raw ORB keypoint ({len(many)} points)", klt(1, many), "the pool at 2 threads",
        klt(2, many))
    row("VO OrbDetector.detect (320x240, one image of a keyframe's two), pool 1 thread", orb(1),
        "the pool at 2 threads", orb(2))
    cv2.setNumThreads(before)

    pts0, _ = sweeps[-1]
    res = cfg.planning.occupancy.resolution_m
    n_vox = len(voxel_downsample(pts0, res))
    assert n_vox == len(numpy_voxel(pts0, res))
    row(f"voxel_downsample, one sweep ({len(pts0)} points, {res} m, {n_vox} voxels)",
        lambda n: cpu_ms(lambda: voxel_downsample(pts0, res), 10 * n), "NumPy np.unique reference",
        lambda n: cpu_ms(lambda: numpy_voxel(pts0, res), n))

    occ_cfg = cfg.planning.occupancy
    max_range = occ_cfg.max_range_m
    merged = [(voxel_downsample(p, res), o) for p, o in sweeps]
    near = [(q[np.linalg.norm(q - o, axis=1) < max_range], o) for q, o in merged]

    def per_sweep(fn, data) -> float:
        t = time.process_time()
        for p, o in data:
            fn(p, o)
        return (time.process_time() - t) / len(data) * 1e3

    def update(_: int) -> float:
        om = OccupancyMap(occ_cfg)
        return per_sweep(lambda p, o: om.update(p, o, refresh=False), sweeps)

    def insert(data):
        def run(_: int) -> float:
            tree = pyoctomap.OcTree(res)
            return per_sweep(lambda q, o: tree.insertPointCloud(q, o, max_range=max_range, lazy_eval=True), data)
        return run

    n_pts = int(np.mean([len(q) for q, _ in merged]))
    row(f"OccupancyMap.update per sweep ({len(sweeps)} sweeps into a fresh map, ~{n_pts} merged points)", update)
    row("  its pyoctomap insertPointCloud (all rays)", insert(merged), f"points past {max_range:g} m left out",
        insert(near))
    def bookkeeping(_: int) -> float:
        om = OccupancyMap(occ_cfg)
        return per_sweep(lambda q, o: om._note_insertion(q, o, max_range), merged)

    row("  its cache bookkeeping, OccupancyMap._note_insertion", bookkeeping)

    ticks = record_trot_ticks(4.0)

    def trot(make):
        def run(_: int) -> float:
            ctrl = make()
            t = time.process_time()
            replay(ctrl, ticks)
            return (time.process_time() - t) / len(ticks) * 1e3
        return run

    core_out, ref_out = replay(CoreLocomotion(), ticks), replay(Locomotion(), ticks)
    assert np.array_equal(core_out, ref_out), "the core's trot ticks differ from the reference's"
    row(f"trot controller tick, CoreLocomotion (C++; {len(ticks)} ticks of a 4 s walk replayed)",
        trot(CoreLocomotion), "the Python reference Locomotion", trot(Locomotion))

    print(markdown_table(["part", "CPU ms (median)", "peer", "peer CPU ms (median)", "peer / ours (median of rounds)"],
                         [[r["part"], r["cpu_ms"], r["peer"] or "–", r["peer_cpu_ms"], r["peer_over_ours"]]
                          for r in rows]))
    print(f"{args.rounds} rounds, ours and the peer alternating")
    print(f"saved {save_results('stack_parts', {'rounds': args.rounds, 'rows': rows})}")


if __name__ == "__main__":
    main()
