"""Solvers of the MPC problem behind one interface: `solve(problem) -> MpcSolution`.

(a) `ScipyDeSolver`: SciPy's differential evolution, as in the paper, vectorised over the
population (`updating='deferred'`). (c) `SlsqpSolver`: SLSQP with the exact adjoint gradient,
the baseline. (b) Our C++ DE is in `msotq.control.de_solver`, the only one that imports the core.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.optimize import differential_evolution, minimize

from msotq.control.cost import MpcProblem, mpc_cost, mpc_cost_batch, mpc_cost_grad


@dataclass(frozen=True)
class MpcSolution:
    u: np.ndarray  # (N, 3) the input sequence; u[0] is applied
    cost: float
    feasible: bool  # False: the reference asks for inputs outside the bounds
    iterations: int  # generations (DE) or SQP iterations


class MpcSolver(Protocol):
    name: str

    def solve(self, problem: MpcProblem) -> MpcSolution: ...


def reference_within_bounds(problem: MpcProblem, tol: float = 1e-6) -> bool:
    """Can the bounded inputs follow the reference's own inputs?"""
    r = problem.ref_inputs
    return bool(np.all(r >= problem.u_min - tol) and np.all(r <= problem.u_max + tol))


def seed_members(problem: MpcProblem) -> np.ndarray:
    """Warm members, clipped into the bounds: the shifted previous solution (if given),
    the reference inputs and the last command held over the horizon. (M, N, 3)."""
    N = problem.horizon
    seeds = []
    if problem.u_warm is not None:
        seeds.append(problem.u_warm)
    seeds.append(problem.ref_inputs)
    seeds.append(np.broadcast_to(problem.u_prev, (N, 3)))
    return np.clip(np.stack(seeds), problem.u_min, problem.u_max)


def _bounds(problem: MpcProblem) -> list[tuple[float, float]]:
    return [(float(lo), float(hi)) for lo, hi in zip(np.tile(problem.u_min, problem.horizon),
                                                      np.tile(problem.u_max, problem.horizon))]


class SlsqpSolver:
    name = "slsqp"

    def __init__(self, ftol: float = 1e-10, max_iterations: int = 200) -> None:
        self.ftol = ftol
        self.max_iterations = max_iterations

    def solve(self, problem: MpcProblem) -> MpcSolution:
        seeds = seed_members(problem)
        x_start = seeds[0].ravel()

        def fun(z: np.ndarray) -> tuple[float, np.ndarray]:
            c, g = mpc_cost_grad(problem, z)
            return c, g.ravel()

        res = minimize(fun, x_start, jac=True, method="SLSQP", bounds=_bounds(problem),
                       options={"ftol": self.ftol, "maxiter": self.max_iterations})
        u = np.clip(res.x.reshape(-1, 3), problem.u_min, problem.u_max)
        return MpcSolution(u, mpc_cost(problem, u), reference_within_bounds(problem), int(res.nit))


class ScipyDeSolver:
    """SciPy DE. The seeds go in as initial members; the rest is uniform random."""

    name = "scipy_de"

    def __init__(self, popsize: int = 5, maxiter: int = 20, polish: bool = False,
                 tol: float = 1e-6, seed: int = 1, strategy: str = "best1bin") -> None:
        self.popsize = popsize
        self.maxiter = maxiter
        self.polish = polish
        self.tol = tol
        self.seed = seed
        self.strategy = strategy
        self._rng = np.random.default_rng(seed)

    def solve(self, problem: MpcProblem) -> MpcSolution:
        N = problem.horizon
        dim = 3 * N
        n_pop = max(5, self.popsize * dim)
        seeds = seed_members(problem).reshape(-1, dim)
        rand = self._rng.uniform(np.tile(problem.u_min, N), np.tile(problem.u_max, N),
                                 size=(n_pop - seeds.shape[0], dim))
        init = np.vstack([seeds, rand])

        def fun(z: np.ndarray) -> np.ndarray:
            # vectorized=True hands the population as (dim, S); return (S,)
            z = np.asarray(z)
            if z.ndim == 1:
                return mpc_cost_batch(problem, z.reshape(1, N, 3))[0]
            return mpc_cost_batch(problem, z.T.reshape(-1, N, 3))

        res = differential_evolution(fun, _bounds(problem), strategy=self.strategy, maxiter=self.maxiter,
                                     popsize=self.popsize, tol=self.tol, init=init, polish=self.polish,
                                     vectorized=True, updating="deferred", seed=int(self._rng.integers(2**31)))
        u = np.clip(res.x.reshape(-1, 3), problem.u_min, problem.u_max)
        return MpcSolution(u, mpc_cost(problem, u), reference_within_bounds(problem), int(res.nit))
