"""Which measurement the target tracker gets, and where the map must not learn the target.

Each detection tick the camera's fix that the tracker associates wins (in its gate, unambiguous, like
the track in colour); without one the LiDAR follower carries a VISIBLE or PREDICTED track, then a box
outside the gate, then the LiDAR search's fix for a track gone quiet. Two boxes about as near the
prediction give no fix: the track coasts. The target's points stay out of the occupancy map.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from msotq.perception.identity import AppearanceModel, hides
from msotq.perception.target_locator import TargetMeasurement
from msotq.perception.tracker import Association
from msotq.types import LidarScan, PoseEstimate, TargetState, TrackStatus


class StaticMap(Protocol):
    """The occupancy map as the gate reads it: its dense cell cache and the static-world test."""

    cells: np.ndarray

    def occupied_above(self, points_world: np.ndarray, above_z_m: float | None,
                       cells: np.ndarray | None) -> np.ndarray: ...


class Identity(Protocol):
    """Which candidate the track takes (`TargetTracker.associate`)."""

    def associate(self, stamp_s: float, candidates: list[TargetMeasurement]) -> Association: ...

    def is_rival(self, stamp_s: float, m: TargetMeasurement) -> bool: ...


@dataclass(frozen=True)
class AppearanceRules:
    """`TrackerConfig.appearance_*`: the least similarity of a box, and the tie-breaking margin."""

    min_similarity: float
    margin: float
    learn_fixes: int
    rate: float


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
                 search_after_s: float, floor_cells_static: bool, ground_clearance_m: float,
                 identity: Identity | None = None, appearance: AppearanceRules | None = None,
                 target_half_diagonal_m: float = 0.61, reach_radius_m: float = np.inf,
                 reach_speed_mps: float = np.inf) -> None:
        self.follower = follower  # a LidarTargetFollower, or None when the LiDAR does not follow
        self.identity = identity  # None: the best box is the target's, as the only candidate
        self.appearance_rules = appearance
        self.appearance = None if appearance is None else AppearanceModel(appearance.rate, appearance.learn_fixes)
        self.ambiguous_ticks = 0  # detection ticks without a fix because two candidates were about as near
        self.appearance_rejections = 0  # boxes dropped as unlike the track
        self.occluder_boxes = 0  # boxes held back as lying in front of a PREDICTED track
        self.target_half_diagonal_m = target_half_diagonal_m
        self.reach_radius_m = reach_radius_m  # a PREDICTED target is within this plus speed × time of where it was seen
        self.reach_speed_mps = reach_speed_mps
        self.unreachable_boxes = 0  # boxes held back as farther than a PREDICTED target can have gone
        self._learn_from: TargetMeasurement | None = None  # a confident camera fix, for `track_updated`
        self.occupancy = occupancy
        self.exclusion_spec = exclusion
        self.search_enabled = search_enabled
        self.search_after_s = search_after_s
        self.floor_cells_static = floor_cells_static
        self.ground_clearance_m = ground_clearance_m
        self.lidar_fixes = 0  # tracker updates that came from the LiDAR follower
        self.lidar_search_fixes = 0  # ... and from its search for a quiet track
        self._search_fix: TargetMeasurement | None = None  # the last sweep's search fix
        self.others: list[TargetMeasurement] = []  # this tick's candidates not passed on: the rivals' fixes
        self.rival_fixes_dropped = 0  # LiDAR fixes held back as lying on a rival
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

    def measurement(self, camera_fix: TargetMeasurement | list[TargetMeasurement] | None, prev: TargetState | None,
                    last_scan: LidarScan | None, pose: PoseEstimate | None, T_base_lidar: np.ndarray,
                    t_s: float) -> TargetMeasurement | None:
        """The tracker's measurement this tick: the camera's associated box, else the follower's, else a
        box outside a fresh track's gate, else the search's (one sweep, one fix: one the camera beat is dropped)."""
        boxes = [] if camera_fix is None else [camera_fix] if isinstance(camera_fix, TargetMeasurement) \
            else list(camera_fix)
        candidates = list(boxes)
        if boxes and prev is not None and pose is not None and prev.status is TrackStatus.PREDICTED:
            # Holding beats switching: a box in front of the prediction, or farther from where the target
            # was seen than it can have gone, is someone else (the LOST track takes any box again).
            kept = [b for b in boxes if not self._hides(b, prev, pose, t_s)]
            self.occluder_boxes += len(boxes) - len(kept)
            reach_m = self.reach_radius_m + self.reach_speed_mps * max(0.0, t_s - prev.last_seen_stamp_s)
            seen = prev.last_seen_position_world_m[:2]
            boxes = [b for b in kept if not np.all(np.isfinite(seen))
                     or float(np.hypot(*(b.position_world_m[:2] - seen))) <= reach_m]
            self.unreachable_boxes += len(kept) - len(boxes)
        meas, outside = self._camera_choice(boxes, t_s)
        if (meas is None and self.follower is not None and last_scan is not None and prev is not None
                and pose is not None and prev.status in (TrackStatus.VISIBLE, TrackStatus.PREDICTED)):
            meas = self._unless_rival(self.follower.process(last_scan, pose, T_base_lidar, prev, t_s,
                                                            self._static_test(pose)), t_s, candidates)
            self.lidar_fixes += meas is not None
        if meas is None:
            meas = outside
        if meas is None and self._search_fix is not None:
            meas = self._unless_rival(self._search_fix, t_s, candidates)
            self.lidar_search_fixes += meas is not None
        self._search_fix = None
        self.others = [b for b in candidates if b is not meas]
        return meas

    def _unless_rival(self, fix: TargetMeasurement | None, t_s: float, candidates: list[TargetMeasurement]
                      ) -> TargetMeasurement | None:
        """A LiDAR fix, or None where it lies on a rival (then it is one of the tick's other candidates)."""
        if fix is None or self.identity is None or not self.identity.is_rival(t_s, fix):
            return fix
        self.rival_fixes_dropped += 1
        candidates.append(fix)
        return None

    def _hides(self, box: TargetMeasurement, prev: TargetState, pose: PoseEstimate, t_s: float) -> bool:
        """Whether a box stands in front of the track's prediction (`identity.hides`)."""
        guess = prev.position_world_m[:2] + np.nan_to_num(prev.velocity_world_mps[:2]) * max(0.0, t_s - prev.stamp_s)
        return hides(box.position_world_m, guess, pose.T_world_base[:2, 3], self.target_half_diagonal_m)

    def _camera_choice(self, boxes: list[TargetMeasurement], t_s: float
                       ) -> tuple[TargetMeasurement | None, TargetMeasurement | None]:
        """(the box the track takes, a box outside a fresh track's gate as a last resort)."""
        self._learn_from = None
        if not boxes or self.identity is None:
            return (boxes[0] if boxes else None), None
        sims = [1.0] * len(boxes)
        if self.appearance is not None:
            sims = [self.appearance.similarity(b.appearance) for b in boxes]
            keep = [i for i, v in enumerate(sims) if v >= self.appearance_rules.min_similarity]
            self.appearance_rejections += len(boxes) - len(keep)
            boxes, sims = [boxes[i] for i in keep], [sims[i] for i in keep]
        a = self.identity.associate(t_s, boxes)
        if a.index is not None:
            if len(a.in_gate) == 1:  # a fresh track's only box in its gate: confident
                self._learn_from = boxes[a.index]
            return boxes[a.index], None
        if a.ambiguous:
            # Look-alikes in the gate: colour tells them apart only by a clear margin, else the track coasts.
            g = sorted(a.in_gate, key=lambda i: -sims[i])
            if self.appearance is not None and self.appearance.ready \
                    and sims[g[0]] - sims[g[1]] >= self.appearance_rules.margin:
                return boxes[g[0]], None
            self.ambiguous_ticks += 1
            return None, None
        # A box on a rival is the look-alike's, not a last resort for the track.
        return None, next((b for b in boxes if not self.identity.is_rival(t_s, b)), None)

    def track_updated(self, target: TargetState) -> None:
        """Remember the map as the static world the search compares against (a VISIBLE track was kept
        out of it); a confident camera fix that made the track VISIBLE teaches its colour."""
        if self._learn_from is not None and target.status is TrackStatus.VISIBLE and self.appearance is not None:
            self.appearance.update(self._learn_from.appearance)
        self._learn_from = None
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
