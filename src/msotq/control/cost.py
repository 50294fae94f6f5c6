"""The MPC problem and its cost (paper eq. 16), in NumPy: scalar, batched and its gradient.

J(U) = Σ_k w_pos ‖p_{k+1} − p^ref_{k+1}‖² + w_yaw wrap(θ_{k+1} − θ^ref_{k+1})²
     + w_in ‖u_k − u^ref_k‖² + w_sm ‖u_k − u_{k−1}‖²,   with u_{−1} the command applied last.
The C++ core computes the same number (tests/test_core_de.py checks it to 1e-12).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msotq.control.model import rollout_batch, wrap_angle


@dataclass(frozen=True)
class MpcProblem:
    x0_xyyaw: np.ndarray  # (3,) current state estimate
    ref_states: np.ndarray  # (N, 3) desired states after each step
    ref_inputs: np.ndarray  # (N, 3) desired inputs
    u_prev: np.ndarray  # (3,) the command applied last
    u_min: np.ndarray  # (3,)
    u_max: np.ndarray  # (3,)
    dt_s: float = 0.1
    weights: tuple[float, float, float, float] = (1.0, 1.0, 0.5, 2.0)  # pos, yaw, input, smooth
    u_warm: np.ndarray | None = None  # (N, 3) a warm start (the shifted previous solution)

    def __post_init__(self) -> None:
        for name, shape in (("x0_xyyaw", (3,)), ("u_prev", (3,)), ("u_min", (3,)), ("u_max", (3,))):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"MpcProblem.{name}: expected finite shape {shape}, got {a.shape}")
            object.__setattr__(self, name, a)
        for name in ("ref_states", "ref_inputs"):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1 or not np.all(np.isfinite(a)):
                raise ValueError(f"MpcProblem.{name}: expected finite (N, 3), got {a.shape}")
            object.__setattr__(self, name, a)
        if self.ref_states.shape != self.ref_inputs.shape:
            raise ValueError("MpcProblem: ref_states and ref_inputs must have the same shape")
        if not np.all(self.u_min <= self.u_max):
            raise ValueError(f"MpcProblem: expected u_min <= u_max, got {self.u_min} and {self.u_max}")
        if not (np.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError(f"MpcProblem.dt_s: expected > 0, got {self.dt_s}")
        if len(self.weights) != 4 or any(not np.isfinite(w) or w < 0 for w in self.weights):
            raise ValueError(f"MpcProblem.weights: expected four finite weights >= 0, got {self.weights}")
        if self.u_warm is not None:
            w = np.asarray(self.u_warm, dtype=np.float64)
            if w.shape != self.ref_inputs.shape or not np.all(np.isfinite(w)):
                raise ValueError(f"MpcProblem.u_warm: expected finite {self.ref_inputs.shape}, got {w.shape}")
            object.__setattr__(self, "u_warm", w)

    @property
    def horizon(self) -> int:
        return int(self.ref_states.shape[0])


def mpc_cost_batch(problem: MpcProblem, u_batch: np.ndarray) -> np.ndarray:
    """Cost of S input sequences (S, N, 3) at once → (S,)."""
    w_pos, w_yaw, w_in, w_sm = problem.weights
    x = rollout_batch(problem.x0_xyyaw, u_batch, problem.dt_s)
    e = x - problem.ref_states[None]
    j = w_pos * np.sum(e[..., :2] ** 2, axis=(1, 2))
    j += w_yaw * np.sum(wrap_angle(e[..., 2]) ** 2, axis=1)
    j += w_in * np.sum((u_batch - problem.ref_inputs[None]) ** 2, axis=(1, 2))
    prev = np.concatenate([np.broadcast_to(problem.u_prev, (u_batch.shape[0], 1, 3)), u_batch[:, :-1]], axis=1)
    j += w_sm * np.sum((u_batch - prev) ** 2, axis=(1, 2))
    return j


def mpc_cost(problem: MpcProblem, u: np.ndarray) -> float:
    return float(mpc_cost_batch(problem, np.asarray(u, dtype=np.float64).reshape(1, -1, 3))[0])


def mpc_cost_grad(problem: MpcProblem, u: np.ndarray) -> tuple[float, np.ndarray]:
    """Cost and its exact gradient (N, 3), by the adjoint (reverse) pass over the rollout."""
    u = np.asarray(u, dtype=np.float64).reshape(-1, 3)
    N, dt = u.shape[0], problem.dt_s
    w_pos, w_yaw, w_in, w_sm = problem.weights
    x = rollout_batch(problem.x0_xyyaw, u[None], dt)[0]
    th_before = np.concatenate([[problem.x0_xyyaw[2]], x[:-1, 2]])
    e = x - problem.ref_states
    e_yaw = wrap_angle(e[:, 2])
    du_ref = u - problem.ref_inputs
    du = np.diff(np.vstack([problem.u_prev, u]), axis=0)
    cost = w_pos * np.sum(e[:, :2] ** 2) + w_yaw * np.sum(e_yaw**2) + w_in * np.sum(du_ref**2) + w_sm * np.sum(du**2)

    grad = 2 * w_in * du_ref + 2 * w_sm * du
    grad[:-1] -= 2 * w_sm * du[1:]
    lam = np.zeros(3)  # ∂J/∂x_{k+1}, accumulated backwards
    for k in range(N - 1, -1, -1):
        lam = lam + np.array([2 * w_pos * e[k, 0], 2 * w_pos * e[k, 1], 2 * w_yaw * e_yaw[k]])
        c, s = np.cos(th_before[k]), np.sin(th_before[k])
        v, lat = u[k, 0], u[k, 1]
        grad[k, 0] += dt * (c * lam[0] + s * lam[1])
        grad[k, 1] += dt * (-s * lam[0] + c * lam[1])
        grad[k, 2] += dt * lam[2]
        lam = lam.copy()
        lam[2] += dt * ((-v * s - lat * c) * lam[0] + (v * c - lat * s) * lam[1])
    return float(cost), grad
