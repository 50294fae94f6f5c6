"""The OctoMap (pyoctomap) and a dense NumPy query cache of its cells, refreshed incrementally.

Per-cell pyoctomap queries (~1 µs each) are too slow for a 20 ms planner cycle, so the planner reads
a 3D unknown/free/occupied grid snapped to the tree's keys plus a 2.5D traversability grid. Each
insertion traces its rays in C++ (`_core.ray_cells`): cells they certainly free or fill are written
at once; cells near an edge, or that may have flipped, are read back from the tree at `refresh`.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyoctomap
from scipy.ndimage import distance_transform_edt

from msotq import _core
from msotq.config.planning import OccupancyConfig
from msotq.errors import InputError
from msotq.geometry.voxel import voxel_downsample
from msotq.geometry.se3 import transform_points
from msotq.types import CameraInfo, DepthImage, LidarScan, PoseEstimate

UNKNOWN, FREE, OCCUPIED = -1, 0, 1  # 3D cell states (pyoctomap's getLabels uses the same)
# A ray passing this near a cell edge may be stepped either way by OctoMap's float
# traversal: both cells are read back.
RAY_TIE_TOLERANCE_M = 1e-4
TRAVERSABLE, TRAV_UNKNOWN, BLOCKED = 0, 1, 2  # 2D column classes


@dataclass(frozen=True)
class TraversabilityGrid:
    """A 2D projection of the map: a class per column and the distance to the nearest
    blocked column. Cell (i, j) covers x in origin_x + [i, i+1) res, likewise y."""

    classes: np.ndarray  # (nx, ny) int8: TRAVERSABLE, TRAV_UNKNOWN or BLOCKED
    clearance_m: np.ndarray  # (nx, ny) float32: distance from the cell centre to a blocked cell
    origin_xy_m: np.ndarray  # (2,)
    resolution_m: float
    # (nx, ny) bool: the body band seen free (an unknown column with it is only missing its
    # floor return); None: not known, every unknown column counts as unseen.
    body_free: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.classes.shape  # type: ignore[return-value]

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell indices of points (..., 2) and whether they are inside the grid."""
        q = np.subtract(xy, self.origin_xy_m)
        q /= self.resolution_m
        ij = np.floor(q, out=q).astype(np.int64)
        i, j = ij[..., 0], ij[..., 1]
        nx, ny = self.classes.shape
        # Unsigned views: one comparison is both 0 <= i and i < nx.
        inside = (i.view(np.uint64) < nx) & (j.view(np.uint64) < ny)
        return np.minimum(np.maximum(i, 0), nx - 1), np.minimum(np.maximum(j, 0), ny - 1), inside

    def _flat_cells(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat (row-major) cell indices of points given as x and y arrays, clipped into the
        grid, and whether they are inside it: the arithmetic of `cell_of`, per axis."""
        nx, ny = self.classes.shape
        if np.ndim(x) == 0:  # one point: the same arithmetic on (1,) arrays, back to 0-d
            flat, inside = self._flat_cells(np.reshape(x, 1), np.reshape(y, 1))
            return flat.reshape(()), inside.reshape(())
        qi = np.subtract(x, self.origin_xy_m[0])
        qi /= self.resolution_m
        i = np.floor(qi, out=qi).astype(np.int64)
        qj = np.subtract(y, self.origin_xy_m[1])
        qj /= self.resolution_m
        j = np.floor(qj, out=qj).astype(np.int64)
        inside = i.view(np.uint64) < nx
        inside &= j.view(np.uint64) < ny
        np.maximum(i, 0, out=i)
        np.minimum(i, nx - 1, out=i)
        np.maximum(j, 0, out=j)
        np.minimum(j, ny - 1, out=j)
        i *= ny
        i += j
        return i, inside

    @staticmethod
    def _flat(a: np.ndarray) -> np.ndarray:
        """A flat view of a grid array (a copy only for a non-contiguous one, which is then
        read as it is now: nothing is cached)."""
        return a.reshape(-1)

    def lookup(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Class and clearance at points (..., 2); outside the grid is unknown with zero clearance."""
        xy = np.asarray(xy)
        flat, inside = self._flat_cells(xy[..., 0], xy[..., 1])
        cls = np.where(inside, self._flat(self.classes).take(flat), TRAV_UNKNOWN)
        clr = np.where(inside, self._flat(self.clearance_m).take(flat), 0.0)
        return cls, clr

    def lookup_xy(self, x: np.ndarray, y: np.ndarray, classes: bool = True, clearance: bool = True,
                  body_free: bool = False) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """`lookup` (and `body_free_at`) at points given as separate x and y arrays, each
        only when asked for: the cell indices are computed once for all of them."""
        flat, inside = self._flat_cells(x, y)
        cls = np.where(inside, self._flat(self.classes).take(flat), TRAV_UNKNOWN) if classes else None
        clr = np.where(inside, self._flat(self.clearance_m).take(flat), 0.0) if clearance else None
        bf = None
        if body_free:
            if self.body_free is None:
                bf = np.zeros(np.shape(flat), dtype=bool)
            else:
                bf = inside & self._flat(self.body_free).take(flat)
        return cls, clr, bf

    def clearance_at_point(self, x: float, y: float) -> float:
        """float(lookup(np.array([x, y]))[1]) for one point, in scalar arithmetic (the same
        IEEE operations as `cell_of`); a non-finite or far-off point goes the array way."""
        x, y = np.float64(x), np.float64(y)
        qi = (x - self.origin_xy_m[0]) / self.resolution_m
        qj = (y - self.origin_xy_m[1]) / self.resolution_m
        if not (-1e15 < qi < 1e15 and -1e15 < qj < 1e15):
            return float(self.lookup(np.array([x, y], dtype=np.float64))[1])
        i, j = math.floor(qi), math.floor(qj)
        nx, ny = self.classes.shape
        if 0 <= i < nx and 0 <= j < ny:
            return float(self.clearance_m[i, j])
        return 0.0

    def body_free_at(self, xy: np.ndarray) -> np.ndarray:
        """Whether the body band was seen free at points (..., 2); outside the grid: False."""
        if self.body_free is None:
            return np.zeros(np.shape(xy)[:-1], dtype=bool)
        i, j, inside = self.cell_of(xy)
        return inside & self.body_free[i, j]

    def cell_centre(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return self.origin_xy_m + (np.stack([i, j], axis=-1) + 0.5) * self.resolution_m

    def known_fraction(self, centre_xy: np.ndarray, radius_m: float) -> float:
        """Fraction of the columns within radius that are not unknown."""
        i0, j0, _ = self.cell_of(np.asarray(centre_xy))
        r = int(np.ceil(radius_m / self.resolution_m))
        sub = self.classes[max(0, i0 - r): i0 + r + 1, max(0, j0 - r): j0 + r + 1]
        return float(np.mean(sub != TRAV_UNKNOWN)) if sub.size else 0.0


def body_band(z_centres_m: np.ndarray, ground_z_m: float, step_height_m: float, body_height_m: float) -> np.ndarray:
    """The z cells the robot's body sweeps: above a step, up to the body height."""
    return (z_centres_m > ground_z_m + step_height_m) & (z_centres_m <= ground_z_m + body_height_m)


def classify_columns(cells: np.ndarray, z_centres_m: np.ndarray, ground_z_m: float, step_height_m: float,
                     body_height_m: float) -> np.ndarray:
    """Traversability of each (nx, ny) column: traversable if the body band is free with ground seen near
    the floor; blocked if occupied in the band or a drop (seen free below the floor, no floor return)."""
    return _classify(cells, z_centres_m, ground_z_m, step_height_m, body_height_m)[0]


def _any_level(cells: np.ndarray, levels: np.ndarray, value: int) -> np.ndarray:
    """(nx, ny): any of the z levels `levels` of a column holds value (False for none):
    np.any(cells[:, :, levels] == value, axis=2) one level at a time, without the copy."""
    if levels.size == 0:
        return np.zeros(cells.shape[:2], dtype=bool)
    out = cells[:, :, levels[0]] == value
    for k in levels[1:]:
        out |= cells[:, :, k] == value
    return out


def _all_level(cells: np.ndarray, levels: np.ndarray, value: int) -> np.ndarray:
    """(nx, ny): all of the z levels `levels` of a column hold value (True for none)."""
    if levels.size == 0:
        return np.ones(cells.shape[:2], dtype=bool)
    out = cells[:, :, levels[0]] == value
    for k in levels[1:]:
        out &= cells[:, :, k] == value
    return out


def _dilate3(a: np.ndarray) -> np.ndarray:
    """maximum_filter(a, size=3) of a 2D boolean array (at the edges its 'reflect' mode
    repeats the edge cell, which adds nothing to a maximum): a 3 x 3 OR, row then column."""
    r = a.copy()
    r[1:] |= a[:-1]
    r[:-1] |= a[1:]
    out = r.copy()
    out[:, 1:] |= r[:, :-1]
    out[:, :-1] |= r[:, 1:]
    return out


def _classify(cells: np.ndarray, z_centres_m: np.ndarray, ground_z_m: float, step_height_m: float,
              body_height_m: float) -> tuple[np.ndarray, np.ndarray]:
    """classify_columns and the columns whose body band is all free (`TraversabilityGrid.body_free`)."""
    z_centres_m = np.asarray(z_centres_m)
    ground = (z_centres_m >= ground_z_m - step_height_m) & (z_centres_m <= ground_z_m + step_height_m)
    below = z_centres_m < ground_z_m - step_height_m
    body = np.flatnonzero(body_band(z_centres_m, ground_z_m, step_height_m, body_height_m))
    # A 16-beam LiDAR hits the floor in rings with gaps between them; the floor is
    # continuous, so a ground return in a neighbouring column counts as ground here too.
    ground_seen = _dilate3(_any_level(cells, np.flatnonzero(ground), OCCUPIED))
    # A floor band seen free is no evidence of a drop (floor rays cross it at a grazing
    # angle); only rays below the floor show one (docs/decisions/planning-floor-drops.md).
    if below.any():
        drop = _any_level(cells, np.flatnonzero(below), FREE)
        drop &= ~ground_seen
    else:
        drop = np.zeros(cells.shape[:2], bool)
    body_occupied = _any_level(cells, body, OCCUPIED)
    body_free = _all_level(cells, body, FREE)
    out = np.full(cells.shape[:2], TRAV_UNKNOWN, dtype=np.int8)
    np.copyto(out, TRAVERSABLE, where=ground_seen & body_free)
    body_occupied |= drop
    np.copyto(out, BLOCKED, where=body_occupied)
    return out, body_free


def clearance_field(classes: np.ndarray, resolution_m: float, cap_m: float | None = None) -> np.ndarray:
    """Distance from each cell centre to the nearest blocked cell's edge (metres), at most
    cap_m when given (inf without a cap and without a blocked cell)."""
    return _clearance_of_blocked(classes == BLOCKED, resolution_m, cap_m)


def _clearance_of_blocked(blocked: np.ndarray, resolution_m: float, cap_m: float | None) -> np.ndarray:
    if not blocked.any():
        return np.full(blocked.shape, np.inf if cap_m is None else cap_m, dtype=np.float32)
    d = distance_transform_edt(~blocked)
    d *= resolution_m
    # The EDT measures centre to centre; the obstacle's edge is half a cell nearer.
    d -= 0.5 * resolution_m
    np.maximum(d, 0.0, out=d)
    if cap_m is not None:
        np.minimum(d, cap_m, out=d)
    return d.astype(np.float32)


def update_clearance(clearance_m: np.ndarray, blocked_before: np.ndarray, classes: np.ndarray, resolution_m: float,
                     cap_m: float) -> np.ndarray:
    """The capped clearance field after blocked cells changed from blocked_before, recomputed only within
    cap_m of the change; equal to clearance_field(classes, resolution_m, cap_m)."""
    return _update_clearance(clearance_m, blocked_before, classes == BLOCKED, resolution_m, cap_m)


def _update_clearance(clearance_m: np.ndarray, blocked_before: np.ndarray, blocked: np.ndarray, resolution_m: float,
                      cap_m: float) -> np.ndarray:
    changed = blocked != blocked_before
    rows = np.flatnonzero(changed.any(axis=1))
    if rows.size == 0:
        return clearance_m
    cols = np.flatnonzero(changed[rows[0]: rows[-1] + 1].any(axis=0))
    m = int(np.ceil(cap_m / resolution_m)) + 2
    nx, ny = blocked.shape
    a0, a1 = max(0, int(rows[0]) - m), min(nx, int(rows[-1]) + m + 1)  # cells whose value may change
    b0, b1 = max(0, int(cols[0]) - m), min(ny, int(cols[-1]) + m + 1)
    s0, s1, t0, t1 = max(0, a0 - m), min(nx, a1 + m), max(0, b0 - m), min(ny, b1 + m)  # their sources
    sub = _clearance_of_blocked(blocked[s0:s1, t0:t1], resolution_m, cap_m)
    out = clearance_m.copy()
    out[a0:a1, b0:b1] = sub[a0 - s0: a1 - s0, b0 - t0: b1 - t0]
    return out


def depth_to_points(depth: DepthImage, info: CameraInfo, stride: int = 4) -> np.ndarray:
    """Back-project a depth image (optical frame: x right, y down, z forward) to N x 3 points,
    skipping pixels without a return (NaN or non-positive)."""
    d = depth.depth_m[::stride, ::stride].astype(np.float64)
    ok = np.isfinite(d)
    ok &= d > 0
    # The pixels with a return, in row-major order (as d[ok]); their pixel coordinates are
    # those of np.mgrid[0:h:stride, 0:w:stride] there.
    sel = np.flatnonzero(ok)
    z = d.reshape(-1).take(sel)
    row, col = np.divmod(sel, d.shape[1])
    u = col * stride
    v = row * stride
    return np.column_stack([(u - info.cx) / info.fx * z, (v - info.cy) / info.fy * z, z])


class OccupancyMap:
    def __init__(self, cfg: OccupancyConfig) -> None:
        self.cfg = cfg
        self.tree = pyoctomap.OcTree(cfg.resolution_m)
        self.tree.setProbHit(cfg.prob_hit)
        self.tree.setProbMiss(cfg.prob_miss)
        self.tree.setClampingThresMax(cfg.clamping_thres_max)
        res = cfg.resolution_m
        lo = np.asarray(cfg.bounds_min_m, dtype=np.float64)
        hi = np.asarray(cfg.bounds_max_m, dtype=np.float64)
        if np.any(hi <= lo):
            raise InputError(f"occupancy config: field 'bounds_max_m': expected > bounds_min_m, got {tuple(hi)}")
        # Cache cell (i, j, k) is the OctoMap cell with key key_lo + (i, j, k) (key = floor(x / res)),
        # so the box's corner is snapped to the nearest cell corner.
        self._key_lo = np.round(lo / res).astype(np.int64)
        self._lo = self._key_lo * res
        self._shape = tuple(int(n) for n in np.ceil((hi - self._lo) / res - 1e-9))
        self._hi = self._lo + np.asarray(self._shape) * res
        self.cells = np.full(self._shape, UNKNOWN, dtype=np.int8)
        self.z_centres_m = self._lo[2] + (np.arange(self._shape[2]) + 0.5) * res
        self.n_updates = 0
        self._pending = np.zeros(int(np.prod(self._shape)), dtype=bool)  # cells to read back
        self.last_refresh_cells = 0
        self._dirty = False  # the 3D cells changed since the 2.5D grid was projected
        self.grid = self._project()

    @classmethod
    def from_config(cls, cfg: OccupancyConfig) -> "OccupancyMap":
        return cls(cfg)

    def update(self, points_world: np.ndarray, origin_world: np.ndarray, refresh: bool = True,
               exclude_xy_m: np.ndarray | None = None, exclude_radius_m: float = 0.0,
               max_range_m: float | None = None, exclude_below_z_m: float | None = None) -> None:
        """Ray-cast one cloud from the sensor origin (rays cut at `max_range_m`), then refresh (unless `refresh=False`);
        points near `exclude_xy_m` (radius, below `exclude_below_z_m`) stay out so the target leaves no trail."""
        max_range = self.cfg.max_range_m if max_range_m is None else min(float(max_range_m), self.cfg.max_range_m)
        pts = np.ascontiguousarray(points_world, dtype=np.float64)
        origin = np.ascontiguousarray(origin_world, dtype=np.float64).reshape(-1)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(f"OccupancyMap.update: field 'points_world': expected N x 3, got {pts.shape}")
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise InputError(f"OccupancyMap.update: field 'origin_world': expected finite (3,), got {origin}")
        finite = np.isfinite(pts)
        if not finite.all():  # (row selection by np.compress: the rows of pts[mask], faster)
            pts = np.compress(finite[:, 0] & finite[:, 1] & finite[:, 2], pts, axis=0)
        if exclude_xy_m is not None and exclude_radius_m > 0 and np.all(np.isfinite(exclude_xy_m)):
            c = np.asarray(exclude_xy_m, dtype=np.float64)[:2]
            keep = np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1]) > exclude_radius_m
            if exclude_below_z_m is not None:
                keep |= pts[:, 2] >= exclude_below_z_m
            if not keep.all():
                pts = np.compress(keep, pts, axis=0)
        if self.cfg.merge_endpoints and pts.shape[0]:
            # World-frame voxels of the map's own size are its cells (keys are floor(x / res)).
            pts = voxel_downsample(pts, self.cfg.resolution_m)
        if pts.shape[0]:
            # lazy_eval (`lazy_inner_updates`): inner nodes stay stale here; queries read leaves, and
            # `prune` and `write_bt` bring the inner nodes up to date first.
            self.tree.insertPointCloud(pts, origin, max_range=max_range, lazy_eval=self.cfg.lazy_inner_updates)
            self._note_insertion(pts, origin, max_range)
        self.n_updates += 1
        if self.n_updates % self.cfg.prune_every_updates == 0:
            self.prune()
        if refresh:
            self.refresh()

    def _note_insertion(self, pts: np.ndarray, origin: np.ndarray, max_range_m: float) -> None:
        """Write the certain outcomes of one insertion into the cache; mark the rest to read back."""
        miss, hit, query = _core.ray_cells(pts, origin, float(max_range_m), float(self.cfg.resolution_m),
                                           [int(k) for k in self._key_lo], list(self._shape), RAY_TIE_TOLERANCE_M)
        flat = self.cells.reshape(-1)
        pending = self._pending
        # A cell already waiting to be read back stays so: its cached state is stale.
        for idx, new, flips_from in ((miss, FREE, OCCUPIED), (hit, OCCUPIED, FREE)):
            idx = idx[~pending[idx]]
            old = flat[idx]
            pending[idx[old == flips_from]] = True
            flat[idx[old != flips_from]] = new
        pending[query] = True
        self._dirty = True

    def prune(self) -> int:
        """Collapse inner nodes whose eight children agree, deepest first, which ray insertion's own pruning
        misses (pyoctomap exposes only `pruneNode`). Returns the number of nodes pruned."""
        self.tree.updateInnerOccupancy()
        inner: list[tuple[int, np.ndarray]] = []
        depth_max = self.tree.getTreeDepth()
        for node in self.tree.begin_tree():
            d = node.getDepth()
            if d < depth_max:
                inner.append((d, np.asarray(node.getCoordinate(), dtype=np.float64)))
        inner.sort(key=lambda dc: -dc[0])  # children before parents: no pointer outlives its node
        n = 0
        for d, c in inner:
            nd = self.tree.search(c, d)
            if nd is not None and self.tree.nodeHasChildren(nd) and self.tree.isNodeCollapsible(nd):
                n += bool(self.tree.pruneNode(nd))
        return n

    def update_from_scan(self, scan: LidarScan, pose: PoseEstimate, T_base_lidar: np.ndarray,
                         refresh: bool = True, **exclude) -> None:
        """A LiDAR scan through the SLAM pose estimate (the scan is assumed deskewed);
        `exclude` as in `update`."""
        T_world_lidar = pose.T_world_base @ np.asarray(T_base_lidar, dtype=np.float64)
        self.update(transform_points(T_world_lidar, scan.points_m), T_world_lidar[:3, 3], refresh, **exclude)

    def update_from_points(self, points_sensor: np.ndarray, T_world_sensor: np.ndarray, refresh: bool = True,
                           **exclude) -> None:
        """Depth-camera (or any sensor) points through the estimated sensor pose."""
        T = np.asarray(T_world_sensor, dtype=np.float64)
        self.update(transform_points(T, np.asarray(points_sensor, dtype=np.float64)), T[:3, 3], refresh, **exclude)

    def update_from_depth(self, depth: DepthImage, info: CameraInfo, pose: PoseEstimate, T_base_cam: np.ndarray,
                          stride: int = 4, refresh: bool = True, **exclude) -> None:
        """A depth image (every `stride`-th pixel) through the SLAM pose estimate; `exclude`
        as in `update`, and its `max_range_m`."""
        pts = depth_to_points(depth, info, stride)
        self.update_from_points(pts, pose.T_world_base @ np.asarray(T_base_cam, dtype=np.float64), refresh, **exclude)

    def update_from_footprint(self, pose: PoseEstimate, refresh: bool = True) -> int:
        """Mark the columns within `footprint_radius_m` of the estimated base free in the body band and ground
        at the floor, at full confidence. Returns the columns updated; 0 if off, invalid or off the map."""
        c, res = self.cfg, self.cfg.resolution_m
        T = np.asarray(pose.T_world_base, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError("OccupancyMap.update_from_footprint: field 'T_world_base': "
                             f"expected a finite 4 x 4, got shape {T.shape}")
        if c.footprint_radius_m <= 0.0 or not pose.valid:
            return 0
        xy = T[:2, 3]
        r = c.footprint_radius_m
        i = np.arange(int(np.floor((xy[0] - r - self._lo[0]) / res)), int(np.floor((xy[0] + r - self._lo[0]) / res)) + 1)
        j = np.arange(int(np.floor((xy[1] - r - self._lo[1]) / res)), int(np.floor((xy[1] + r - self._lo[1]) / res)) + 1)
        ii, jj = np.meshgrid(i, j, indexing="ij")
        ii, jj = ii.ravel(), jj.ravel()
        centres = self._lo[:2] + (np.column_stack([ii, jj]) + 0.5) * res
        own = np.floor((xy - self._lo[:2]) / res).astype(int)
        keep = (np.hypot(centres[:, 0] - xy[0], centres[:, 1] - xy[1]) <= r) | ((ii == own[0]) & (jj == own[1]))
        keep &= (ii >= 0) & (ii < self._shape[0]) & (jj >= 0) & (jj < self._shape[1])
        ii, jj = ii[keep], jj[keep]
        if ii.size == 0:
            return 0
        body = np.flatnonzero(body_band(self.z_centres_m, c.ground_z_m, c.step_height_m, c.body_height_m))
        floor = int(np.argmin(np.abs(self.z_centres_m - c.ground_z_m)))  # the level the map calls the floor
        swing = float(self.tree.getClampingThresMaxLog() - self.tree.getClampingThresMinLog())
        flat = np.ravel_multi_index
        pending = self._pending
        for a, b in zip(ii, jj):
            for k, log_odds in [(k, -swing) for k in body] + [(floor, swing)]:
                centre = (self._key_lo + np.array([a, b, k]) + 0.5) * res
                self.tree.updateNode(centre, log_odds, lazy_eval=c.lazy_inner_updates)
                pending[flat((a, b, k), self._shape)] = True
        self._dirty = True
        if refresh:
            self.refresh()
        return int(ii.size)

    def refresh(self) -> int:
        """Read the uncertain cells since the last refresh back from the OctoMap and re-project the 2.5D grid
        if anything changed. Returns the number of cells read back."""
        idx = np.flatnonzero(self._pending)
        if idx.size:
            self.cells.reshape(-1)[idx] = self.tree.getLabels(self._cell_centres().take(idx, axis=0)).astype(
                np.int8, copy=False)
            self._pending[idx] = False
        if self._dirty:
            self.grid = self._project()
            self._dirty = False
        self.last_refresh_cells = int(idx.size)
        return self.last_refresh_cells

    def _cell_centres(self) -> np.ndarray:
        """(cells, 3) the centre of every cache cell in flat order, computed once:
        (key_lo + ijk + 0.5) * resolution, the OctoMap key's centre."""
        centres = getattr(self, "_centres", None)
        if centres is None:
            ijk = np.stack(np.unravel_index(np.arange(int(np.prod(self._shape))), self._shape), axis=1)
            centres = self._centres = (self._key_lo + ijk + 0.5) * self.cfg.resolution_m
            centres.setflags(write=False)
        return centres

    def rebuild(self) -> None:
        """Rewrite the whole dense cache from the tree's leaves, for a tree changed other than through
        `update` (e.g. read from a file); `refresh` keeps the cache equal to this after updates."""
        res = self.cfg.resolution_m
        cells = np.full(self._shape, UNKNOWN, dtype=np.int8)
        # One pass over the leaves with as little Python per leaf as possible; the writes
        # into the grid are vectorised afterwards.
        coords, sizes, occupied = [], [], []
        is_occupied = self.tree.isNodeOccupied
        for leaf in self.tree.begin_leafs():
            coords.append(leaf.getCoordinate())
            sizes.append(leaf.getSize())
            occupied.append(is_occupied(leaf))
        if coords:
            c = np.asarray(coords, dtype=np.float64)
            size = np.asarray(sizes, dtype=np.float64)
            val = np.where(np.asarray(occupied, dtype=bool), OCCUPIED, FREE).astype(np.int8)
            small = size <= res * 1.01
            ijk = np.floor((c[small] - self._lo) / res).astype(int)
            ok = np.all((ijk >= 0) & (ijk < self._shape), axis=1)
            cells[ijk[ok, 0], ijk[ok, 1], ijk[ok, 2]] = val[small][ok]
            big = np.nonzero(~small)[0]
            lo_idx = np.floor((c[big] - 0.5 * size[big, None] - self._lo) / res + 0.5).astype(int)
            hi_idx = lo_idx + np.round(size[big] / res).astype(int)[:, None]
            lo_idx, hi_idx = np.maximum(lo_idx, 0), np.minimum(hi_idx, self._shape)
            for (a0, a1, a2), (b0, b1, b2), v in zip(lo_idx, hi_idx, val[big]):
                if a0 < b0 and a1 < b1 and a2 < b2:
                    cells[a0:b0, a1:b1, a2:b2] = v
        self.cells = cells
        self._pending[:] = False
        self._dirty = False
        self.grid = self._project()

    def _project(self) -> TraversabilityGrid:
        c = self.cfg
        classes, body_free = _classify(self.cells, self.z_centres_m, c.ground_z_m, c.step_height_m, c.body_height_m)
        blocked = classes == BLOCKED
        previous = getattr(self, "grid", None)
        if previous is None or previous.classes.shape != classes.shape:
            clearance = _clearance_of_blocked(blocked, c.resolution_m, c.clearance_cap_m)
        else:  # the EDT is most of a projection: redo it only around changed blocked cells
            clearance = _update_clearance(previous.clearance_m, previous.classes == BLOCKED, blocked, c.resolution_m,
                                          c.clearance_cap_m)
        return TraversabilityGrid(classes, clearance, self._lo[:2].copy(), c.resolution_m, body_free)

    def occupancy_at(self, points_world: np.ndarray, cells: np.ndarray | None = None) -> np.ndarray:
        """UNKNOWN / FREE / OCCUPIED for points (M, 3), from the cache, or from `cells`, an
        earlier copy of it (`cells.copy()`): the map as it was then."""
        cells = self.cells if cells is None else cells
        if cells.shape != self._shape:
            raise InputError(f"occupancy_at: field 'cells': expected a copy of the cache, shape {self._shape}, "
                             f"got {cells.shape}")
        ijk = np.floor((np.asarray(points_world, dtype=np.float64) - self._lo) / self.cfg.resolution_m).astype(int)
        ok = np.all((ijk >= 0) & (ijk < self._shape), axis=1)
        out = np.full(ijk.shape[0], UNKNOWN, dtype=np.int8)
        out[ok] = cells[ijk[ok, 0], ijk[ok, 1], ijk[ok, 2]]
        return out

    def occupied_above(self, points_world: np.ndarray, above_z_m: float | None = None,
                       cells: np.ndarray | None = None) -> np.ndarray:
        """Whether points (M, 3) lie in OCCUPIED cells (of the cache or `cells`) whose bottom is above
        `above_z_m`, since the floor cells hold the ground's hits."""
        occupied = self.occupancy_at(points_world, cells) == OCCUPIED
        if above_z_m is None:
            return occupied
        z = np.asarray(points_world, dtype=np.float64)[:, 2]
        bottom_z = self._lo[2] + np.floor((z - self._lo[2]) / self.cfg.resolution_m) * self.cfg.resolution_m
        return occupied & (bottom_z > above_z_m)

    def write_bt(self, path: str | Path) -> Path:
        """Export the OctoMap as a binary `.bt` file (readable by octovis and octomap_server)."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        # OcTree::writeBinary converts the tree to maximum likelihood in place, which would
        # make every later update slower to change a cell; so write a copy (via .ot).
        self.tree.updateInnerOccupancy()  # insertions leave them stale (lazy_eval)
        with tempfile.TemporaryDirectory() as tmp:
            ot = str(Path(tmp) / "map.ot")
            self.tree.write(ot)
            copy = self.tree.read(ot)
            if copy is None or not copy.writeBinary(str(p)):
                raise OSError(f"{p}: pyoctomap could not write the .bt file")
        return p
