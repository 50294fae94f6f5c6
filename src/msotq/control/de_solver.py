"""(b) Our differential evolution in the C++ core, behind the MpcSolver interface.

The population is warm-started from the shifted previous solution, the reference inputs
and the held last command, plus random members (most drawn around the first seed, the
rest uniform in the bounds); mutation (current-to-best/1 or
rand/1 with dithered F), binomial crossover and greedy selection run in C++ together with
the rollout and the eq. 16 cost. This is the only module that imports `msotq._core` for
the MPC.
"""

from __future__ import annotations

import numpy as np

from msotq import _core
from msotq.control.cost import MpcProblem
from msotq.control.solvers import MpcSolution, reference_within_bounds, seed_members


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
                 local_sigma: float = 0.05, seed: int = 1) -> None:
        if strategy not in ("rand1bin", "currenttobest1bin", "best1bin"):
            raise ValueError(f"CoreDeSolver.strategy: expected rand1bin, currenttobest1bin or best1bin, got {strategy!r}")
        self.population = population
        self.max_generations = max_generations
        self.f_min, self.f_max = f_min, f_max
        self.crossover = crossover
        self.strategy = strategy
        self.rtol, self.atol = rtol, atol
        self.local_fraction, self.local_sigma = local_fraction, local_sigma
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
                                 float(self.local_fraction), float(self.local_sigma), int(self._seed * 1_000_003 + self._calls))
        u = np.asarray(out["u"]).reshape(-1, 3)
        return MpcSolution(u, float(out["cost"]), reference_within_bounds(problem), int(out["generations"]))
