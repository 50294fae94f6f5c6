"""The velocity MPC: model, cost gradient, the three solvers, bounds and infeasible references."""

import numpy as np
import pytest

from msotq.config.planning import MpcConfig
from msotq.control.cost import MpcProblem, mpc_cost, mpc_cost_grad
from msotq.control.mpc import VelocityMpc, build_problem
from msotq.control.model import body_velocities, rollout
from msotq.control.solvers import ScipyDeSolver, SlsqpSolver
from msotq.errors import InputError
from msotq.types import ReferenceTrajectory

CFG = MpcConfig()
U_MIN = np.array([-0.5, -0.3, -1.5])
U_MAX = np.array([1.0, 0.3, 1.5])


def test_lateral_velocity_moves_in_both_position_equations() -> None:
    """The omnidirectional model (eq. 14) keeps s: sideways is +y at yaw 0, −x at yaw π/2."""
    u = np.array([[0.0, 0.2, 0.0]])
    np.testing.assert_allclose(rollout(np.zeros(3), u, 1.0)[0], [0.0, 0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(rollout(np.array([0, 0, np.pi / 2]), u, 1.0)[0], [-0.2, 0.0, np.pi / 2], atol=1e-12)


def test_body_velocities_invert_the_model() -> None:
    rng = np.random.default_rng(0)
    u = rng.uniform(U_MIN, U_MAX, (10, 3))
    x0 = np.array([1.0, -2.0, 0.7])
    poses = np.vstack([x0, rollout(x0, u, 0.1)])
    np.testing.assert_allclose(body_velocities(poses, 0.1), u, atol=1e-9)


def test_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    x0 = np.array([0.3, 0.1, 2.9])  # near ±π so the wrapped yaw error is exercised
    ref = rollout(x0, rng.uniform(U_MIN, U_MAX, (10, 3)), 0.1)
    p = MpcProblem(x0, ref, rng.uniform(U_MIN, U_MAX, (10, 3)), np.array([0.2, 0.0, 0.1]), U_MIN, U_MAX)
    u = rng.uniform(U_MIN, U_MAX, (10, 3))
    c, g = mpc_cost_grad(p, u)
    assert c == pytest.approx(mpc_cost(p, u), rel=1e-12)
    eps = 1e-6
    fd = np.zeros(30)
    for i in range(30):
        d = np.zeros(30)
        d[i] = eps
        fd[i] = (mpc_cost(p, u.ravel() + d) - mpc_cost(p, u.ravel() - d)) / (2 * eps)
    np.testing.assert_allclose(g.ravel(), fd, atol=1e-6)


def straight_reference(speed_mps: float, n: int = 36, yaw: float = 0.0) -> ReferenceTrajectory:
    t = 0.1 * np.arange(n)
    poses = np.column_stack([speed_mps * t * np.cos(yaw), speed_mps * t * np.sin(yaw), np.full(n, yaw)])
    return ReferenceTrajectory(t, poses)


@pytest.mark.parametrize("solver", ["core_de", "slsqp", "scipy_de"])
def test_each_solver_follows_a_feasible_reference(solver: str) -> None:
    """From moving at 0.5 m/s on a 0.5 m/s reference the command stays near 0.5 m/s
    (within 0.05: the DE budgets stop short of the exact optimum) and is feasible."""
    mpc = VelocityMpc.from_config(CFG.model_copy(update={"solver": solver}))
    cmd = mpc.solve(straight_reference(0.5), np.zeros(3), np.array([0.5, 0.0, 0.0]))
    assert cmd.feasible
    assert cmd.v_mps == pytest.approx(0.5, abs=0.05)
    assert abs(cmd.s_mps) < 0.05 and abs(cmd.omega_radps) < 0.1


def test_solvers_improve_on_the_reference_inputs() -> None:
    """Starting off the reference, SLSQP and our DE improve clearly on replaying the
    reference inputs. SciPy's DE at the MPC budget (popsize 5, 20 generations) is only
    required not to be worse: it keeps its seed, and at that budget rarely beats it
    (docs/benchmarks.md has the figures)."""
    ref = straight_reference(0.5)
    p = build_problem(ref, np.array([0.0, 0.3, 0.2]), np.zeros(3), CFG)
    base = mpc_cost(p, np.clip(p.ref_inputs, p.u_min, p.u_max))
    from msotq.control.de_solver import CoreDeSolver

    for s, factor in ((SlsqpSolver(), 0.9), (CoreDeSolver(), 0.9), (ScipyDeSolver(), 1.0)):
        sol = s.solve(p)
        assert sol.cost <= factor * base + 1e-12, s.name
        assert np.all(sol.u >= p.u_min - 1e-12) and np.all(sol.u <= p.u_max + 1e-12)


@pytest.mark.parametrize("solver", ["core_de", "slsqp"])
def test_infeasible_reference_gives_best_bounded_command_and_flag(solver: str) -> None:
    """A 2 m/s reference is beyond v_max (1.5 m/s): full speed ahead, flagged infeasible."""
    mpc = VelocityMpc.from_config(CFG.model_copy(update={"solver": solver}))
    v_max = CFG.v_bounds_mps[1]
    cmd = mpc.solve(straight_reference(2.0), np.zeros(3), np.array([v_max, 0.0, 0.0]))
    assert not cmd.feasible
    assert cmd.v_mps == pytest.approx(v_max, abs=0.02)
    assert not mpc.last_solution.feasible


def test_warm_start_is_the_shifted_previous_solution() -> None:
    """On a steady reference, the second solve starts from the first's tail and is no worse."""
    mpc = VelocityMpc.from_config(CFG)
    ref = straight_reference(0.5)
    mpc.solve(ref, np.zeros(3), np.array([0.5, 0.0, 0.0]))
    first = mpc.last_solution
    ref2 = ReferenceTrajectory(ref.stamp_s + 0.1, ref.poses_xyyaw + [0.05, 0, 0])
    mpc.solve(ref2, np.array([0.05, 0.0, 0.0]), first.u[0])
    assert mpc.last_solution.cost <= first.cost + 1e-3


@pytest.mark.parametrize("state,prev", [
    (np.array([np.nan, 0, 0]), np.zeros(3)),
    (np.zeros(3), np.array([np.inf, 0, 0])),
    (np.zeros(2), np.zeros(3)),
])
def test_bad_input_raises(state, prev) -> None:
    with pytest.raises(InputError):
        VelocityMpc.from_config(CFG).solve(straight_reference(0.5), state, prev)


def test_problem_rejects_bad_arrays() -> None:
    with pytest.raises(ValueError):
        MpcProblem(np.zeros(3), np.zeros((3, 3)), np.zeros((4, 3)), np.zeros(3), U_MIN, U_MAX)
    with pytest.raises(ValueError):
        MpcProblem(np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), U_MAX, U_MIN)


def test_config_rejects_reversed_bounds() -> None:
    with pytest.raises(ValueError):
        MpcConfig(v_bounds_mps=(1.0, -0.5))
