"""Camera pose from 3-D map points and their tracked pixels: RANSAC, then Gauss-Newton.

Poses here are `T_cam_world` (world points to the camera), the form projection wants.
The refinement's perturbation is on the left: T <- exp(delta) T, delta = (omega, v).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from msotq.geometry.se3 import exp_so3, hat, make_T


@dataclass(frozen=True)
class PoseFit:
    T_cam_world: np.ndarray
    inliers: np.ndarray  # bool mask over the input correspondences
    covariance: np.ndarray  # (6, 6) of the left perturbation (omega, v) of T_cam_world
    rms_px: float


def project(K: np.ndarray, T_cam_world: np.ndarray, X_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) and depths (N,) of world points."""
    Xc = X_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([K[0, 0] * Xc[:, 0] / z + K[0, 2], K[1, 1] * Xc[:, 1] / z + K[1, 2]], 1)
    return uv, z


def reprojection_errors(K: np.ndarray, T_cam_world: np.ndarray, X_world: np.ndarray,
                        uv_px: np.ndarray) -> np.ndarray:
    uv, z = project(K, T_cam_world, X_world)
    err = np.linalg.norm(uv - uv_px, axis=1)
    return np.where(z > 1e-3, err, np.inf)


def ransac_pnp(K: np.ndarray, X_world: np.ndarray, uv_px: np.ndarray, T_guess: np.ndarray,
               iterations: int, threshold_px: float) -> tuple[np.ndarray, np.ndarray] | None:
    """`cv2.solvePnPRansac` (P3P hypotheses) seeded with a guess; None if it finds nothing."""
    rvec0, _ = cv2.Rodrigues(T_guess[:3, :3])
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        X_world.astype(np.float64), uv_px.astype(np.float64), K, None,
        rvec=rvec0.copy(), tvec=T_guess[:3, 3].reshape(3, 1).copy(), useExtrinsicGuess=False,
        iterationsCount=iterations, reprojectionError=threshold_px, confidence=0.999,
        flags=cv2.SOLVEPNP_AP3P)
    if not ok or inl is None or len(inl) < 4:
        return None
    T = make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())
    mask = np.zeros(len(X_world), dtype=bool)
    mask[inl.ravel()] = True
    return T, mask


def ransac_translation(K: np.ndarray, R_cam_world: np.ndarray, X_world: np.ndarray, uv_px: np.ndarray,
                       iterations: int, threshold_px: float,
                       rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
    """Translation-only RANSAC with the gyro's rotation: x = (q_x + t_x)/(q_z + t_z) is linear in t, so two
    points give a hypothesis, and outliers are judged against the gyro rather than a fitted rotation."""
    n = len(X_world)
    if n < 2:
        return None
    xn = (uv_px[:, 0] - K[0, 2]) / K[0, 0]
    yn = (uv_px[:, 1] - K[1, 2]) / K[1, 1]
    q = X_world @ R_cam_world.T
    # rows: t_x - x t_z = x q_z - q_x ; t_y - y t_z = y q_z - q_y
    A = np.zeros((n, 2, 3))
    A[:, 0, 0] = 1.0
    A[:, 0, 2] = -xn
    A[:, 1, 1] = 1.0
    A[:, 1, 2] = -yn
    b = np.stack([xn * q[:, 2] - q[:, 0], yn * q[:, 2] - q[:, 1]], 1)
    best_t, best_inl, best_count, done, needed = None, None, 0, 0, iterations
    while done < min(iterations, needed):
        # Hypotheses in small batches, stopping once a 99.9 % chance of one all-inlier
        # pair has been drawn at the best inlier ratio seen (2-point sample: ratio^2).
        m = 16
        pairs = np.stack([rng.integers(0, n, m), rng.integers(0, n, m)], 1)
        pairs = pairs[pairs[:, 0] != pairs[:, 1]]
        done += m
        if len(pairs) == 0:
            continue
        As = A[pairs].reshape(-1, 4, 3)
        bs = b[pairs].reshape(-1, 4)
        AtA = np.einsum("mki,mkj->mij", As, As) + 1e-9 * np.eye(3)
        Atb = np.einsum("mki,mk->mi", As, bs)
        t_hyp = np.linalg.solve(AtA, Atb[..., None])[..., 0]  # (m, 3)
        Xc = q[None, :, :] + t_hyp[:, None, :]
        z = Xc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            du = K[0, 0] * Xc[..., 0] / z + K[0, 2] - uv_px[None, :, 0]
            dv = K[1, 1] * Xc[..., 1] / z + K[1, 2] - uv_px[None, :, 1]
        inl = (du * du + dv * dv < threshold_px**2) & (z > 1e-3)
        counts = inl.sum(1)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best_t, best_inl = int(counts[k]), t_hyp[k], inl[k]
            ratio = best_count / n
            needed = int(np.ceil(np.log(1e-3) / np.log(max(1.0 - ratio**2, 1e-12)))) if ratio < 1 else 1
    if best_count < 3:
        return None
    return make_T(R_cam_world, best_t), best_inl


def refine_pose(K: np.ndarray, T_init: np.ndarray, X_world: np.ndarray, uv_px: np.ndarray,
                iterations: int, huber_px: float, pixel_sigma_px: float,
                R_prior: np.ndarray | None = None, prior_sigma_rad: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
    """Gauss-Newton on reprojection error (Huber), optionally with the gyro's `R_prior` on R_cam_world:
    (pose, 6x6 left-perturbation covariance, inlier RMS reprojection error)."""
    T = T_init.copy()
    fx, fy = K[0, 0], K[1, 1]
    H = np.eye(6)
    n = len(X_world)
    J = np.zeros((2 * n, 6))
    for _ in range(iterations):
        Xc = X_world @ T[:3, :3].T + T[:3, 3]
        x, y, z = Xc[:, 0], Xc[:, 1], np.maximum(Xc[:, 2], 1e-3)
        xz, yz, iz = x / z, y / z, 1.0 / z
        r = np.concatenate([fx * xz + K[0, 2] - uv_px[:, 0], fy * yz + K[1, 2] - uv_px[:, 1]])
        # d(pixel)/d(delta) for p' = exp(delta) p, delta = (omega, v), written out
        Ju, Jv = J[:n], J[n:]
        Ju[:, 0], Ju[:, 1], Ju[:, 2] = -fx * xz * yz, fx * (1 + xz * xz), -fx * yz
        Ju[:, 3], Ju[:, 4], Ju[:, 5] = fx * iz, 0.0, -fx * xz * iz
        Jv[:, 0], Jv[:, 1], Jv[:, 2] = -fy * (1 + yz * yz), fy * xz * yz, fy * xz
        Jv[:, 3], Jv[:, 4], Jv[:, 5] = 0.0, fy * iz, -fy * yz * iz
        e = np.hypot(r[:n], r[n:])
        w = np.where(e <= huber_px, 1.0, huber_px / np.maximum(e, 1e-12)) / pixel_sigma_px**2
        w2 = np.concatenate([w, w])
        Jw = J * w2[:, None]
        H = Jw.T @ J
        g = Jw.T @ r
        if R_prior is not None:
            r_rot = log_so3_small(T[:3, :3] @ R_prior.T)
            H[:3, :3] += np.eye(3) / prior_sigma_rad**2
            g[:3] += r_rot / prior_sigma_rad**2
        try:
            delta = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
        except np.linalg.LinAlgError:
            break
        T = make_T(exp_so3(delta[:3]), delta[3:]) @ T
        if np.linalg.norm(delta) < 1e-6:  # 1e-6 rad and m: far below the pixel noise
            break
    errs = reprojection_errors(K, T, X_world, uv_px)
    rms = float(np.sqrt(np.mean(np.minimum(errs, 1e3) ** 2))) if len(errs) else float("inf")
    try:
        cov = np.linalg.inv(H + 1e-9 * np.eye(6))
    except np.linalg.LinAlgError:
        cov = np.eye(6)
    return T, cov, rms


def adjoint_rot_trans(T: np.ndarray) -> np.ndarray:
    """Adjoint of T for twists ordered (omega, v): maps a perturbation's covariance across T."""
    R, t = T[:3, :3], T[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[3:, :3] = hat(t) @ R
    return Ad


def log_so3_small(R: np.ndarray) -> np.ndarray:
    """Rotation vector of R (angles below pi), without SciPy's per-call overhead."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(c))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        return 0.5 * w
    return theta / (2.0 * np.sin(theta)) * w
