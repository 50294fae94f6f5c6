"""The occupancy map with people about: a person blocks the path in the scan that first sees them,
the cells they walked through are free again within 2 s, and a wall watched for 20 s stays a wall."""

from __future__ import annotations

import numpy as np

from msotq.config import MsotqConfig
from msotq.planning.occupancy import BLOCKED, TRAVERSABLE, OccupancyMap
from msotq.planning.peacock import PeacockLibrary
from msotq.planning.scoring import score_matrix
from msotq.planning.synthetic import (PERSON_M, SENSOR_Z_M, BoxWorld, arena_walls, box_at, cast_rays,
                                      lidar_directions, person_clearing_s, wall_erosion)

CFG = MsotqConfig()
OCC = CFG.planning.occupancy
INSERT_HZ = CFG.mission.occupancy_rate_hz  # the mission's map rate, under the LiDAR's 10 Hz


def test_a_walked_through_cell_is_free_again_within_2_s() -> None:
    # A person stands 3 s (the cells saturate at the clamp), then walks off across the sensor's view
    # while the sensor moves; the slowest cell is timed from the last insertion that saw it covered.
    band_s, low_s = person_clearing_s(OCC, INSERT_HZ, hold_s=3.0, moving=True)
    assert band_s <= 2.0  # the body band, which the planner reads
    assert low_s <= 2.0  # and up to 0.8 m, which the LiDAR follower's static test reads


def test_a_wall_seen_for_20_s_stays_occupied_while_grazing_rays_pass_near_it() -> None:
    # Walking 0.6 m beside a wall, rays to its far stretches graze the cells of its face.
    e = wall_erosion(OCC, INSERT_HZ, distance_m=0.6)
    assert e["wall_cells"] >= 0.9 * e["columns"]  # the wall was seen along its length
    assert e["lost_cells"] == 0 and e["columns_blocked"] == e["columns"]


def test_a_person_in_the_latest_scan_blocks_the_paths_through_them() -> None:
    occ = OccupancyMap(OCC)
    origin = np.array([0.0, 0.0, SENSOR_Z_M])
    dirs = lidar_directions()
    empty = BoxWorld(np.array(arena_walls()))
    occ.update(cast_rays(empty, origin, dirs, 30.0), origin)
    lib = PeacockLibrary.from_config(CFG.planning.peacock, CFG.planning.mpc)
    forward, straight = lib.lateral_mps == 0, lib.shape[1] // 2  # the rows that walk straight at it
    pose, v = np.zeros(3), np.array([0.5, 0.0, 0.0])
    assert score_matrix(lib, occ.grid, pose, v, CFG.planning.scoring)[forward, straight].max() > 0
    # One sweep with a person 1.5 m ahead: the column of their face is blocked,
    # and so is going straight at them.
    world = BoxWorld(np.vstack([empty.boxes_m, box_at((1.5, 0.0), PERSON_M)]))
    occ.update(cast_rays(world, origin, dirs, 30.0), origin)
    assert occ.grid.lookup(np.array([1.35, 0.0]))[0] == BLOCKED
    assert score_matrix(lib, occ.grid, pose, v, CFG.planning.scoring)[forward, straight].max() == 0
    # Once the person has gone and free rays have crossed the cell again, the way is open.
    for _ in range(int(2.0 * INSERT_HZ)):
        occ.update(cast_rays(empty, origin, dirs, 30.0), origin)
    assert occ.grid.lookup(np.array([1.35, 0.0]))[0] == TRAVERSABLE
    assert score_matrix(lib, occ.grid, pose, v, CFG.planning.scoring)[forward, straight].max() > 0
