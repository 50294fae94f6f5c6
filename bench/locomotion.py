"""Locomotion benchmark: velocity tracking, push recovery, rough floor, IMU vibration, compute.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.locomotion                  # all but endurance
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.locomotion --endurance-s 600 --only endurance

Ground truth (pybullet base pose and velocity) is read here only to score the controller,
which itself sees encoders and the (noisy, 200 Hz) IMU. Writes bench/results/locomotion.json
(or locomotion_endurance.json) and prints markdown tables.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from typing import Any

import numpy as np
import pybullet as pb

from bench._common import markdown_table, save_results
from msotq.locomotion.harness import PHYSICS_DT_S, WalkWorld, make_walk_world
from msotq.types import VelocityCommand

COMMAND_PERIOD_S = 0.05  # the MPC's 20 Hz
SETTLE_S = 1.0
TRANSIENT_S = 3.0
WINDOW_S = 5.0


class Run:
    """Steps a world, re-sends the command at 20 Hz, times the controller, watches for falls."""

    def __init__(self, world: WalkWorld) -> None:
        self.w = world
        self.cmd = VelocityCommand(0.0, 0.0, 0.0)
        self.tick_s: list[float] = []  # wall clock per controller tick
        self.tick_cpu_s: list[float] = []  # this thread's CPU time: what 8 busy neighbours don't inflate
        self.fell = False
        self.falls = 0  # separate times the trunk went down (ground truth)
        self._down = False
        self.min_z_m = 1.0
        self.max_tilt_rad = 0.0
        self._next_cmd_s = 0.0

    def step(self, force_n: tuple[float, float, float] | None = None) -> None:
        w = self.w
        if w.t_s + 1e-9 >= self._next_cmd_s:
            w.controller.set_command(self.cmd)
            self._next_cmd_s = w.t_s + COMMAND_PERIOD_S
        imu = w.imu.sample(w.t_s)
        if force_n is not None:
            w.push(force_n)
        q, qd = w.driver.read_encoders()
        t0, c0 = time.perf_counter(), time.thread_time()
        cmd = w.controller.step(w.t_s, q, qd, imu)
        self.tick_cpu_s.append(time.thread_time() - c0)
        self.tick_s.append(time.perf_counter() - t0)
        pb.setJointMotorControlArray(w.robot.body_id, list(w.robot.joint_ids), pb.TORQUE_CONTROL,
                                     forces=cmd.torque_nm.tolist(), physicsClientId=w.client)
        pb.stepSimulation(physicsClientId=w.client)
        w.t_s += PHYSICS_DT_S
        pos, r, p, _ = w.base_pose()
        self.min_z_m = min(self.min_z_m, float(pos[2]))
        self.max_tilt_rad = max(self.max_tilt_rad, abs(r), abs(p))
        # Ground-truth fall: trunk on the floor or tipped past 60 degrees.
        down = pos[2] < 0.15 or abs(r) > 1.05 or abs(p) > 1.05
        if down and not self._down:
            self.falls += 1
            self.fell = True
        # Up again only once clearly standing: no double counting of one fall.
        self._down = down or (self._down and (pos[2] < 0.25 or abs(r) > 0.3 or abs(p) > 0.3))

    def run(self, duration_s: float, force_n=None) -> None:
        for _ in range(int(round(duration_s / PHYSICS_DT_S))):
            self.step(force_n)


def tracking_case(name: str, cmd: VelocityCommand, seed: int) -> tuple[dict[str, Any], Run]:
    w = make_walk_world(seed=seed)
    run = Run(w)
    run.run(SETTLE_S)
    run.cmd = cmd
    n = int(round((TRANSIENT_S + WINDOW_S) / PHYSICS_DT_S))
    vel = np.zeros((n, 3))  # heading-frame vx, vy and yaw rate, ground truth
    for k in range(n):
        run.step()
        v, wz = w.base_velocity_body()
        vel[k] = (v[0], v[1], wz)
    w.close()
    target = np.array([cmd.v_mps, cmd.s_mps, cmd.omega_radps])
    axis = int(np.argmax(np.abs(target)))
    window = vel[-int(round(WINDOW_S / PHYSICS_DT_S)):]
    mean = window.mean(axis=0)
    err_pct = 100.0 * abs(mean[axis] - target[axis]) / abs(target[axis])
    # Rise time: the cycle-averaged (0.5 s) response first reaches 90 % of the step.
    m = int(round(0.5 / PHYSICS_DT_S))
    avg = np.convolve(vel[:, axis], np.ones(m) / m, mode="valid")
    reached = np.flatnonzero(avg * np.sign(target[axis]) >= 0.9 * abs(target[axis]))
    rise_s = float((reached[0] + m) * PHYSICS_DT_S) if reached.size else float("nan")
    others = [i for i in range(3) if i != axis]
    return {
        "case": name, "command": target.tolist(), "steady_mean": mean.tolist(),
        "steady_error_pct": err_pct, "rise_time_90_s": rise_s,
        "cross_axis_mean": {("vx", "vy", "wz")[i]: float(mean[i]) for i in others},
        "fell": run.fell, "events": [e.kind for e in w.controller.events],
    }, run


def push_case(force_n: float, v_mps: float, direction: int, seed: int) -> dict[str, Any]:
    w = make_walk_world(seed=seed)
    run = Run(w)
    run.run(SETTLE_S)
    run.cmd = VelocityCommand(v_mps, 0.0, 0.0)
    run.run(2.0)
    _, _, _, yaw = w.base_pose()
    # Lateral in the robot's own frame: along its left (+) or right (-) side.
    f = (-math.sin(yaw) * force_n * direction, math.cos(yaw) * force_n * direction, 0.0)
    run.max_tilt_rad = 0.0
    run.run(0.1, f)
    run.run(3.0)
    w.close()
    return {"force_n": force_n, "duration_s": 0.1, "v_mps": v_mps, "side": "left" if direction > 0 else "right",
            "survived": not run.fell, "max_tilt_rad": run.max_tilt_rad,
            "events": [e.kind for e in w.controller.events]}


def rough_case(bumps_m: tuple[float, float], v_mps: float, seed: int, duration_s: float) -> dict[str, Any]:
    w = make_walk_world(seed=seed, bumps_m=bumps_m)
    run = Run(w)
    run.run(SETTLE_S)
    p0 = w.base_pose()[0]
    run.cmd = VelocityCommand(v_mps, 0.0, 0.0)
    run.run(duration_s)
    p1 = w.base_pose()[0]
    w.close()
    return {"bumps_m": list(bumps_m), "v_mps": v_mps, "duration_s": duration_s,
            "distance_m": float(np.linalg.norm((p1 - p0)[:2])), "mean_speed_mps": float(np.linalg.norm((p1 - p0)[:2]) / duration_s),
            "fell": run.fell, "max_tilt_rad": run.max_tilt_rad, "events": [e.kind for e in w.controller.events]}


def imu_spectrum(v_mps: float, seed: int, duration_s: float) -> dict[str, Any]:
    w = make_walk_world(seed=seed)
    run = Run(w)
    run.run(SETTLE_S)
    run.cmd = VelocityCommand(v_mps, 0.0, 0.0)
    run.run(2.0)
    acc = []
    for _ in range(int(round(duration_s / PHYSICS_DT_S))):
        run.step()
        s = w.imu.latest
        if s is not None and (not acc or s.stamp_s > acc[-1][0]):
            acc.append((s.stamp_s, *s.accel_mps2))
    cycle_s = w.controller.cfg.gait.cycle_s
    w.close()
    a = np.array(acc)
    dt = float(np.median(np.diff(a[:, 0])))
    x = a[:, 1:] - a[:, 1:].mean(axis=0)
    n = x.shape[0]
    win = np.hanning(n)
    # Single-sided amplitude spectrum: a sinusoid of amplitude A shows as A.
    spec = np.abs(np.fft.rfft(x * win[:, None], axis=0)) * 2.0 / win.sum()
    freqs = np.fft.rfftfreq(n, dt)
    f_gait = 1.0 / cycle_s

    def amp_at(f: float) -> list[float]:
        band = np.abs(freqs - f) <= 0.15
        return spec[band].max(axis=0).tolist()

    band = (freqs > 0.5) & (freqs < 20.0)
    peak = [float(freqs[band][np.argmax(spec[band, i])]) for i in range(3)]
    floor = np.median(spec[band], axis=0)
    return {"v_mps": v_mps, "duration_s": duration_s, "imu_rate_hz": 1.0 / dt,
            "gait_frequency_hz": f_gait, "amplitude_at_gait_f_mps2_xyz": amp_at(f_gait),
            "amplitude_at_2x_gait_f_mps2_xyz": amp_at(2 * f_gait),
            "peak_frequency_hz_xyz": peak, "median_spectrum_floor_mps2_xyz": floor.tolist(),
            "rms_mps2_xyz": x.std(axis=0).tolist()}


def endurance(duration_s: float, seed: int, name: str) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    w = make_walk_world(seed=seed)
    run = Run(w)
    run.run(SETTLE_S)
    t_end = w.t_s + duration_s
    n_cmds = 0
    wall0 = time.time()
    path_m = 0.0
    p_prev = w.base_pose()[0]
    # The run goes on after a fall: the controller's recovery is part of what is measured.
    while t_end - w.t_s > 0.5 * PHYSICS_DT_S:  # float clock: stop within half a tick
        # A new random command every 2-5 s, anywhere within the limits.
        run.cmd = VelocityCommand(float(rng.uniform(-0.5, 1.0)), float(rng.uniform(-0.3, 0.3)),
                                  float(rng.uniform(-1.5, 1.5)))
        n_cmds += 1
        run.run(min(float(rng.uniform(2.0, 5.0)), t_end - w.t_s))
        p = w.base_pose()[0]
        path_m += float(np.linalg.norm((p - p_prev)[:2]))
        p_prev = p
        # Progress so far, in case the run is stopped before the end.
        save_results(name, {"endurance_partial": {"simulated_s": w.t_s - SETTLE_S, "commands": n_cmds,
                                                  "falls": run.falls, "path_m": path_m,
                                                  "wall_s": time.time() - wall0}})
    ev = [e.kind for e in w.controller.events]
    out = {"requested_s": duration_s, "simulated_s": w.t_s - SETTLE_S, "commands": n_cmds,
           "falls_ground_truth": run.falls, "controller_fall_events": ev.count("fall"),
           "recovered_events": ev.count("recovered"), "turn_limited_commands": w.controller.stats.turn_limited,
           "min_trunk_z_m": run.min_z_m, "max_tilt_rad": run.max_tilt_rad, "path_m": path_m,
           "wall_s": time.time() - wall0, "tick_median_ms": 1e3 * float(np.median(run.tick_s)),
           "tick_cpu_median_ms": 1e3 * float(np.median(run.tick_cpu_s))}
    w.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default="tracking,push,rough,imu")
    ap.add_argument("--endurance-s", type=float, default=600.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    parts = set(args.only.split(","))
    res: dict[str, Any] = {}
    name = "locomotion_endurance" if parts == {"endurance"} else "locomotion"
    ticks: list[float] = []
    ticks_cpu: list[float] = []
    if "tracking" in parts:
        cases = [("v=0.2", VelocityCommand(0.2, 0, 0)), ("v=0.5", VelocityCommand(0.5, 0, 0)),
                 ("v=0.8", VelocityCommand(0.8, 0, 0)), ("s=+0.2", VelocityCommand(0, 0.2, 0)),
                 ("s=-0.2", VelocityCommand(0, -0.2, 0)), ("w=+1.0", VelocityCommand(0, 0, 1.0)),
                 ("w=-1.0", VelocityCommand(0, 0, -1.0))]
        res["tracking"] = []
        for i, (n, c) in enumerate(cases):
            r, run = tracking_case(n, c, args.seed + i)
            res["tracking"].append(r)
            ticks += run.tick_s
            ticks_cpu += run.tick_cpu_s
            save_results(name, res)
        res["compute"] = {"ticks": len(ticks), "median_ms": 1e3 * float(np.median(ticks)),
                          "p90_ms": 1e3 * float(np.percentile(ticks, 90)),
                          "p99_ms": 1e3 * float(np.percentile(ticks, 99)),
                          "cpu_median_ms": 1e3 * float(np.median(ticks_cpu)),
                          "cpu_p90_ms": 1e3 * float(np.percentile(ticks_cpu, 90)),
                          "load_average_1min": os.getloadavg()[0]}
        print(markdown_table(
            ["case", "command", "steady mean (vx, vy, ω)", "error %", "rise 90 % (s)", "fell"],
            [[r["case"], str(r["command"]), "(" + ", ".join(f"{x:.3f}" for x in r["steady_mean"]) + ")",
              r["steady_error_pct"], r["rise_time_90_s"], r["fell"]] for r in res["tracking"]]))
        c = res["compute"]
        print(f"\ncontroller compute per tick over {c['ticks']} ticks: wall median {c['median_ms']:.3f} ms, "
              f"p90 {c['p90_ms']:.3f} ms, p99 {c['p99_ms']:.3f} ms; thread CPU median {c['cpu_median_ms']:.3f} ms, "
              f"p90 {c['cpu_p90_ms']:.3f} ms (1-min load average {c['load_average_1min']:.1f} on "
              f"{os.cpu_count()} cores)\n")
    if "push" in parts:
        res["push"] = [push_case(f, v, d, args.seed + 10) for f in (100.0, 150.0) for v in (0.0, 0.5)
                       for d in (1, -1)]
        save_results(name, res)
        print(markdown_table(["force (N) × 0.1 s", "walking at (m/s)", "side", "survived", "max tilt (rad)"],
                             [[r["force_n"], r["v_mps"], r["side"], r["survived"], r["max_tilt_rad"]]
                              for r in res["push"]]) + "\n")
    if "rough" in parts:
        res["rough"] = [rough_case((0.02, 0.03), v, args.seed + 20, 12.0) for v in (0.3, 0.5)]
        save_results(name, res)
        print(markdown_table(["bumps (m)", "command (m/s)", "distance (m) in 12 s", "fell", "max tilt (rad)"],
                             [[str(r["bumps_m"]), r["v_mps"], r["distance_m"], r["fell"], r["max_tilt_rad"]]
                              for r in res["rough"]]) + "\n")
    if "imu" in parts:
        res["imu"] = imu_spectrum(0.5, args.seed + 30, 10.0)
        save_results(name, res)
        s = res["imu"]
        print(markdown_table(
            ["axis", f"amplitude at {s['gait_frequency_hz']:.1f} Hz (m/s²)",
             f"at {2 * s['gait_frequency_hz']:.1f} Hz (m/s²)", "peak (Hz)", "spectrum median (m/s²)", "RMS (m/s²)"],
            [[ax, s["amplitude_at_gait_f_mps2_xyz"][i], s["amplitude_at_2x_gait_f_mps2_xyz"][i],
              s["peak_frequency_hz_xyz"][i], s["median_spectrum_floor_mps2_xyz"][i], s["rms_mps2_xyz"][i]]
             for i, ax in enumerate("xyz")]) + "\n")
    if "endurance" in parts:
        res["endurance"] = endurance(args.endurance_s, args.seed + 40, name)
        e = res["endurance"]
        print(markdown_table(["simulated (s)", "commands", "falls (ground truth)", "fall events",
                              "recovered events", "min trunk z (m)", "max tilt (rad)", "path (m)", "wall (s)"],
                             [[e["simulated_s"], e["commands"], e["falls_ground_truth"],
                               e["controller_fall_events"], e["recovered_events"], e["min_trunk_z_m"],
                               e["max_tilt_rad"], e["path_m"], e["wall_s"]]]))
    p = save_results(name, res)
    print(f"\nsaved {p}")


if __name__ == "__main__":
    main()
