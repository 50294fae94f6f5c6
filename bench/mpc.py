"""MPC solver benchmark: our C++ DE vs SciPy DE vs SLSQP on 1000 recorded planner states.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.mpc             # record if missing, then solve
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.mpc --record    # re-record the states

The states (bench/data/mpc_states.npz) come from a kinematic closed loop, since no full
closed loop exists yet: a synthetic 20 m arena with blocks is mapped into the OctoMap by
ray insertion; a target drives a circle at 0.6 m/s; each 0.1 s the planner (peacock
library, S = M ∘ D) plans from the robot's pose, our DE MPC computes the command, and
the robot's (x, y, yaw) is integrated with the omnidirectional model plus velocity noise.
Each recorded state is the MPC problem of that cycle (x0, reference states and inputs
over the horizon, the last command).

Each solver then solves every state in order, warm-started from its own shifted previous
solution (as in the loop). Costs are compared per state against SLSQP's on the same state.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench._common import markdown_table, save_results
from msotq.config.planning import PlanningConfig
from msotq.control.cost import MpcProblem
from msotq.control.model import rollout
from msotq.control.mpc import VelocityMpc, build_problem, make_solver, shift_solution
from msotq.control.solvers import ScipyDeSolver, SlsqpSolver
from msotq.planning.occupancy import OccupancyMap
from msotq.planning.planner import Planner, PlannerMode
from msotq.planning.synthetic import arena, map_world
from msotq.types import PoseEstimate, TargetState, TrackStatus, VelocityCommand

STATES = Path(__file__).resolve().parent / "data" / "mpc_states.npz"


def record_states(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    cfg = PlanningConfig()
    rng = np.random.default_rng(seed)
    world = arena(20.0, blocks=14, seed=seed)
    occ = OccupancyMap.from_config(cfg.occupancy)
    origins = np.array([[x, y, 0.35] for x in (-6.0, 0.0, 6.0) for y in (-6.0, 0.0, 6.0)])
    map_world(occ, world, origins)
    planner = Planner.from_config(cfg, occ)
    mpc = VelocityMpc.from_config(cfg.mpc)
    x = np.array([0.0, -2.0, 0.0])
    u_prev = np.zeros(3)
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("x0", "ref_states", "ref_inputs", "u_prev", "mode")}
    dt = cfg.mpc.dt_s
    for k in range(n):
        t = k * dt
        ang = 0.6 / 4.0 * t  # 0.6 m/s on a 4 m circle
        tgt = np.array([4.0 * np.sin(ang), -4.0 * np.cos(ang) + 2.0, 0.0])
        T = np.eye(4)
        T[:2, :2] = [[np.cos(x[2]), -np.sin(x[2])], [np.sin(x[2]), np.cos(x[2])]]
        T[:2, 3] = x[:2]
        target = TargetState(t, TrackStatus.VISIBLE, tgt, np.zeros(3), np.eye(6), t, tgt)
        plan = planner.plan(PoseEstimate(t, T), target, VelocityCommand(*u_prev))
        problem = build_problem(plan.reference, x, u_prev, cfg.mpc, t)
        cmd = mpc.solve(plan.reference, x, u_prev, t)
        for key, val in (("x0", x), ("ref_states", problem.ref_states), ("ref_inputs", problem.ref_inputs),
                         ("u_prev", u_prev), ("mode", np.array(list(PlannerMode).index(plan.mode)))):
            out[key].append(np.array(val, dtype=np.float64))
        u_prev = np.array([cmd.v_mps, cmd.s_mps, cmd.omega_radps])
        u_noisy = u_prev + rng.normal(0.0, [0.03, 0.02, 0.05])
        x = rollout(x, u_noisy[None], dt)[0]
    return {k: np.stack(v) for k, v in out.items()}


def problems(states: dict[str, np.ndarray], cfg: PlanningConfig) -> list[MpcProblem]:
    m = cfg.mpc
    bounds = np.array([m.v_bounds_mps, m.s_bounds_mps, m.omega_bounds_radps])
    return [MpcProblem(states["x0"][i], states["ref_states"][i], states["ref_inputs"][i], states["u_prev"][i],
                       bounds[:, 0], bounds[:, 1], m.dt_s, (m.w_position, m.w_yaw, m.w_input, m.w_smooth))
            for i in range(states["x0"].shape[0])]


def run_solver(solver: Any, probs: list[MpcProblem]) -> dict[str, np.ndarray]:
    wall, cpu, cost, iters = [], [], [], []
    prev = None
    for p in probs:
        q = MpcProblem(p.x0_xyyaw, p.ref_states, p.ref_inputs, p.u_prev, p.u_min, p.u_max, p.dt_s, p.weights,
                       shift_solution(prev) if prev is not None else None)
        c0, t0 = time.thread_time(), time.perf_counter()
        sol = solver.solve(q)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        cost.append(sol.cost)
        iters.append(sol.iterations)
        prev = sol.u
    return {"wall_s": np.array(wall), "cpu_s": np.array(cpu), "cost": np.array(cost), "iterations": np.array(iters)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--record", action="store_true")
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--scipy-subset", type=int, default=40, help="states for the costly SciPy DE settings")
    args = ap.parse_args()
    cfg = PlanningConfig()
    if args.record or not STATES.exists():
        STATES.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(STATES, **record_states(args.n))
    states = dict(np.load(STATES))
    probs = problems(states, cfg)
    m = cfg.mpc
    core = make_solver(m)
    pure = {"de_polish_iterations": 0}
    de_settings = (f"pop {m.de_population}, {m.de_strategy}, {'jDE F/CR' if m.de_self_adaptive else 'dithered F'} "
                   f"(F {m.de_f_min}–{m.de_f_max}), {m.de_local_fraction:.0%} of members near the warm start "
                   f"(σ {m.de_local_sigma} × range)")
    runs: list[tuple[str, str, Any, int]] = [
        ("slsqp", "exact adjoint gradient, ftol 1e-10", SlsqpSolver(), len(probs)),
        ("core_de", f"default: {de_settings}, ≤{m.de_max_generations} gen, then ≤{m.de_polish_iterations} "
                    "Gauss-Newton polish steps", core, len(probs)),
        ("core_de", "pure DE (no polish): as above, ≤100 gen",
         make_solver(m.model_copy(update={**pure, "de_max_generations": 100})), len(probs)),
        ("core_de", "pure DE (no polish): dithered F 0.6–0.9, CR 0.9, ≤120 gen",
         make_solver(m.model_copy(update={**pure, "de_max_generations": 120, "de_self_adaptive": False,
                                          "de_f_min": 0.6, "de_f_max": 0.9})), len(probs)),
        ("core polish", "no DE: ≤20 Gauss-Newton steps from the warm start alone",
         make_solver(m.model_copy(update={"de_max_generations": 0, "de_polish_iterations": 20})), len(probs)),
        ("scipy_de", "popsize 5, maxiter 20, no polish (MPC budget)", ScipyDeSolver(5, 20, False), len(probs)),
        ("scipy_de", "popsize 15, maxiter 200, no polish", ScipyDeSolver(15, 200, False), args.scipy_subset),
        ("scipy_de", "popsize 15, maxiter 1000, no polish", ScipyDeSolver(15, 1000, False), args.scipy_subset // 2),
        ("scipy_de", "popsize 5, maxiter 20, polish (L-BFGS-B)", ScipyDeSolver(5, 20, True), args.scipy_subset),
    ]
    results = []
    ref_cost = None
    for name, settings, solver, n in runs:
        r = run_solver(solver, probs[:n])
        if ref_cost is None:
            ref_cost = r["cost"]
        ratio = r["cost"] / np.maximum(ref_cost[:n], 1e-12)
        results.append({
            "solver": name, "settings": settings, "n_states": n,
            "median_ms": 1e3 * float(np.median(r["wall_s"])), "p95_ms": 1e3 * float(np.percentile(r["wall_s"], 95)),
            "median_cpu_ms": 1e3 * float(np.median(r["cpu_s"])),
            "mean_cost": float(np.mean(r["cost"])),
            "cost_ratio_total": float(np.sum(r["cost"]) / np.sum(ref_cost[:n])),
            "cost_ratio_median": float(np.median(ratio)), "cost_ratio_p95": float(np.percentile(ratio, 95)),
            "within_1pct": float(np.mean(ratio <= 1.01)),
            "median_iterations": float(np.median(r["iterations"])),
        })
        print(f"{name:9s} {settings:60s} {results[-1]['median_ms']:8.2f} ms  ratio {results[-1]['cost_ratio_total']:.4f}",
              flush=True)
    headers = ["solver", "settings", "states", "median ms", "p95 ms", "median CPU ms", "mean cost",
               "Σcost / Σcost SLSQP", "median ratio", "p95 ratio", "≤ 1.01× SLSQP"]
    rows = [[r["solver"], r["settings"], r["n_states"], r["median_ms"], r["p95_ms"], r["median_cpu_ms"],
             r["mean_cost"], r["cost_ratio_total"], r["cost_ratio_median"], r["cost_ratio_p95"],
             f"{100 * r['within_1pct']:.1f} %"] for r in results]
    print(markdown_table(headers, rows))
    modes = np.bincount(states["mode"].astype(int), minlength=4)
    extra = {"states_file": str(STATES.relative_to(Path.cwd()) if STATES.is_relative_to(Path.cwd()) else STATES),
             "planner_modes_track_recover_search_stop": modes.tolist(), "load_average": os.getloadavg(),
             "horizon": m.horizon, "dt_s": m.dt_s}
    print(f"\nload average during the run: {os.getloadavg()}  (2 cores shared)")
    save_results("mpc", {"solvers": results, **extra})


if __name__ == "__main__":
    main()
