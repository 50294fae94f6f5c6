"""Which measurement the target tracker gets, and where the map must not learn the target.

Each detection tick the camera's fix wins; without one the LiDAR follower carries a VISIBLE or
PREDICTED track, and the LiDAR search's fix stands in for a track gone quiet. The target's own
points stay out of the occupancy map, so it never becomes a wall the planner avoids.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from msotq.perception.target_locator import TargetMeasurement
from msotq.types import LidarScan, PoseEstimate, TargetState, TrackStatus


class StaticMap(Protocol):
    """The occupancy map as the gate reads it: its dense cell cache and the static-world test."""

    cells: np.ndarray

    def occupied_above(self, points_world: np.ndarray, above_z_m: float | None,
                       cells: np.ndarray | None) -> np.ndarray: ...


@dataclass(frozen=True)
class MapExclusion:
    """The disc around the target kept out of the map: its radius, and its top above the floor
    (the target's height plus `top_margin_m`; None reaches up without limit)."""

    radius_m: float
    top_margin_m: float | None
    base_height_m: float  # the base above the floor, to find the floor under a pose
    target_height_m: float


class TargetGate:
    """Arbitrates the tracker's measurement and the map's exclusion zone (see module doc)."""

    def __init__(self, follower, occupancy: StaticMap, exclusion: MapExclusion, *, search_enabled: bool,
                 search_after_s: float, floor_cells_static: bool, ground_clearance_m: float) -> None:
        self.follower = follower  # a LidarTargetFollower, or None when the LiDAR does not follow
        self.occupancy = occupancy
        self.exclusion_spec = exclusion
        self.search_enabled = search_enabled
        self.search_after_s = search_after_s
        self.floor_cells_static = floor_cells_static
        self.ground_clearance_m = ground_clearance_m
        self.lidar_fixes = 0  # tracker updates that came from the LiDAR follower
        self.lidar_search_fixes = 0  # ... and from its search for a quiet track
        self._search_fix: TargetMeasurement | None = None  # the last sweep's search fix
        self._cells_at_last_fix: np.ndarray | None = None  # the map's cache when the track last had a fix

    def searching(self, target: TargetState | None, stamp_s: float) -> bool:
        """Whether the LiDAR looks for the target: for a LOST track, and for a PREDICTED one
        without a fix for `search_after_s`, before its prediction drifts off."""
        if self.follower is None or not self.search_enabled or target is None \
                or not np.all(np.isfinite(target.position_world_m)):
            return False
        return target.status is TrackStatus.LOST or (
            target.status is TrackStatus.PREDICTED and stamp_s - target.last_seen_stamp_s >= self.search_after_s)

    def exclusion(self, target: TargetState | None, pose: PoseEstimate) -> dict:
        """The map's exclusion zone around a VISIBLE or PREDICTED track (`OccupancyMap.update`)."""
        if target is None or target.status not in (TrackStatus.VISIBLE, TrackStatus.PREDICTED):
            return {}
        return self.exclusion_around(target.position_world_m[:2], pose)

    def exclusion_around(self, xy_m: np.ndarray, pose: PoseEstimate) -> dict:
        """The exclusion zone around a position: a disc up to the target's top plus the margin
        above the floor under `pose`."""
        e = self.exclusion_spec
        out = {"exclude_xy_m": xy_m, "exclude_radius_m": e.radius_m}
        if e.top_margin_m is not None:
            floor_z = float(pose.T_world_base[2, 3]) - e.base_height_m
            out["exclude_below_z_m"] = floor_z + e.target_height_m + e.top_margin_m
        return out

    def search(self, scan: LidarScan, pose: PoseEstimate, T_base_lidar: np.ndarray,
               target: TargetState | None) -> dict | None:
        """Search one sweep before it enters the map; a fix is kept for the next tracker update,
        and its points must stay out of the map too (returned: the exclusion to use)."""
        fix = self.follower.search(scan, pose, T_base_lidar, target, pose.stamp_s,
                                   self._static_test(pose, self._cells_at_last_fix))
        if fix is None:
            return None
        self._search_fix = fix
        return self.exclusion_around(fix.position_world_m[:2], pose)

    def measurement(self, camera_fix: TargetMeasurement | None, prev: TargetState | None,
                    last_scan: LidarScan | None, pose: PoseEstimate | None, T_base_lidar: np.ndarray,
                    t_s: float) -> TargetMeasurement | None:
        """The tracker's measurement this tick: the camera's, else the follower's, else the
        search's (one sweep, one fix: a search fix the camera beat is dropped)."""
        meas = camera_fix
        if (meas is None and self.follower is not None and last_scan is not None and prev is not None
                and pose is not None and prev.status in (TrackStatus.VISIBLE, TrackStatus.PREDICTED)):
            meas = self.follower.process(last_scan, pose, T_base_lidar, prev, t_s, self._static_test(pose))
            self.lidar_fixes += meas is not None
        if meas is None and self._search_fix is not None:
            meas = self._search_fix
            self.lidar_search_fixes += 1
        self._search_fix = None
        return meas

    def track_updated(self, target: TargetState) -> None:
        """A VISIBLE track's points were kept out of the map until now: remember the map as it
        is, the static world the search compares against while the track is quiet."""
        if target.status is TrackStatus.VISIBLE or self._cells_at_last_fix is None:
            self._cells_at_last_fix = self.occupancy.cells.copy()

    def _static_test(self, pose: PoseEstimate, cells: np.ndarray | None = None
                     ) -> Callable[[np.ndarray], np.ndarray]:
        """Whether points lie in occupied map cells (with `cells`, an earlier copy of the cache),
        the floor's cells under `pose` aside unless `floor_cells_static`."""
        occ = self.occupancy
        above_z_m = None
        if not self.floor_cells_static:
            above_z_m = float(pose.T_world_base[2, 3]) - self.exclusion_spec.base_height_m + self.ground_clearance_m
        return lambda points_world: occ.occupied_above(points_world, above_z_m, cells)
