"""Global registration for the LO's restarts: FPFH features (Rusu et al., ICRA 2009, as Open3D computes
them) matched between the scan and the last scan, and RANSAC over three matches at a time, with no prior
(docs/decisions/slam-lo-global-start.md).

A start far from every prior (a keyframe 10 m or more past the motion's guess) is out of the reach of
the point-to-plane neighbours and of the correlative search about the prior; features do not need one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from msotq.geometry.voxel import voxel_downsample

_BINS = 11  # per angle: Open3D's and PCL's FPFH, 33 values in all


@dataclass(frozen=True)
class GlobalMatch:
    """`R`, `t` map the source points onto the target's; `inliers`: matches within the threshold."""

    R: np.ndarray
    t: np.ndarray
    inliers: int
    matches: int


def normals_pca(points_m: np.ndarray, tree: cKDTree, k: int) -> np.ndarray:
    """Unit normals (N, 3): the least principal axis of each point's `k` nearest neighbours (itself too)."""
    k = int(min(k, points_m.shape[0]))
    _, idx = tree.query(points_m, k=k)
    nb = points_m[idx.reshape(len(points_m), k)]
    c = nb - nb.mean(axis=1, keepdims=True)
    _, v = np.linalg.eigh(np.einsum("nki,nkj->nij", c, c))
    return v[:, :, 0]


def _pair_features(p1, n1, p2, n2) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Open3D's ComputePairFeatures for M pairs: (theta, alpha, phi) and whether the pair counts (d, v > 0)."""
    dp = p2 - p1
    d = np.linalg.norm(dp, axis=1)
    ok = d > 0
    dn = dp / np.where(ok, d, 1.0)[:, None]
    a1, a2 = np.einsum("ij,ij->i", n1, dn), np.einsum("ij,ij->i", n2, dn)
    swap = np.arccos(np.clip(np.abs(a1), 0, 1)) > np.arccos(np.clip(np.abs(a2), 0, 1))
    u = np.where(swap[:, None], n2, n1)
    nt = np.where(swap[:, None], n1, n2)
    dp = np.where(swap[:, None], -dp, dp)
    phi = np.where(swap, -a2, a1)
    v = np.cross(dp, u)
    vn = np.linalg.norm(v, axis=1)
    ok &= vn > 0
    v = v / np.where(vn > 0, vn, 1.0)[:, None]
    w = np.cross(u, v)
    alpha = np.einsum("ij,ij->i", v, nt)
    theta = np.arctan2(np.einsum("ij,ij->i", w, nt), np.einsum("ij,ij->i", u, nt))
    return theta, alpha, phi, ok


def fpfh(points_m: np.ndarray, normals: np.ndarray, radius_m: float) -> np.ndarray:
    """FPFH (N, 33) over neighbours within `radius_m`: each point's SPFH (histograms of theta, alpha, phi
    over its neighbours, each summing to 100) plus its neighbours' SPFH weighted by 1/d², as Open3D does."""
    n = points_m.shape[0]
    tree = cKDTree(points_m)
    pairs = tree.query_pairs(radius_m, output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([pairs[:, 1], pairs[:, 0]])
    theta, alpha, phi, ok = _pair_features(points_m[i], normals[i], points_m[j], normals[j])
    i, j, theta, alpha, phi = i[ok], j[ok], theta[ok], alpha[ok], phi[ok]
    count = np.bincount(i, minlength=n).astype(np.float64)
    incr = 100.0 / np.maximum(count, 1.0)
    spfh = np.zeros((n, 3 * _BINS))
    bins = (np.floor(_BINS * (theta + np.pi) / (2 * np.pi)), np.floor(_BINS * (alpha + 1.0) * 0.5),
            np.floor(_BINS * (phi + 1.0) * 0.5))
    for k, b in enumerate(bins):
        b = np.clip(b, 0, _BINS - 1).astype(np.int64)
        np.add.at(spfh, (i, k * _BINS + b), incr[i])
    d2 = np.einsum("ij,ij->i", points_m[j] - points_m[i], points_m[j] - points_m[i])
    weighted = np.zeros((n, 3 * _BINS))
    np.add.at(weighted, i, spfh[j] / d2[:, None])
    out = spfh.copy()
    for k in range(3):
        blk = slice(k * _BINS, (k + 1) * _BINS)
        s = weighted[:, blk].sum(axis=1)
        scale = np.where(s > 0, 100.0 / np.where(s > 0, s, 1.0), 0.0)
        out[:, blk] += weighted[:, blk] * scale[:, None]
    return out


def kabsch_batch(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotations (B, 3, 3) and translations (B, 3) with dst ≈ R src + t, per batch of points (B, K, 3)."""
    cs, cd = src.mean(axis=1), dst.mean(axis=1)
    H = np.einsum("bki,bkj->bij", src - cs[:, None], dst - cd[:, None])
    U, _, Vt = np.linalg.svd(H)
    det = np.linalg.det(np.einsum("bji,bkj->bik", Vt, U))
    D = np.tile(np.eye(3), (len(src), 1, 1))
    D[:, 2, 2] = np.sign(np.where(det == 0, 1.0, det))
    R = np.einsum("bji,bjk,blk->bil", Vt, D, U)
    return R, cd - np.einsum("bij,bj->bi", R, cs)


def ransac_match(src_m: np.ndarray, dst_m: np.ndarray, inlier_m: float, iterations: int, rng: np.random.Generator,
                 edge_ratio: float = 0.9, batch: int = 500) -> GlobalMatch | None:
    """RANSAC over matched pairs (src_m[k] ↔ dst_m[k]): three at a time, kept only when their edge lengths
    agree within `edge_ratio` (Open3D's edge-length checker), scored by the matches within `inlier_m`;
    the best is refitted to its inliers. None with fewer than three matches."""
    m = src_m.shape[0]
    if m < 3:
        return None
    best_n, best = -1, None
    for start in range(0, iterations, batch):
        b = min(batch, iterations - start)
        s = rng.integers(0, m, size=(b, 3))
        ps, pd = src_m[s], dst_m[s]
        es = np.linalg.norm(ps - np.roll(ps, 1, axis=1), axis=2)
        ed = np.linalg.norm(pd - np.roll(pd, 1, axis=1), axis=2)
        good = np.all((es > 0) & (ed > 0) & (np.minimum(es, ed) >= edge_ratio * np.maximum(es, ed)), axis=1)
        good &= (s[:, 0] != s[:, 1]) & (s[:, 1] != s[:, 2]) & (s[:, 0] != s[:, 2])
        if not good.any():
            continue
        R, t = kabsch_batch(ps[good], pd[good])
        r = np.einsum("bij,kj->bki", R, src_m) + t[:, None] - dst_m[None]
        n_in = (np.einsum("bki,bki->bk", r, r) < inlier_m * inlier_m).sum(axis=1)
        k = int(np.argmax(n_in))
        if n_in[k] > best_n:
            best_n, best = int(n_in[k]), (R[k], t[k])
    if best is None:
        return None
    R, t = best
    inl = np.linalg.norm(src_m @ R.T + t - dst_m, axis=1) < inlier_m
    if inl.sum() >= 3:
        Rb, tb = kabsch_batch(src_m[inl][None], dst_m[inl][None])
        R, t = Rb[0], tb[0]
    return GlobalMatch(R, t, best_n, m)


def register_global(source_m: np.ndarray, target_m: np.ndarray, voxel_m: float, iterations: int = 20000,
                    seed: int = 0) -> GlobalMatch | None:
    """Source points onto target points with no prior: both thinned to `voxel_m`, normals over 2 voxels'
    neighbourhoods (at least 5 neighbours), FPFH over 5 voxels, mutual nearest features, RANSAC at 1.5
    voxels (the proportions of Open3D's global registration). None where either side has too few points."""
    src = voxel_downsample(source_m, voxel_m)
    dst = voxel_downsample(target_m, voxel_m)
    if min(src.shape[0], dst.shape[0]) < 10:
        return None
    feats = []
    for pts in (src, dst):
        tree = cKDTree(pts)
        k = max(5, int(np.median([len(x) for x in tree.query_ball_point(pts[:: max(1, len(pts) // 200)],
                                                                         2.0 * voxel_m)])))
        feats.append(fpfh(pts, normals_pca(pts, tree, k), 5.0 * voxel_m))
    f_src, f_dst = feats
    _, fwd = cKDTree(f_dst).query(f_src, k=1)
    _, back = cKDTree(f_src).query(f_dst, k=1)
    mutual = np.flatnonzero(back[fwd] == np.arange(len(src)))
    if mutual.shape[0] < 3:
        return None
    return ransac_match(src[mutual], dst[fwd[mutual]], 1.5 * voxel_m, iterations, np.random.default_rng(seed))


class LastScanMatcher:
    """The last LO scan (body frame, points within `radius_m`) and the global registration of a new scan
    onto it: a start with no motion prior. Scan to scan matches better than scan to the denser map.
    Disabled (`enabled=False`, the global start or the restarts off), it keeps nothing."""

    def __init__(self, radius_m: float, enabled: bool = True) -> None:
        self.radius_m = radius_m
        self.enabled = enabled
        self._last: np.ndarray | None = None

    def keep(self, points_body: np.ndarray) -> None:
        if self.enabled:
            self._last = points_body[np.linalg.norm(points_body, axis=1) < self.radius_m]

    def match(self, points_body: np.ndarray, voxel_m: float) -> GlobalMatch | None:
        """The new scan in the last scan's frame, or None (no last scan, or no match)."""
        if self._last is None:
            return None
        return register_global(points_body[np.linalg.norm(points_body, axis=1) < self.radius_m], self._last, voxel_m)
