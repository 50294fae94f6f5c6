"""(b) Our differential evolution in the C++ core, behind the MpcSolver interface.

Warm-started from the shifted last solution, reference inputs, held command and random members;
mutation (best/1, current-to-best/1, rand/1; dithered or jDE F, CR), crossover, selection, rollout
and eq. 16 cost run in C++. `polish_iterations > 0` adds bounded Gauss-Newton steps after the DE.
"""

from __future__ import annotations

import numpy as np

from msotq import _core
from msotq.control.cost import MpcProblem
from msotq.control.solvers import MpcSolution, reference_within_bounds, seed_members


def core_polish(problem: MpcProblem, u: np.ndarray, max_iterations: int) -> tuple[np.ndarray, float, int]:
    """The core's bounded Gauss-Newton polish alone, from u (clipped into the bounds):
    (u, cost, steps accepted). For tests against SLSQP."""
    out = _core.mpc_polish(problem.x0_xyyaw, problem.ref_states, problem.ref_inputs, problem.u_prev,
                           np.asarray(problem.weights, dtype=np.float64), problem.u_min, problem.u_max,
                           float(problem.dt_s), np.ascontiguousarray(u, dtype=np.float64).reshape(-1, 3),
                           int(max_iterations))
    return np.asarray(out["u"]), float(out["cost"]), int(out["steps"])


def core_mpc_cost(problem: MpcProblem, u: np.ndarray) -> float:
    """The eq. 16 cost computed by the core (for tests against the NumPy cost)."""
    return float(_core.mpc_cost(problem.x0_xyyaw, problem.ref_states, problem.ref_inputs, problem.u_prev,
                                np.asarray(problem.weights, dtype=np.float64), problem.u_min, problem.u_max,
                                float(problem.dt_s), np.ascontiguousarray(u, dtype=np.float64).reshape(-1, 3)))


class CoreDeSolver:
    name = "core_de"

    def __init__(self, population: int = 24, max_generations: int = 300, f_min: float = 0.5,
                 f_max: float = 0.8, crossover: float = 0.9, strategy: str = "currenttobest1bin",
                 rtol: float = 1e-6, atol: float = 1e-10, local_fraction: float = 0.75,
                 local_sigma: float = 0.05, seed: int = 1, self_adaptive: bool = False,
                 polish_iterations: int = 0) -> None:
        if strategy not in ("rand1bin", "currenttobest1bin", "best1bin"):
            raise ValueError(f"CoreDeSolver.strategy: expected rand1bin, currenttobest1bin or best1bin, got {strategy!r}")
        self.population = population
        self.max_generations = max_generations
        self.f_min, self.f_max = f_min, f_max
        self.crossover = crossover
        self.strategy = strategy
        self.rtol, self.atol = rtol, atol
        self.local_fraction, self.local_sigma = local_fraction, local_sigma
        self.self_adaptive = self_adaptive
        if polish_iterations < 0:
            raise ValueError(f"CoreDeSolver.polish_iterations: expected >= 0, got {polish_iterations}")
        self.polish_iterations = polish_iterations
        self.last_cost_before_polish: float | None = None
        self._seed = seed
        self._calls = 0

    def solve(self, problem: MpcProblem) -> MpcSolution:
        init = seed_members(problem).reshape(-1, 3 * problem.horizon)[: self.population]
        self._calls += 1  # a fresh but reproducible random stream per call
        out = _core.de_solve_mpc(problem.x0_xyyaw, problem.ref_states, problem.ref_inputs, problem.u_prev,
                                 np.asarray(problem.weights, dtype=np.float64), problem.u_min, problem.u_max,
                                 float(problem.dt_s), np.ascontiguousarray(init), int(self.population),
                                 int(self.max_generations), float(self.f_min), float(self.f_max),
                                 float(self.crossover), self.strategy, float(self.rtol), float(self.atol),
                                 float(self.local_fraction), float(self.local_sigma), int(self._seed * 1_000_003 + self._calls),
                                 bool(self.self_adaptive), int(self.polish_iterations))
        self.last_cost_before_polish = float(out["cost_before_polish"])
        u = np.asarray(out["u"]).reshape(-1, 3)
        return MpcSolution(u, float(out["cost"]), reference_within_bounds(problem), int(out["generations"]))
