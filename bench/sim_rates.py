"""Simulator cost: wall (and CPU) time per simulated second, per sensor and in total, on both
ray-casting backends (`sim.backend`: pybullet, embree), on embree with the cameras' colour by rays
(`sim.camera_colour: rays`) with their static world by Embree and by footprints (`sim.camera_world_cast`,
the defaults) in one run.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.sim_rates               # 10 simulated s each
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.sim_rates --duration 20 --record --backend pybullet
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.sim_rates --scenario crowd   # 4 pedestrians + the look-alike

Runs `msotq.sim.simulation.Simulation` (`--scenario`, default `default`; seed 1, all sensors) and reads its
per-component timers; `--record` also times a full `record_run` (bag serialisation included).
Times are process CPU (what the simulator costs; on a shared machine the wall time also
includes waiting for a core) and wall. Peers measured in the same world and run: one `rayTestBatch` of a whole 16x1024 sweep
(against our 50 time slices) and one bare `getCameraImage` (against our RGB-D frame with
depth linearisation and noise, and against depth and mask by one Embree ray per pixel, which
`sim.rgbd.depth_by_rays` adds to the colour render, and against colour, depth and mask from the same
rays, `sim.camera_colour: rays`). Writes bench/results/sim_rates.json.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from bench._common import markdown_table, save_results
from msotq.config import MsotqConfig, load_config
from msotq.locomotion.walking import make_base_motion
from msotq.sim.bag_recorder import record_run
from msotq.sim.sensors import (RENDER_FAR_M, cast_depth, cast_image, lidar_directions, pixel_rays, projection_matrix,
                               view_matrix)
from msotq.sim.simulation import Simulation


def peers(sim: Simulation, repeats: int = 5) -> dict[str, float]:
    import pybullet as pb

    gt = sim.ground_truth()
    T = gt.T_world_lidar
    c = sim.cfg.lidar
    d = lidar_directions(c.n_beams, c.vertical_fov_deg, c.azimuth_steps).reshape(-1, 3) @ T[:3, :3].T
    start, end = T[:3, 3] + d * c.min_range_m, T[:3, 3] + d * c.max_range_m
    t0 = time.process_time()
    for _ in range(repeats):
        pb.rayTestBatch(start[:16383], end[:16383], numThreads=c.ray_threads, physicsClientId=sim.client)
    one_batch = (time.process_time() - t0) / repeats
    info = sim.rgbd.info
    vm, pm = view_matrix(gt.T_world_cam_rgbd), projection_matrix(info, sim.cfg.rgbd.near_m, RENDER_FAR_M)
    t0 = time.process_time()
    for _ in range(repeats):
        pb.getCameraImage(info.width, info.height, vm, pm, renderer=pb.ER_TINY_RENDERER, physicsClientId=sim.client)
    bare = (time.process_time() - t0) / repeats
    # RGB-D depth and segmentation by one Embree ray per pixel (sim.rgbd.depth_by_rays), beside the render.
    caster, rays = sim.visual_caster(), pixel_rays(info)
    t0 = time.process_time()
    for _ in range(repeats):
        cast_depth(caster, info, rays, gt.T_world_cam_rgbd, sim.cfg.rgbd.near_m, RENDER_FAR_M)
    by_rays = (time.process_time() - t0) / repeats
    shader = sim.colour_shader(caster)
    t0 = time.process_time()
    for _ in range(repeats):
        cast_image(caster, info, rays, gt.T_world_cam_rgbd, sim.cfg.rgbd.near_m, RENDER_FAR_M, shader)
    colour = (time.process_time() - t0) / repeats
    caster.world_by_footprints = True  # the static world by footprints (sim.camera_world_cast), the same rays
    t0 = time.process_time()
    for _ in range(repeats):
        cast_image(caster, info, rays, gt.T_world_cam_rgbd, sim.cfg.rgbd.near_m, RENDER_FAR_M, shader)
    footprints = (time.process_time() - t0) / repeats
    return {"lidar_one_batch_s": one_batch, "camera_bare_render_s": bare, "camera_depth_by_rays_s": by_rays,
            "camera_colour_by_rays_s": colour, "camera_colour_by_footprints_s": footprints}


def run_backend(cfg: MsotqConfig, duration_s: float, record: bool) -> dict:
    """Simulate `duration_s` on `cfg`'s backend; its timers, counts, peers and per-event costs."""
    c = cfg.sim
    t_init = time.perf_counter()
    sim = Simulation(cfg, seed=1, horizon_s=duration_s + 1.0)
    init_s = time.perf_counter() - t_init
    n = int(round(duration_s * c.physics_rate_hz))
    counts = {"lidar": 0, "rgbd": 0, "stereo": 0, "imu": 0}
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        s = sim.step()
        counts["imu"] += len(s.imu)
        counts["lidar"] += s.lidar is not None
        counts["rgbd"] += s.rgbd is not None
        counts["stereo"] += s.stereo is not None
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    peer = peers(sim)
    timing, timing_cpu = dict(sim.timing_s), dict(sim.timing_cpu_s)
    sim.close()
    D = duration_s
    results = {"backend": c.backend, "camera_colour": c.camera_colour, "camera_world_cast": c.camera_world_cast,
               "scenario": c.world.scenario, "n_actors": len(sim.actors.body_ids), "duration_s": D, "init_s": init_s, "ticks": n, "counts": counts,
               "timing_s": timing, "timing_cpu_s": timing_cpu, "wall_s": wall, "cpu_s": cpu,
               "wall_per_sim_s": wall / D, "cpu_per_sim_s": cpu / D, "peers": peer,
               "lidar_cpu_per_sim_s": timing_cpu["lidar"] / D,
               "lidar_sweep_s": timing_cpu["lidar"] / max(counts["lidar"], 1),
               "rgbd_frame_s": timing_cpu["rgbd"] / max(counts["rgbd"], 1)}
    results["lidar_sliced_over_one_batch"] = results["lidar_sweep_s"] / peer["lidar_one_batch_s"]
    results["rgbd_frame_over_bare_render"] = results["rgbd_frame_s"] / peer["camera_bare_render_s"]
    if record:
        with tempfile.TemporaryDirectory() as tmp:
            w0, c0 = time.perf_counter(), time.process_time()
            summary = record_run(cfg, seed=1, duration_s=D, out_dir=Path(tmp), progress=False,
                                 base_motion=make_base_motion(cfg))
            results["record_wall_per_sim_s"] = (time.perf_counter() - w0) / D
            results["record_cpu_per_sim_s"] = (time.process_time() - c0) / D
            results["bag_bytes_per_sim_s"] = sum(p.stat().st_size for p in (Path(tmp) / "bag").iterdir()) / D
            results["record_summary"] = summary.topics
    return results


def print_backend(r: dict) -> None:
    D, counts = r["duration_s"], r["counts"]
    per_event = {"lidar": "sweep", "rgbd": "frame", "stereo": "pair", "imu": "sample"}
    rows = []
    for k in ("physics", "motion", "actors", "gt", "imu", "lidar", "rgbd", "stereo"):
        if k not in r["timing_cpu_s"]:
            continue
        ev = counts.get(k)
        rows.append([k, r["timing_cpu_s"][k] / D, r["timing_s"][k] / D,
                     f"{1e3 * r['timing_cpu_s'][k] / ev:.2f} ms/{per_event[k]}" if ev else "-"])
    rows.append(["total", r["cpu_per_sim_s"], r["wall_per_sim_s"], f"{r['ticks']} ticks"])
    print(f"Backend {r['backend']}, colour by {r['camera_colour']}, cameras' world by {r['camera_world_cast']}: {r['scenario']} scenario, seed 1, {D:.0f} simulated s, all sensors "
          f"(init {r['init_s']:.1f} s, not counted)\n")
    print(markdown_table(["component", "CPU s per simulated s", "wall s per simulated s", "CPU per event"], rows))
    print()
    peer = r["peers"]
    print(markdown_table(["ours vs peer (same world, same run), CPU s", "ours", "peer", "ratio"], [
        ["LiDAR sweep: 50 time slices vs one rayTestBatch", r["lidar_sweep_s"], peer["lidar_one_batch_s"],
         r["lidar_sliced_over_one_batch"]],
        ["RGB-D frame vs bare getCameraImage", r["rgbd_frame_s"], peer["camera_bare_render_s"],
         r["rgbd_frame_over_bare_render"]],
        ["RGB-D depth + mask by Embree rays vs bare getCameraImage", peer["camera_depth_by_rays_s"],
         peer["camera_bare_render_s"], peer["camera_depth_by_rays_s"] / peer["camera_bare_render_s"]],
        ["RGB-D colour + depth + mask by Embree rays vs bare getCameraImage", peer["camera_colour_by_rays_s"],
         peer["camera_bare_render_s"], peer["camera_colour_by_rays_s"] / peer["camera_bare_render_s"]],
        ["the same, static world by footprints vs by Embree rays", peer["camera_colour_by_footprints_s"],
         peer["camera_colour_by_rays_s"], peer["camera_colour_by_footprints_s"] / peer["camera_colour_by_rays_s"]],
    ]))
    if "record_wall_per_sim_s" in r:
        print(f"\nrecord_run: {r['record_wall_per_sim_s']:.3g} s wall, {r['record_cpu_per_sim_s']:.3g} s CPU "
              f"per simulated s; bag {r['bag_bytes_per_sim_s'] / 1e6:.1f} MB per simulated s")
    print()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per backend")
    ap.add_argument("--backend", choices=["both", "pybullet", "embree", "embree+rays", "embree+footprints"],
                    default="both", help="both: all four; embree+rays: embree with sim.camera_colour rays and "
                                         "sim.camera_world_cast embree; embree+footprints: the same with footprints "
                                         "(the defaults)")
    ap.add_argument("--record", action="store_true", help="also time record_run (writes a bag to a temp dir)")
    ap.add_argument("--scenario", default="default", help="world scenario (crowd: 4 pedestrians and the look-alike)")
    ap.add_argument("--actor-rate-hz", type=float, default=None, help="sim.actors.update_rate_hz (default: the config's)")
    args = ap.parse_args()
    over: dict = {"world": {"scenario": args.scenario}}
    if args.actor_rate_hz is not None:
        over["actors"] = {"update_rate_hz": args.actor_rate_hz}
    cfg = load_config(overrides={"sim": over})
    backends = ["pybullet", "embree", "embree+rays", "embree+footprints"] if args.backend == "both" else [args.backend]
    runs = {}
    for b in backends:
        colour = "rays" if "+" in b else "renderer"
        world_cast = "footprints" if b.endswith("+footprints") else "embree"
        cfg_b = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={
            "backend": b.split("+")[0], "camera_colour": colour, "camera_world_cast": world_cast})})
        runs[b] = run_backend(cfg_b, args.duration, args.record)
        print_backend(runs[b])
    results: dict = {"duration_s": args.duration, "scenario": args.scenario,
                     "actor_rate_hz": cfg.sim.actors.update_rate_hz, "backends": runs}
    if len(runs) == 4:
        py, em = runs["pybullet"], runs["embree"]
        cams = {k: (r["timing_cpu_s"]["rgbd"] + r["timing_cpu_s"]["stereo"]) / r["duration_s"] for k, r in runs.items()}
        results["cameras_cpu_per_sim_s"] = cams
        print(markdown_table(["CPU s per simulated s (same run)", *runs], [
            ["RGB-D + stereo", *cams.values()], ["whole simulator", *(r["cpu_per_sim_s"] for r in runs.values())],
        ]))
        results["cameras_cpu_footprints_over_rays"] = cams["embree+footprints"] / cams["embree+rays"]
        results["lidar_cpu_embree_over_pybullet"] = em["lidar_cpu_per_sim_s"] / py["lidar_cpu_per_sim_s"]
        results["total_cpu_embree_over_pybullet"] = em["cpu_per_sim_s"] / py["cpu_per_sim_s"]
        print(markdown_table(["CPU s per simulated s (same run)", "pybullet", "embree", "embree / pybullet"], [
            ["LiDAR", py["lidar_cpu_per_sim_s"], em["lidar_cpu_per_sim_s"], results["lidar_cpu_embree_over_pybullet"]],
            ["whole simulator", py["cpu_per_sim_s"], em["cpu_per_sim_s"], results["total_cpu_embree_over_pybullet"]],
        ]))
    name = "sim_rates" if args.scenario == "default" else f"sim_rates_{args.scenario}"
    if args.actor_rate_hz is not None:
        name += f"_actors{args.actor_rate_hz:g}hz"
    print(f"\nsaved {save_results(name, results)}")


if __name__ == "__main__":
    main()
