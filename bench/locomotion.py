"""Locomotion benchmark: velocity tracking, push recovery, rough floor, IMU vibration, compute.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.locomotion                  # all but endurance
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.locomotion --only endurance  # 300 s up to the speed limit, arena floor
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.locomotion --only turnlimit  # is the |v|·|ω| cap needed?
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.locomotion --only replay --timeline RUN/timeline.csv \
        --replay-starts 165,168 --replay-end 176            # a closed-loop run's commands, replayed
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.locomotion --only switch --switch-accel-s 0.125,0.5
        # side step, then ahead: the switch at 10 phases of the gait
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.locomotion --only envelope  # steady (v, s, ω) grid
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.locomotion --only fast  # 1.2, 1.5 m/s: speed, pushes at 4 phases
    # switch, envelope, fast: --set SECTION.FIELD=X,... tries locomotion settings (a candidate fix)

Ground truth (pybullet base pose and velocity) is read here only to score the controller,
which itself sees encoders and the (noisy, 200 Hz) IMU. Writes bench/results/locomotion.json
(or locomotion_endurance.json, locomotion_turn_limit.json, locomotion_replay.json,
locomotion_switch.json, locomotion_envelope.json, locomotion_fast.json) and prints
markdown tables.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb

from bench._common import markdown_table, save_results
from msotq.config import load_config
from msotq.config.locomotion import GaitConfig, LocomotionConfig
from msotq.errors import ConfigError
from msotq.locomotion.controller import Locomotion
from msotq.locomotion.factory import make_locomotion
from msotq.locomotion.harness import PHYSICS_DT_S, WalkWorld, make_walk_world
from msotq.locomotion.odometry import LegInertialOdometry
from msotq.locomotion.walking import WalkingMotion, place_on_feet
from msotq.sim.a1_motion import ghost_pair
from msotq.sim.simulation import Simulation
from msotq.types import VelocityCommand

COMMAND_PERIOD_S = 0.05  # the MPC's 20 Hz
SETTLE_S = 1.0
TRANSIENT_S = 3.0
WINDOW_S = 5.0


class FallCounter:
    """Ground-truth falls (evaluation only): trunk on the floor or tipped past 60 degrees;
    up again only once clearly standing, so one fall is counted once."""

    def __init__(self) -> None:
        self.falls = 0
        self.fell = False
        self.min_z_m = 1.0
        self.max_tilt_rad = 0.0
        self._down = False

    def watch_fall(self, z_m: float, roll_rad: float, pitch_rad: float) -> None:
        self.min_z_m = min(self.min_z_m, z_m)
        self.max_tilt_rad = max(self.max_tilt_rad, abs(roll_rad), abs(pitch_rad))
        down = z_m < 0.15 or abs(roll_rad) > 1.05 or abs(pitch_rad) > 1.05
        if down and not self._down:
            self.falls += 1
            self.fell = True
        self._down = down or (self._down and (z_m < 0.25 or abs(roll_rad) > 0.3 or abs(pitch_rad) > 0.3))


class Run(FallCounter):
    """Steps a world, re-sends the command at 20 Hz, times the controller, watches for falls."""

    def __init__(self, world: WalkWorld) -> None:
        super().__init__()
        self.w = world
        self.cmd = VelocityCommand(0.0, 0.0, 0.0)
        self.tick_s: list[float] = []  # wall clock per controller tick
        self.tick_cpu_s: list[float] = []  # this thread's CPU time: what 8 busy neighbours don't inflate
        self._next_cmd_s = 0.0
        step = world.controller.step

        def timed_step(*args):
            t0, c0 = time.perf_counter(), time.thread_time()
            out = step(*args)
            self.tick_cpu_s.append(time.thread_time() - c0)
            self.tick_s.append(time.perf_counter() - t0)
            return out

        world.controller.step = timed_step  # type: ignore[method-assign]

    def step(self, force_n: tuple[float, float, float] | None = None) -> None:
        w = self.w
        if w.t_s + 1e-9 >= self._next_cmd_s:
            w.controller.set_command(self.cmd)
            self._next_cmd_s = w.t_s + COMMAND_PERIOD_S
        imu = w.imu.sample(w.t_s)
        if force_n is not None:
            w.push(force_n)
        # The driver runs the controller at its control rate and the motor PD in between.
        w.driver.apply(w.t_s, imu)
        pb.stepSimulation(physicsClientId=w.client)
        w.t_s += PHYSICS_DT_S
        pos, r, p, _ = w.base_pose()
        self.watch_fall(float(pos[2]), r, p)

    def run(self, duration_s: float, force_n=None) -> None:
        for _ in range(int(round(duration_s / PHYSICS_DT_S))):
            self.step(force_n)


def tracking_case(name: str, cmd: VelocityCommand, seed: int, controller=None) -> tuple[dict[str, Any], Run]:
    w = make_walk_world(controller, seed=seed)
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


def push_case(force_n: float, v_mps: float, direction: int, seed: int,
              foot_lateral_offset_m: float | None = None, loco_overrides: dict | None = None,
              delay_s: float = 0.0) -> dict[str, Any]:
    """`delay_s` later than the default push time: another phase of the gait."""
    controller = None
    if foot_lateral_offset_m is not None:  # a wider stance than the default
        controller = Locomotion(LocomotionConfig(gait=GaitConfig(foot_lateral_offset_m=foot_lateral_offset_m)))
    elif loco_overrides:
        controller = make_locomotion(load_config(overrides={"locomotion": loco_overrides}).locomotion)
    w = make_walk_world(controller, seed=seed)
    run = Run(w)
    run.run(SETTLE_S)
    run.cmd = VelocityCommand(v_mps, 0.0, 0.0)
    # 2 s into trotting, or 1 s after the speed ramp reaches v_mps if that is later.
    run.run(max(2.0, abs(v_mps) / w.controller.cfg.limits.accel_v_up_mps2 + 1.0) + delay_s)
    _, _, _, yaw = w.base_pose()
    # Lateral in the robot's own frame: along its left (+) or right (-) side.
    f = (-math.sin(yaw) * force_n * direction, math.cos(yaw) * force_n * direction, 0.0)
    run.max_tilt_rad = 0.0
    run.run(0.1, f)
    run.run(3.0)
    w.close()
    stance = w.controller.cfg.gait.foot_lateral_offset_m
    return {"force_n": force_n, "duration_s": 0.1, "v_mps": v_mps, "side": "left" if direction > 0 else "right",
            "delay_s": delay_s,
            "foot_lateral_offset_m": stance,
            "survived": not run.fell, "max_tilt_rad": run.max_tilt_rad,
            "events": [e.kind for e in w.controller.events]}


def rough_case(bumps_m: tuple[float, float], v_mps: float, seed: int, duration_s: float,
               controller=None) -> dict[str, Any]:
    w = make_walk_world(controller, seed=seed, bumps_m=bumps_m)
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


class ArenaRun(FallCounter):
    """The A1 walking in `msotq.sim`'s arena, commanded at 20 Hz by `policy(t, dead-reckoned pose)`;
    ground truth judges falls, wall and block contacts and drift; the Husky passes through it."""

    def __init__(self, seed: int, policy, scenario: str = "open", n_blocks: int = 0,
                 loco_overrides: dict | None = None) -> None:
        super().__init__()
        self.cfg = load_config(overrides={"sim": {"world": {"scenario": scenario, "n_blocks": n_blocks}},
                                          "locomotion": loco_overrides or {}})
        self.loco = make_locomotion(self.cfg.locomotion)
        self.sim = Simulation(self.cfg, seed, horizon_s=10.0, base_motion=WalkingMotion(self.loco),
                              sensors=frozenset({"imu"}))
        sim = self.sim
        place_on_feet(sim.client, sim.a1.body_id, sim.a1.foot_link_ids)
        ghost_pair(sim.client, sim.a1.body_id, sim.husky.body_id)
        self.odometry = LegInertialOdometry(sim.spec.a1_start_xyyaw)
        self.policy = policy
        self.obstacles = frozenset(sim.bodies.wall_ids + sim.bodies.block_ids)
        self.floor_friction = float(pb.getDynamicsInfo(sim.bodies.floor_id, -1, physicsClientId=sim.client)[1])
        self.foot_friction = float(pb.getDynamicsInfo(sim.a1.body_id, sim.a1.foot_link_ids[0],
                                                      physicsClientId=sim.client)[1])
        self.collisions = 0
        self._touching = False
        self.path_m = 0.0
        self._xy_prev = np.array(sim.spec.a1_start_xyyaw[:2])
        self._every = int(round(COMMAND_PERIOD_S / sim.dt_s))
        self.drift_m: list[float] = []
        self.fast_s = {1.0: 0.0, 1.2: 0.0}  # time with the followed forward command above each speed

    def step(self) -> None:
        sim = self.sim
        if sim.tick % self._every == 0:
            self.loco.set_command(self.policy(sim.t_s, self.odometry.pose))
        st = sim.step()
        for v in self.fast_s:
            self.fast_s[v] += sim.dt_s if self.loco.command[0] > v else 0.0
        if self.loco.state is not None:
            self.odometry.update(sim.dt_s, self.loco.state)
        # Ground truth, to judge only.
        T = st.gt.T_world_base
        pos = T[:3, 3]
        r = math.atan2(T[2, 1], T[2, 2])
        p = -math.asin(max(-1.0, min(1.0, T[2, 0])))
        self.watch_fall(float(pos[2]), r, p)
        if sim.tick % 5 == 0:
            contacts = pb.getContactPoints(bodyA=sim.a1.body_id, physicsClientId=sim.client)
            hit = any(c[2] in self.obstacles for c in contacts)
            self.collisions += int(hit and not self._touching)
            self._touching = hit
        if sim.tick % 50 == 0:
            self.path_m += float(np.linalg.norm(pos[:2] - self._xy_prev))
            self._xy_prev = pos[:2].copy()
            x, y, _ = self.odometry.pose
            self.drift_m.append(float(math.hypot(x - pos[0], y - pos[1])))

    def run(self, duration_s: float) -> None:
        for _ in range(int(round(duration_s / self.sim.dt_s))):
            self.step()

    def true_xy(self) -> np.ndarray:
        return np.array(pb.getBasePositionAndOrientation(self.sim.a1.body_id, physicsClientId=self.sim.client)[0][:2])

    def close(self) -> None:
        self.sim.close()


class RandomInArena:
    """Random commands within the limits, a new one every 2-5 s; beyond `return_radius_m` from the
    centre (by its own estimate) it walks back until within `resume_radius_m`."""

    def __init__(self, rng: np.random.Generator, return_radius_m: float = 5.0, resume_radius_m: float = 2.5,
                 v_range_mps: tuple[float, float] = (-0.5, 1.0)) -> None:
        self.rng = rng
        self.v_range_mps = v_range_mps
        self.return_radius_m = return_radius_m
        self.resume_radius_m = resume_radius_m
        self.returning = False
        self.commands = 0
        self.returns = 0
        self._cmd = VelocityCommand(0.0, 0.0, 0.0)
        self._next_s = 0.0

    def __call__(self, t_s: float, pose: tuple[float, float, float]) -> VelocityCommand:
        x, y, yaw = pose
        r = math.hypot(x, y)
        if not self.returning and r > self.return_radius_m:
            self.returning = True
            self.returns += 1
        elif self.returning and r < self.resume_radius_m:
            self.returning = False
            self._next_s = t_s
        if self.returning:
            err = math.atan2(-y, -x) - yaw
            err = (err + math.pi) % (2 * math.pi) - math.pi
            # Turn on the spot when facing away, walk while turning when roughly facing home.
            v = 0.5 if abs(err) < 0.8 else 0.0
            return VelocityCommand(v, 0.0, float(np.clip(2.0 * err, -1.0, 1.0)), t_s)
        if t_s >= self._next_s:
            rng = self.rng
            self._cmd = VelocityCommand(float(rng.uniform(*self.v_range_mps)), float(rng.uniform(-0.3, 0.3)),
                                        float(rng.uniform(-1.5, 1.5)), t_s)
            self._next_s = t_s + float(rng.uniform(2.0, 5.0))
            self.commands += 1
        return self._cmd


def endurance(duration_s: float, seed: int, name: str, v_max_mps: float | None = None,
              v_min_mps: float | None = None) -> dict[str, Any]:
    """`duration_s` of random commands on the arena floor (scenario open, no blocks: walls only), forward
    speeds from `v_min_mps` to `v_max_mps` (default: the command limits)."""
    lim = load_config().locomotion.limits
    v_range = (lim.v_min_mps if v_min_mps is None else v_min_mps, lim.v_max_mps if v_max_mps is None else v_max_mps)
    policy = RandomInArena(np.random.default_rng(seed), v_range_mps=v_range)
    run = ArenaRun(seed, policy)
    run.run(SETTLE_S)
    wall0, cpu0 = time.time(), time.process_time()
    n_chunks = int(math.ceil(duration_s / 10.0))
    for k in range(n_chunks):
        run.run(min(10.0, duration_s - 10.0 * k))
        if k % 6 == 5:  # progress, in case the run is stopped before the end
            save_results(name, {"endurance_partial": {"simulated_s": run.sim.t_s - SETTLE_S, "falls": run.falls,
                                                      "collisions": run.collisions, "path_m": run.path_m,
                                                      "wall_s": time.time() - wall0}})
    ev = [e.kind for e in run.loco.events]
    xy = run.true_xy()
    out = {"world": "arena (scenario open, walls only)", "v_range_mps": list(v_range),
           "floor_friction": run.floor_friction,
           "foot_friction": run.foot_friction, "combined_friction": run.floor_friction * run.foot_friction,
           "requested_s": duration_s, "simulated_s": run.sim.t_s - SETTLE_S, "commands": policy.commands,
           "returns_to_centre": policy.returns, "falls_ground_truth": run.falls,
           "seconds_above_1_0_mps": run.fast_s[1.0], "seconds_above_1_2_mps": run.fast_s[1.2],
           "controller_fall_events": ev.count("fall"), "recovered_events": ev.count("recovered"),
           "wall_collisions": run.collisions, "turn_limited_commands": run.loco.stats.turn_limited,
           "max_turn_accel_mps2": run.cfg.locomotion.limits.max_turn_accel_mps2,
           "min_trunk_z_m": run.min_z_m, "max_tilt_rad": run.max_tilt_rad, "path_m": run.path_m,
           "final_distance_from_centre_m": float(np.linalg.norm(xy)),
           "dead_reckoning_drift_final_m": run.drift_m[-1] if run.drift_m else float("nan"),
           "dead_reckoning_drift_max_m": max(run.drift_m) if run.drift_m else float("nan"),
           "wall_s": time.time() - wall0, "cpu_s": time.process_time() - cpu0,
           "load_average_1min": os.getloadavg()[0]}
    run.close()
    return out


def turn_limit_case(max_turn_accel_mps2: float, seed: int, turn_s: float = 15.0) -> dict[str, Any]:
    """Does the trot stay up at v = 1 m/s, ω = 1.5 rad/s with the |v|·|ω| cap at `max_turn_accel_mps2`?
    It walks 4 m out first, so that the circle stays clear of the walls."""
    cmd = {"c": VelocityCommand(0.8, 0.0, 0.0)}
    run = ArenaRun(seed, lambda t, pose: cmd["c"],
                   loco_overrides={"limits": {"max_turn_accel_mps2": max_turn_accel_mps2}})
    run.run(SETTLE_S + 5.0)
    cmd["c"] = VelocityCommand(1.0, 0.0, -1.5)
    run.max_tilt_rad = 0.0
    run.run(turn_s)
    out = {"max_turn_accel_mps2": max_turn_accel_mps2, "command": [1.0, 0.0, -1.5],
           "followed_omega_radps": float(run.loco.command[2]), "seconds": turn_s, "falls": run.falls,
           "max_tilt_rad": run.max_tilt_rad, "wall_collisions": run.collisions,
           "events": [e.kind for e in run.loco.events]}
    run.close()
    return out


REPLAY_VARIANTS = ("as logged", "s = 0", "ω = 0", "v ≤ 0.7")


def read_timeline_commands(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, [v, s, ω]) from a closed-loop run's timeline.csv (`msotq track`); ValueError naming
    the file and the field when it is not one."""
    import csv

    need = ("t_s", "v_mps", "s_mps", "omega_radps")
    try:
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as e:
        raise ValueError(f"{path}: cannot read it ({e.strerror}); expected the timeline.csv of `msotq track`") from e
    missing = [k for k in need if not rows or k not in rows[0]]
    if missing:
        raise ValueError(f"{path}: field(s) {missing}: expected the columns {list(need)} of `msotq track`'s timeline.csv")
    try:
        t = np.array([float(r["t_s"]) for r in rows])
        cmd = np.array([[float(r["v_mps"]), float(r["s_mps"]), float(r["omega_radps"])] for r in rows])
    except ValueError as e:
        raise ValueError(f"{path}: a command field is not a number ({e})") from e
    return t, cmd


def replay_case(t_log: np.ndarray, cmd_log: np.ndarray, start_s: float, end_s: float, variant: str,
                accel_s_mps2: float | None, seed: int) -> dict[str, Any]:
    """A closed-loop run's logged (v, s, ω) from `start_s` to `end_s`, replayed at 20 Hz from standing:
    does the command sequence itself tip the trot? `variant` changes one input, `accel_s_mps2` the ramp."""
    def policy(t_s: float, pose) -> VelocityCommand:
        i = min(max(int(np.searchsorted(t_log, start_s + t_s, side="right")) - 1, 0), len(t_log) - 1)
        v, s, w = cmd_log[i]
        if variant == "s = 0":
            s = 0.0
        elif variant == "ω = 0":
            w = 0.0
        elif variant == "v ≤ 0.7":
            v = min(v, 0.7)
        return VelocityCommand(float(v), float(s), float(w))

    over = {} if accel_s_mps2 is None else {"limits": {"accel_s_mps2": accel_s_mps2}}
    run = ArenaRun(seed, policy, scenario="open", loco_overrides=over)
    try:
        run.run(end_s - start_s)
    finally:
        run.close()
    return {"start_s": start_s, "end_s": end_s, "variant": variant,
            "accel_s_mps2": accel_s_mps2 if accel_s_mps2 is not None else run.cfg.locomotion.limits.accel_s_mps2,
            "falls": run.falls, "max_tilt_rad": run.max_tilt_rad, "min_trunk_z_m": run.min_z_m,
            "collisions": run.collisions}


SWITCH_VARIANTS = ("v, s and ω", "v only", "s only", "ω only")


def envelope_case(command: tuple[float, float, float], seed: int, loco_overrides: dict | None = None,
                  settle_s: float = 3.0, hold_s: float = 5.0) -> dict[str, Any]:
    """One steady (v, s, ω) from standing: the max tilt (ground truth) over `hold_s` once the ramps
    are done, so that a growing tilt is the trot's own instability, not a transition's."""
    run = ArenaRun(seed, lambda t, pose: VelocityCommand(*command), loco_overrides=loco_overrides or {})
    lim = run.cfg.locomotion.limits
    ramp_s = max(abs(command[0]) / lim.accel_v_up_mps2, abs(command[1]) / lim.accel_s_mps2,
                 abs(command[2]) / lim.accel_omega_radps2)
    settle_s = max(settle_s, ramp_s + 0.5)
    try:
        run.run(settle_s)
        tilt_ramp = run.max_tilt_rad
        run.max_tilt_rad = 0.0
        run.run(hold_s)
    finally:
        run.close()
    return {"command": list(command), "locomotion_overrides": loco_overrides or {}, "settle_s": settle_s,
            "max_tilt_ramp_rad": tilt_ramp,
            "max_tilt_steady_rad": run.max_tilt_rad, "falls": run.falls, "collisions": run.collisions}


def parse_settings(text: str) -> dict[str, dict[str, float]]:
    """"pd.attitude_kd_nms_per_rad=8,gait.raibert_gain_s=0.05" as nested locomotion overrides."""
    out: dict[str, dict[str, float]] = {}
    for item in (x.strip() for x in text.split(",") if x.strip()):
        key, eq, value = item.partition("=")
        section, dot, field = key.strip().partition(".")
        if not eq or not dot or not section or not field:
            raise ValueError(f"{item!r}: expected SECTION.FIELD=NUMBER")
        try:
            out.setdefault(section, {})[field] = float(value)
        except ValueError:
            raise ValueError(f"{item!r}: expected a number after '='") from None
    return out


def switch_case(lateral_sign: float, switch_delay_s: float, accel_s_mps2: float | None, seed: int,
                variant: str = "v, s and ω", loco_overrides: dict | None = None, side_s: float = 3.0,
                after_s: float = 3.0, ahead_v_mps: float = 0.9) -> dict[str, Any]:
    """A side step (0.5, ±0.25, ∓0.25) switched to ahead (ahead_v_mps, 0, ∓0.12) `side_s + switch_delay_s`
    after the start, one component only per `variant`; the max tilt after it is ground truth, evaluation only."""
    side = (0.5, 0.25 * lateral_sign, -0.25 * lateral_sign)
    full = (ahead_v_mps, 0.0, -0.12 * lateral_sign)
    keep = {"v, s and ω": (), "v only": (1, 2), "s only": (0, 2), "ω only": (0, 1)}[variant]
    ahead = tuple(side[i] if i in keep else full[i] for i in range(3))
    cmd = {"c": VelocityCommand(*side)}
    over = {k: dict(v) for k, v in (loco_overrides or {}).items()}
    if accel_s_mps2 is not None:
        over.setdefault("limits", {})["accel_s_mps2"] = accel_s_mps2
    run = ArenaRun(seed, lambda t, pose: cmd["c"], loco_overrides=over)
    try:
        run.run(side_s + switch_delay_s)
        tilt_before = run.max_tilt_rad
        cmd["c"] = VelocityCommand(*ahead)
        run.max_tilt_rad = 0.0
        run.run(after_s)
    finally:
        run.close()
    return {"lateral_sign": lateral_sign, "switch_delay_s": switch_delay_s, "variant": variant,
            "locomotion_overrides": loco_overrides or {},
            "accel_s_mps2": accel_s_mps2 if accel_s_mps2 is not None else run.cfg.locomotion.limits.accel_s_mps2,
            "side_command": list(side), "ahead_command": list(ahead),
            "max_tilt_before_rad": tilt_before, "max_tilt_after_rad": run.max_tilt_rad, "falls": run.falls,
            "collisions": run.collisions}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default="tracking,push,rough,imu,wide")
    ap.add_argument("--endurance-s", type=float, default=300.0)
    ap.add_argument("--endurance-v-max", type=float, help="endurance: highest random forward speed, m/s "
                                                           "(default: the command limit)")
    ap.add_argument("--endurance-v-min", type=float,
                    help="endurance: lowest random forward speed, m/s (default: the lowest command limit); "
                         "given, the run writes locomotion_endurance_fast.json")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeline", type=Path, help="replay: a closed-loop run's timeline.csv")
    ap.add_argument("--replay-starts", default="165,168", help="replay: start times in the run (s), comma-separated")
    ap.add_argument("--replay-end", type=float, default=176.0, help="replay: end time in the run (s)")
    ap.add_argument("--replay-accel-s", default="0.25", help="replay: lateral ramps (m/s²) to try beside the default")
    ap.add_argument("--switch-accel-s", default="", help="switch: lateral ramps (m/s²) to try beside the default")
    ap.add_argument("--switch-phases", type=int, default=10, help="switch: switch times over one 0.5 s gait cycle")
    ap.add_argument("--switch-ahead-v", type=float, default=0.9, help="switch: forward speed after the side step, m/s")
    ap.add_argument("--peer", default="", help="switch: locomotion settings to run beside --set in the same run, "
                                               "e.g. limits.lateral_cap_from_v_mps=1.0")
    ap.add_argument("--fast-phases", type=int, default=4, help="fast: push times, 0.1 s apart")
    ap.add_argument("--set", default="", help="switch, envelope, fast: locomotion settings to try, e.g. "
                                              "pd.attitude_kd_nms_per_rad=8,gait.raibert_gain_s=0.05")
    # ';' between the names: the first one has a comma of its own.
    ap.add_argument("--switch-variants", default=";".join(SWITCH_VARIANTS),
                    help=f"switch: which of {SWITCH_VARIANTS} at the default ramp, ';'-separated")
    args = ap.parse_args()
    parts = set(args.only.split(","))
    res: dict[str, Any] = {}
    name = ("locomotion_endurance" + ("_fast" if args.endurance_v_min is not None else "") if parts == {"endurance"}
            else "locomotion_turn_limit" if parts == {"turnlimit"}
            else "locomotion_replay" if parts == {"replay"}
            else "locomotion_switch" + ("" if args.switch_ahead_v == 0.9 else f"_ahead{args.switch_ahead_v:g}")
            if parts == {"switch"}
            else "locomotion_envelope" if parts == {"envelope"}
            else "locomotion_fast" if parts == {"fast"} else "locomotion")
    ticks: list[float] = []
    ticks_cpu: list[float] = []
    if "tracking" in parts:
        cases = [("v=0.2", VelocityCommand(0.2, 0, 0)), ("v=0.5", VelocityCommand(0.5, 0, 0)),
                 ("v=0.8", VelocityCommand(0.8, 0, 0)), ("s=+0.2", VelocityCommand(0, 0.2, 0)),
                 ("s=-0.2", VelocityCommand(0, -0.2, 0)), ("w=+1.0", VelocityCommand(0, 0, 1.0)),
                 ("w=-1.0", VelocityCommand(0, 0, -1.0)), ("v=1.0", VelocityCommand(1.0, 0, 0)),
                 ("v=1.2", VelocityCommand(1.2, 0, 0)), ("v=1.5", VelocityCommand(1.5, 0, 0))]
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
        res["push"] = [push_case(100.0, v, d, args.seed + 10) for v in (0.0, 0.5, 1.0, 1.2, 1.5) for d in (1, -1)]
        res["push"] += [push_case(150.0, v, d, args.seed + 10) for v in (0.0, 0.5) for d in (1, -1)]
        # Beyond the issue: 150 N with the stance feet 3 cm further out (gait.foot_lateral_offset_m).
        res["push"] += [push_case(150.0, v, d, args.seed + 10, foot_lateral_offset_m=0.03)
                        for v in (0.0, 0.5) for d in (1, -1)]
        save_results(name, res)
        print(markdown_table(["force (N) × 0.1 s", "walking at (m/s)", "side", "stance offset (m)", "survived",
                              "max tilt (rad)"],
                             [[r["force_n"], r["v_mps"], r["side"], r["foot_lateral_offset_m"], r["survived"],
                               r["max_tilt_rad"]] for r in res["push"]]) + "\n")
    if "wide" in parts:
        # What the wider stance costs: tracking at the fastest step and on the rough floor.
        def wide() -> Locomotion:
            return Locomotion(LocomotionConfig(gait=GaitConfig(foot_lateral_offset_m=0.03)))

        rows = []
        for i, (n, c) in enumerate([("v=0.8", VelocityCommand(0.8, 0, 0)), ("s=+0.2", VelocityCommand(0, 0.2, 0))]):
            for label, ctrl in (("0.0 (default)", None), ("0.03", wide())):
                r, _ = tracking_case(n, c, args.seed + 2 + i, ctrl)
                rows.append([n, label, r["steady_error_pct"], r["rise_time_90_s"], r["fell"]])
        res["wide_stance"] = rows
        rough = [rough_case((0.02, 0.03), v, args.seed + 20, 12.0, wide()) for v in (0.3, 0.5)]
        res["wide_stance_rough"] = rough
        save_results(name, res)
        print(markdown_table(["case", "stance offset (m)", "error %", "rise 90 % (s)", "fell"], rows) + "\n")
        print(markdown_table(["bumps (m), stance offset 0.03 m", "command (m/s)", "distance (m) in 12 s", "fell",
                              "max tilt (rad)"],
                             [[str(r["bumps_m"]), r["v_mps"], r["distance_m"], r["fell"], r["max_tilt_rad"]]
                              for r in rough]) + "\n")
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
    if "turnlimit" in parts:
        res["turn_limit"] = []
        for a in (0.5, 0.75, 1.0, 1.5):
            res["turn_limit"].append(turn_limit_case(a, args.seed + 50))
            save_results(name, res)
        print(markdown_table(["|v|·|ω| cap (m/s²)", "command (v, s, ω)", "ω followed (rad/s)", "seconds",
                              "falls (ground truth)", "max tilt (rad)"],
                             [[r["max_turn_accel_mps2"], str(r["command"]), r["followed_omega_radps"], r["seconds"],
                               r["falls"], r["max_tilt_rad"]] for r in res["turn_limit"]]) + "\n")
    if "replay" in parts:
        if args.timeline is None:
            ap.error("--only replay: --timeline: expected a closed-loop run's timeline.csv")
        try:
            t_log, cmd_log = read_timeline_commands(args.timeline)
        except ValueError as e:
            ap.error(str(e))  # exit code 2
        starts = [float(x) for x in args.replay_starts.split(",")]
        res["replay"] = {"timeline": str(args.timeline), "cases": []}
        for start in starts:
            for variant in REPLAY_VARIANTS:
                res["replay"]["cases"].append(replay_case(t_log, cmd_log, start, args.replay_end, variant, None,
                                                          args.seed + 60))
            for a in (float(x) for x in args.replay_accel_s.split(",") if x):
                res["replay"]["cases"].append(replay_case(t_log, cmd_log, start, args.replay_end, "as logged", a,
                                                          args.seed + 60))
            save_results(name, res)
        print(markdown_table(["from (s)", "to (s)", "commands", "lateral ramp (m/s²)", "falls (ground truth)",
                              "max tilt (rad)", "min trunk z (m)", "contacts"],
                             [[r["start_s"], r["end_s"], r["variant"], r["accel_s_mps2"], r["falls"],
                               r["max_tilt_rad"], r["min_trunk_z_m"], r["collisions"]]
                              for r in res["replay"]["cases"]]) + "\n")
    if parts & {"switch", "envelope", "fast"}:
        try:
            over = parse_settings(args.set)
            load_config(overrides={"locomotion": over})
        except (ValueError, ConfigError) as e:
            ap.error(f"--set: {e}")  # exit code 2
        res["locomotion_overrides"] = over
    if "switch" in parts:
        variants = [v.strip() for v in args.switch_variants.split(";") if v.strip()]
        if not set(variants) <= set(SWITCH_VARIANTS):
            ap.error(f"--switch-variants: expected some of {SWITCH_VARIANTS}, got {variants}")
        # The variants at the default ramp; the other ramps with the whole switch only.
        groups = [(None, v) for v in variants] + [(float(x), SWITCH_VARIANTS[0])
                                                  for x in args.switch_accel_s.split(",") if x]
        res["switch"] = []
        rows = []
        settings = [(args.set or "defaults", over)] + ([(args.peer, parse_settings(args.peer))] if args.peer else [])
        for (label, s_over), (a, variant) in itertools.product(settings, groups):
            for sign in (1.0, -1.0):
                sel = [switch_case(sign, 0.5 * k / args.switch_phases, a, args.seed + 70, variant, s_over,
                                   ahead_v_mps=args.switch_ahead_v) for k in range(args.switch_phases)]
                for r in sel:
                    r["settings"] = label
                res["switch"] += sel
                save_results(name, res)
                after = [r["max_tilt_after_rad"] for r in sel]
                rows.append([label, sel[0]["accel_s_mps2"], "left" if sign > 0 else "right", variant,
                             str(sel[0]["side_command"]), str(sel[0]["ahead_command"]),
                             max(r["max_tilt_before_rad"] for r in sel), min(after), float(np.median(after)),
                             max(after), sum(x > 0.3 for x in after), sum(r["falls"] for r in sel)])
        print(markdown_table(["settings", "lateral ramp (m/s²)", "side step", "switched", "side (v, s, ω)", "then (v, s, ω)",
                              "max tilt before (rad)", f"after: min over {args.switch_phases} phases",
                              "median", "max", "phases > 0.3 rad", "falls (ground truth)"], rows))
        print(f"locomotion settings tried: {over or 'the defaults'}\n")
    if "envelope" in parts:
        # Forward speed × sideways speed, each turning either way or not: where does the trot
        # hold a steady command?
        res["envelope"] = []
        for v in (0.5, 0.7, 0.9):
            for s_ in (-0.3, -0.2, -0.1, 0.1, 0.2, 0.3):
                for w in (-0.25, 0.0, 0.25):
                    res["envelope"].append(envelope_case((v, s_, w), args.seed + 80, over))
            save_results(name, res)
        rows = []
        for v in (0.5, 0.7, 0.9):
            for s_ in (-0.3, -0.2, -0.1, 0.1, 0.2, 0.3):
                cells = [next(r for r in res["envelope"] if r["command"] == [v, s_, w]) for w in (-0.25, 0.0, 0.25)]
                rows.append([v, s_] + [f"{r['max_tilt_steady_rad']:.3f}" + (" fell" if r["falls"] else "")
                                       for r in cells])
        print(markdown_table(["v (m/s)", "s (m/s)", "max tilt, ω = -0.25 (rad)", "ω = 0", "ω = +0.25"], rows))
        print(f"locomotion settings tried: {over or 'the defaults'}\n")
    if "fast" in parts:
        # The fast trot under --set: steady speed at 1.2 and 1.5 m/s, 100 N pushes at four gait phases.
        res["fast"] = {"tracking": [], "push": []}
        for i, v in enumerate((1.2, 1.5)):
            ctrl = make_locomotion(load_config(overrides={"locomotion": over}).locomotion)
            r, _ = tracking_case(f"v={v}", VelocityCommand(v, 0, 0), args.seed + 2, ctrl)
            res["fast"]["tracking"].append(r)
            for k in range(args.fast_phases):
                for d in (1, -1):
                    res["fast"]["push"].append(push_case(100.0, v, d, args.seed + 10, loco_overrides=over,
                                                         delay_s=0.1 * k))
            save_results(name, res)
        rows = []
        for r in res["fast"]["tracking"]:
            v = r["command"][0]
            sel = [p for p in res["fast"]["push"] if p["v_mps"] == v]
            rows.append([v, r["steady_error_pct"], r["fell"], f"{sum(p['survived'] for p in sel)}/{len(sel)}",
                         max(p["max_tilt_rad"] for p in sel if p["survived"]) if any(p["survived"] for p in sel)
                         else float("nan")])
        print(markdown_table(["v (m/s)", "steady error %", "fell", "100 N pushes survived (phases × sides)",
                              "max tilt of those (rad)"], rows))
        print(f"locomotion settings tried: {over or 'the defaults'}\n")
    if "endurance" in parts:
        res["endurance"] = endurance(args.endurance_s, args.seed + 40, name, args.endurance_v_max,
                                     args.endurance_v_min)
        e = res["endurance"]
        print(markdown_table(["world", "forward speeds (m/s)", "friction (floor × foot)", "simulated (s)", "commands",
                              "returns to centre", "s above 1.0 / 1.2 m/s", "falls (ground truth)", "fall events",
                              "wall contacts", "turn-limited commands", "min trunk z (m)", "max tilt (rad)",
                              "path (m)", "dead-reckoning drift at end (m)", "CPU (s)"],
                             [[e["world"], f"{e['v_range_mps'][0]:g} to {e['v_range_mps'][1]:g}",
                               f"{e['floor_friction']:.2g} × {e['foot_friction']:.2g}", e["simulated_s"],
                               e["commands"], e["returns_to_centre"],
                               f"{e['seconds_above_1_0_mps']:.0f} / {e['seconds_above_1_2_mps']:.0f}",
                               e["falls_ground_truth"],
                               e["controller_fall_events"], e["wall_collisions"], e["turn_limited_commands"],
                               e["min_trunk_z_m"], e["max_tilt_rad"], e["path_m"],
                               e["dead_reckoning_drift_final_m"], e["cpu_s"]]]))
        print(f"(1-min load average {e['load_average_1min']:.1f} on {os.cpu_count()} cores)")
    p = save_results(name, res)
    print(f"\nsaved {p}")


if __name__ == "__main__":
    main()
