"""What the per-tick safety checks cost: `GroundTruthMonitor.tick` on a trotting A1 in the default
world, with clearances at several rates and ranges, beside the physics step it follows.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.safety_monitor [--duration-s 20] [--seeds 1,2]

The A1 trots a fixed circle that runs into blocks, with no stack (the monitor reads ground truth
only). Every monitor sees the same ticks and keeps its own thread CPU (`SafetyTally.cpu_s`).
Writes bench/results/safety_monitor.json and prints a table.
"""

from __future__ import annotations

import argparse

from bench._common import markdown_table, save_results
from msotq.config import load_config
from msotq.locomotion.factory import make_locomotion
from msotq.locomotion.walking import WalkingMotion
from msotq.mission.ground_truth import GroundTruthMonitor
from msotq.sim.simulation import Simulation
from msotq.types import VelocityCommand

# (rate Hz, range m): the default, per tick, and a 3 m range that puts several bodies in reach, as in clutter.
VARIANTS = ((50.0, 1.0), (500.0, 1.0), (50.0, 3.0), (500.0, 3.0))
COMMAND = VelocityCommand(0.5, 0.0, 0.25)  # a circle of 2 m radius


def run(seed: int, duration_s: float) -> list[dict]:
    cfg = load_config()
    loco = make_locomotion(cfg.locomotion, startup_settle_s=cfg.mission.startup_s)
    motion = WalkingMotion(loco)
    sim = Simulation(cfg, seed, horizon_s=duration_s + 5.0, base_motion=motion, sensors=frozenset({"imu"}))
    try:
        monitors = [GroundTruthMonitor(sim, None, 8.0, cfg.mission.model_copy(
            update={"clearance_rate_hz": hz, "clearance_range_m": range_m})) for hz, range_m in VARIANTS]
        events: list[dict] = []
        for _ in range(int(round(duration_s * cfg.sim.physics_rate_hz))):
            if sim.t_s >= cfg.mission.startup_s:
                loco.set_command(COMMAND)
            s = sim.step()
            k = s.tick % len(monitors)  # a rotating order: none always runs first, on a cold cache
            for m in monitors[k:] + monitors[:k]:
                m.tick(s, "follow", events)
        sim_t = sim.t_s
        physics = (sim.timing_cpu_s["physics"] + sim.timing_cpu_s["motion"]) / sim_t
        rows = []
        for m in monitors:
            r = m.tally.report(sum(e.kind == "fall" for e in loco.events), duration_s=sim_t)
            rows.append({"seed": seed, "simulated_s": sim_t, "clearance_rate_hz": r["clearance_rate_hz"],
                         "clearance_range_m": r["clearance_range_m"],
                         "monitor_cpu_s_per_sim_s": r["monitor_cpu_s_per_sim_s"],
                         "physics_and_motion_cpu_s_per_sim_s": physics,
                         "min_clearance_static_m": r["min_clearance_static_m"], "collisions": r["collisions"],
                         "falls": r["falls"], "controller_falls": r["controller_falls"]})
        return rows
    finally:
        sim.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--seeds", default="1,2")
    args = ap.parse_args()
    rows = [r for seed in (int(x) for x in args.seeds.split(",")) for r in run(seed, args.duration_s)]
    save_results("safety_monitor", rows)
    print(markdown_table(["seed", "simulated [s]", "clearance rate [Hz]", "range [m]", "monitor CPU [s/s]", "physics + motion CPU [s/s]",
                          "least static clearance [m]", "collisions", "falls"],
                         [[r["seed"], r["simulated_s"], r["clearance_rate_hz"], r["clearance_range_m"],
                           r["monitor_cpu_s_per_sim_s"],
                           r["physics_and_motion_cpu_s_per_sim_s"], r["min_clearance_static_m"], r["collisions"],
                           r["falls"]] for r in rows]))


if __name__ == "__main__":
    main()
