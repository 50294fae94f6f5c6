"""The LIO hot path in the C++ core: point-to-plane residuals and their normal equations.

One call per iEKF iteration (docs/architecture.md, "LIO"):

    terms = point_to_plane_terms(tree, points_body, R_world_body, p_world_body)

- `points_body` (N x 3): de-skewed points in the body (IMU) frame; or in the lidar frame when
  `R_body_lidar` / `p_body_lidar` are given, which map them to the body frame first.
- `p_world = R_world_body @ p_body + p_world_body`; the `n_neighbours` nearest map points; a
  plane by PCA (unit normal n, offset d: n·x + d = 0). FAST-LIO2's rejection rules: the farthest
  neighbour's squared distance > `max_neighbour_sq_dist_m2`, any neighbour farther than
  `plane_threshold_m` from the plane, or s = 1 − 0.9·|r|/√‖p‖ ≤ 0.9 (‖p‖: the point as given).
- Residual `r_i = n_i·p_world_i + d_i`, the signed distance in metres at the given state.
- Error state by right perturbation, `R ← R·Exp(δθ)`, `p ← p + δp` (with `estimate_extrinsic`
  also `R_body_lidar ← R_body_lidar·Exp(δθ_bl)`, `p_body_lidar ← p_body_lidar + δp_bl`),
  ordered `[δθ, δp]` (6) or `[δθ, δp, δθ_bl, δp_bl]` (12); `H_i = ∂r_i/∂δx`, so
  r(x ⊞ δx) ≈ r + H δx.
- Returns `PlaneTerms`: `HtRinvH = Σ H_iᵀH_i / point_noise_m2`, `HtRinvz = Σ H_iᵀ r_i /
  point_noise_m2`, `n_valid`, `sum_sq_residual_m2`; with `return_rows` the per-point `valid`,
  `residual_m`, `H`, `normal_world` (zero where invalid). The normal's sign is arbitrary; r and
  H flip together, so the sums do not depend on it.
- FAST-LIO2 eq. 18 with z = r: δx = −K r − (I − K H) J⁻¹ (x ⊟ x̂), K = (HᵀR⁻¹H + P⁻¹)⁻¹ HᵀR⁻¹.
- Neighbours are searched afresh on every call; the GIL is released while it runs.

Raises ValueError on non-finite points or poses, a non-rotation matrix, n_neighbours < 3.
"""

from __future__ import annotations

import numpy as np

from msotq import _core
from msotq.slam.ikdtree import IkdTree
from msotq.slam.lio_reference import PlaneTerms  # one result type for both backends


def _f64(a: object | None) -> np.ndarray | None:
    return None if a is None else np.ascontiguousarray(a, dtype=np.float64)


def point_to_plane_terms(tree: IkdTree, points_body: np.ndarray, R_world_body: np.ndarray,
                         p_world_body: np.ndarray, *, R_body_lidar: np.ndarray | None = None,
                         p_body_lidar: np.ndarray | None = None, estimate_extrinsic: bool = False,
                         n_neighbours: int = 5, max_neighbour_sq_dist_m2: float = 5.0,
                         plane_threshold_m: float = 0.1, point_noise_m2: float = 0.001,
                         return_rows: bool = False) -> PlaneTerms:
    """Point-to-plane residuals of the scan against the map, as normal equations (module doc)."""
    if not isinstance(tree, IkdTree):
        raise ValueError(f"point_to_plane_terms: tree must be an IkdTree, got {type(tree).__name__}")
    pts = np.ascontiguousarray(points_body, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"point_to_plane_terms: points_body must be N x 3, got shape {pts.shape}")
    R = np.ascontiguousarray(R_world_body, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"point_to_plane_terms: R_world_body must be 3 x 3, got shape {R.shape}")
    out = _core.point_to_plane_terms(
        tree.core, pts, R, np.ascontiguousarray(p_world_body, dtype=np.float64).reshape(-1),
        _f64(R_body_lidar), _f64(p_body_lidar), bool(estimate_extrinsic), int(n_neighbours),
        float(max_neighbour_sq_dist_m2), float(plane_threshold_m), float(point_noise_m2),
        bool(return_rows))
    return PlaneTerms(out["HtRinvH"], out["HtRinvz"], int(out["n_valid"]),
                      float(out["sum_sq_residual_m2"]), out.get("valid"), out.get("residual_m"),
                      out.get("H"), out.get("normal_world"))


def fit_plane(points_m: np.ndarray) -> tuple[np.ndarray, float]:
    """The kernel's plane fit on its own: (unit normal n, d) with n·x + d = 0, by PCA."""
    pts = np.ascontiguousarray(points_m, dtype=np.float64)
    return _core.fit_plane_pca(pts)
