"""Our C++ differential evolution against references: the NumPy cost, brute force, SLSQP."""

import itertools

import numpy as np
import pytest

from msotq import _core
from msotq.control.cost import MpcProblem, mpc_cost, mpc_cost_batch
from msotq.config.planning import MpcConfig
from msotq.control.de_solver import CoreDeSolver, core_mpc_cost, core_polish
from msotq.control.mpc import make_solver
from msotq.control.model import rollout
from msotq.control.solvers import SlsqpSolver

U_MIN = np.array([-0.5, -0.3, -1.5])
U_MAX = np.array([1.0, 0.3, 1.5])


def random_problem(rng: np.random.Generator, horizon: int) -> MpcProblem:
    """A reference driven by a random walk of inputs plus pose noise (not exactly trackable)."""
    u_ref = np.cumsum(rng.normal(0, 0.08, (horizon, 3)), axis=0) + rng.uniform([0, -0.1, -0.5], [0.8, 0.1, 0.5])
    x0 = rng.uniform([-5, -5, -np.pi], [5, 5, np.pi])
    ref = rollout(x0, u_ref, 0.1) + rng.normal(0, 0.03, (horizon, 3))
    return MpcProblem(x0, ref, u_ref, rng.uniform(U_MIN, U_MAX) * 0.5, U_MIN, U_MAX)


def test_core_cost_equals_numpy_cost() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = random_problem(rng, int(rng.integers(1, 15)))
        u = rng.uniform(U_MIN, U_MAX, (p.horizon, 3))
        # The core's Taylor sincos and NumPy's libm agree to ~1e-13 per step.
        assert core_mpc_cost(p, u) == pytest.approx(mpc_cost(p, u), rel=1e-10, abs=1e-12)


def test_core_cost_wraps_yaw_error() -> None:
    """A yaw reference a full turn away costs nothing extra."""
    rng = np.random.default_rng(1)
    p = random_problem(rng, 5)
    shifted = MpcProblem(p.x0_xyyaw, p.ref_states + [0, 0, 2 * np.pi], p.ref_inputs, p.u_prev, U_MIN, U_MAX)
    u = rng.uniform(U_MIN, U_MAX, (5, 3))
    assert core_mpc_cost(shifted, u) == pytest.approx(core_mpc_cost(p, u), rel=1e-9)


def test_de_matches_brute_force_on_one_step() -> None:
    """Horizon 1: three inputs, so a 41^3 grid is a reference. DE must reach the grid's
    minimum (the grid is coarse, so DE may be below it, never clearly above)."""
    rng = np.random.default_rng(2)
    for _ in range(5):
        p = random_problem(rng, 1)
        axes = [np.linspace(lo, hi, 41) for lo, hi in zip(U_MIN, U_MAX)]
        grid = np.array(list(itertools.product(*axes)))
        best_grid = float(mpc_cost_batch(p, grid[:, None, :]).min())
        sol = CoreDeSolver(population=12, max_generations=200, rtol=1e-12).solve(p)
        assert sol.cost <= best_grid + 1e-9
        assert np.all(sol.u >= U_MIN) and np.all(sol.u <= U_MAX)


def test_de_reaches_slsqp_cost_on_horizon_10() -> None:
    """With a generous budget the DE finds SLSQP's optimum to within 1 % (median of 6)."""
    rng = np.random.default_rng(3)
    ratios = []
    for _ in range(6):
        p = random_problem(rng, 10)
        ref = SlsqpSolver().solve(p).cost
        de = CoreDeSolver(population=32, max_generations=600, rtol=1e-12).solve(p).cost
        ratios.append(de / ref)
    assert np.median(ratios) <= 1.01


def test_self_adaptive_de_matches_brute_force_on_one_step() -> None:
    """jDE (per-member F and CR), no polish, against the 41^3 grid as above."""
    rng = np.random.default_rng(12)
    axes = [np.linspace(lo, hi, 41) for lo, hi in zip(U_MIN, U_MAX)]
    grid = np.array(list(itertools.product(*axes)))
    for _ in range(5):
        p = random_problem(rng, 1)
        best_grid = float(mpc_cost_batch(p, grid[:, None, :]).min())
        sol = CoreDeSolver(population=12, max_generations=200, rtol=1e-12, f_min=0.3, f_max=0.9,
                           self_adaptive=True).solve(p)
        assert sol.cost <= best_grid + 1e-9


def test_polish_reaches_slsqp_cost_and_never_increases_it() -> None:
    """The Gauss-Newton polish alone, from the reference inputs, reaches SLSQP's optimum
    (to 1e-6 relative: both stop on their own tolerances) and keeps to the bounds; from
    SLSQP's own optimum it changes the cost by no more than rounding."""
    rng = np.random.default_rng(13)
    for _ in range(8):
        p = random_problem(rng, 10)
        ref = SlsqpSolver().solve(p)
        u, cost, _ = core_polish(p, p.ref_inputs, 30)
        assert cost <= ref.cost * (1 + 1e-6) + 1e-12
        assert cost == pytest.approx(mpc_cost(p, u), rel=1e-10, abs=1e-14)
        assert np.all(u >= U_MIN) and np.all(u <= U_MAX)
        _, again, _ = core_polish(p, ref.u, 30)
        assert again <= ref.cost + 1e-12


def test_polish_holds_active_bounds() -> None:
    """A reference twice as fast as v_max: the optimum has v on its bound all along, and
    the polish must find it there (SLSQP agrees)."""
    x0 = np.zeros(3)
    u_ref = np.tile([2.0, 0.0, 0.0], (10, 1))
    p = MpcProblem(x0, rollout(x0, u_ref, 0.1), u_ref, np.array([1.0, 0, 0]), U_MIN, U_MAX)
    u, cost, _ = core_polish(p, np.zeros((10, 3)), 30)
    np.testing.assert_allclose(u[:, 0], U_MAX[0], atol=1e-9)
    assert cost <= SlsqpSolver().solve(p).cost * (1 + 1e-6)


def test_default_solver_within_one_percent_of_slsqp() -> None:
    """The configured solver (jDE, 40 generations, then the polish) on random horizon-10
    problems: each within 1 % of SLSQP, and the polish never worsens the DE's own best."""
    rng = np.random.default_rng(14)
    solver = make_solver(MpcConfig())
    for _ in range(8):
        p = random_problem(rng, 10)
        sol = solver.solve(p)
        assert sol.cost <= 1.01 * SlsqpSolver().solve(p).cost + 1e-12
        assert sol.cost <= solver.last_cost_before_polish + 1e-15


def test_de_keeps_a_good_warm_start() -> None:
    """Selection is greedy: a seed at the optimum is never lost."""
    rng = np.random.default_rng(4)
    p = random_problem(rng, 10)
    opt = SlsqpSolver().solve(p)
    warm = MpcProblem(p.x0_xyyaw, p.ref_states, p.ref_inputs, p.u_prev, U_MIN, U_MAX, u_warm=opt.u)
    sol = CoreDeSolver(population=16, max_generations=5).solve(warm)
    assert sol.cost <= opt.cost + 1e-12


def test_de_is_reproducible_for_a_seed() -> None:
    p = random_problem(np.random.default_rng(5), 10)
    a = CoreDeSolver(seed=7).solve(p)
    b = CoreDeSolver(seed=7).solve(p)
    np.testing.assert_array_equal(a.u, b.u)


def _args(**over):
    a = dict(x0=np.zeros(3), ref_states=np.zeros((4, 3)), ref_inputs=np.zeros((4, 3)), u_prev=np.zeros(3),
             weights=np.array([1.0, 1.0, 0.5, 2.0]), u_min=U_MIN, u_max=U_MAX, dt_s=0.1, init=np.zeros((1, 12)),
             population=8, max_generations=5, f_min=0.5, f_max=0.8, crossover=0.9, strategy="best1bin",
             rtol=1e-6, atol=1e-10, local_fraction=0.5, local_sigma=0.05, seed=1)
    a.update(over)
    return a


@pytest.mark.parametrize("over", [
    dict(x0=np.array([np.nan, 0, 0])),
    dict(ref_states=np.zeros((4, 2))),
    dict(ref_inputs=np.zeros((3, 3))),
    dict(u_min=np.array([1.0, 0, 0]), u_max=np.array([0.0, 0, 0])),
    dict(weights=np.array([1.0, -1.0, 0.5, 2.0])),
    dict(dt_s=0.0),
    dict(population=3),
    dict(strategy="best2exp"),
    dict(crossover=1.5),
    dict(init=np.zeros((1, 11))),
    dict(init=np.full((1, 12), np.inf)),
    dict(init=np.zeros((9, 12))),
    dict(local_fraction=2.0),
    dict(polish_iterations=-1),
])
def test_bad_input_raises_value_error(over) -> None:
    with pytest.raises(ValueError):
        _core.de_solve_mpc(**_args(**over))


def test_good_input_runs() -> None:
    out = _core.de_solve_mpc(**_args())
    assert out["u"].shape == (4, 3) and np.isfinite(out["cost"])
    out = _core.de_solve_mpc(**_args(self_adaptive=True, polish_iterations=3))
    assert out["cost"] <= out["cost_before_polish"]


@pytest.mark.parametrize("u, iters", [(np.zeros((3, 3)), 5), (np.full((4, 3), np.nan), 5), (np.zeros((4, 3)), -1)])
def test_polish_bad_input_raises_value_error(u, iters) -> None:
    a = _args()
    for k in ("init", "population", "max_generations", "f_min", "f_max", "crossover", "strategy", "rtol", "atol",
              "local_fraction", "local_sigma", "seed"):
        a.pop(k)
    with pytest.raises(ValueError):
        _core.mpc_polish(**a, u=u, max_iterations=iters)
