"""The velocity MPC (paper eqs. 14–17): track the planner's reference with bounded (v, s, ω).

`VelocityMpc.solve` samples the reference over the horizon, derives reference inputs, solves and
returns the first input as a `VelocityCommand`; the shifted solution warm-starts the next solve.
A reference the bounded inputs cannot follow gives the best bounded command, `feasible=False`.
"""

from __future__ import annotations

import numpy as np

from msotq.config.planning import MpcConfig
from msotq.control.cost import MpcProblem
from msotq.control.de_solver import CoreDeSolver
from msotq.control.model import body_velocities, rollout
from msotq.control.solvers import MpcSolution, MpcSolver, ScipyDeSolver, SlsqpSolver
from msotq.errors import InputError
from msotq.types import ReferenceTrajectory, VelocityCommand


def sample_reference(reference: ReferenceTrajectory, t0_s: float, horizon: int, dt_s: float) -> np.ndarray:
    """Reference poses at t0, t0 + dt, …, t0 + N dt: (N + 1, 3), held at the last pose past the end."""
    t = t0_s + dt_s * np.arange(horizon + 1)
    ts, poses = reference.stamp_s, reference.poses_xyyaw
    if ts.shape[0] == 1:
        return np.repeat(poses, horizon + 1, axis=0)
    yaw = np.unwrap(poses[:, 2])
    return np.stack([np.interp(t, ts, poses[:, 0]), np.interp(t, ts, poses[:, 1]), np.interp(t, ts, yaw)], axis=1)


def build_problem(reference: ReferenceTrajectory, state_xyyaw: np.ndarray, u_prev: np.ndarray,
                  cfg: MpcConfig, t0_s: float | None = None, u_warm: np.ndarray | None = None) -> MpcProblem:
    """The MPC problem for one cycle. Reference inputs come from the reference poses themselves."""
    t0 = float(reference.stamp_s[0]) if t0_s is None else float(t0_s)
    ref = sample_reference(reference, t0, cfg.horizon, cfg.dt_s)
    # Express the reference yaw next to the current yaw, so the error never wraps mid-horizon.
    ref[:, 2] += np.round((state_xyyaw[2] - ref[0, 2]) / (2 * np.pi)) * 2 * np.pi
    bounds = np.array([cfg.v_bounds_mps, cfg.s_bounds_mps, cfg.omega_bounds_radps])
    return MpcProblem(
        x0_xyyaw=np.asarray(state_xyyaw, dtype=np.float64),
        ref_states=ref[1:],
        ref_inputs=body_velocities(ref, cfg.dt_s),
        u_prev=np.asarray(u_prev, dtype=np.float64),
        u_min=bounds[:, 0],
        u_max=bounds[:, 1],
        dt_s=cfg.dt_s,
        weights=(cfg.w_position, cfg.w_yaw, cfg.w_input, cfg.w_smooth),
        u_warm=u_warm,
    )


def make_solver(cfg: MpcConfig) -> MpcSolver:
    if cfg.solver == "slsqp":
        return SlsqpSolver()
    if cfg.solver == "scipy_de":
        return ScipyDeSolver(popsize=cfg.scipy_de_popsize, maxiter=cfg.scipy_de_maxiter, polish=cfg.scipy_de_polish)
    return CoreDeSolver(population=cfg.de_population, max_generations=cfg.de_max_generations, f_min=cfg.de_f_min,
                        f_max=cfg.de_f_max, crossover=cfg.de_crossover, strategy=cfg.de_strategy,
                        rtol=cfg.de_rtol, local_fraction=cfg.de_local_fraction,
                        local_sigma=cfg.de_local_sigma, seed=cfg.de_seed, self_adaptive=cfg.de_self_adaptive,
                        polish_iterations=cfg.de_polish_iterations)


def shift_solution(u: np.ndarray) -> np.ndarray:
    """Receding horizon: drop the applied input, repeat the last one."""
    return np.vstack([u[1:], u[-1:]])


class VelocityMpc:
    def __init__(self, cfg: MpcConfig, solver: MpcSolver) -> None:
        self.cfg = cfg
        self.solver = solver
        self._previous: np.ndarray | None = None
        self.last_solution: MpcSolution | None = None

    @classmethod
    def from_config(cls, cfg: MpcConfig, solver: MpcSolver | None = None) -> "VelocityMpc":
        return cls(cfg, solver if solver is not None else make_solver(cfg))

    def reset(self) -> None:
        self._previous = None

    def solve(self, reference: ReferenceTrajectory, state_xyyaw: np.ndarray, previous_u: np.ndarray,
              stamp_s: float | None = None) -> VelocityCommand:
        """One MPC cycle. `previous_u` is the command applied last (3,); `stamp_s` the time of
        `state_xyyaw` (default: the reference's first stamp)."""
        state = np.asarray(state_xyyaw, dtype=np.float64)
        u_prev = np.asarray(previous_u, dtype=np.float64)
        if state.shape != (3,) or not np.all(np.isfinite(state)):
            raise InputError(f"VelocityMpc.solve: field 'state_xyyaw': expected finite (3,), got {state}")
        if u_prev.shape != (3,) or not np.all(np.isfinite(u_prev)):
            raise InputError(f"VelocityMpc.solve: field 'previous_u': expected finite (3,), got {u_prev}")
        if not np.all(np.isfinite(reference.poses_xyyaw)) or not np.all(np.isfinite(reference.stamp_s)):
            raise InputError("VelocityMpc.solve: field 'reference': expected finite poses and stamps")
        warm = shift_solution(self._previous) if self._previous is not None else None
        problem = build_problem(reference, state, u_prev, self.cfg, stamp_s, warm)
        sol = self.solver.solve(problem)
        u = np.clip(sol.u, problem.u_min, problem.u_max)
        err = np.linalg.norm(rollout(state, u, problem.dt_s)[:, :2] - problem.ref_states[:, :2], axis=1)
        feasible = bool(sol.feasible and float(np.mean(err)) <= self.cfg.infeasible_error_m)
        self._previous = u
        self.last_solution = MpcSolution(u, sol.cost, feasible, sol.iterations)
        stamp = float(reference.stamp_s[0]) if stamp_s is None else float(stamp_s)
        return VelocityCommand(float(u[0, 0]), float(u[0, 1]), float(u[0, 2]), stamp, feasible=feasible)
