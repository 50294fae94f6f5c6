"""Depth-centroid target locator (eq. 11) on synthetic depth images with a known answer.

The depth images are built analytically (a ground plane, a Husky-sized box, a far wall),
so the true target centre is exact. The pose passed in is a known pose: these unit tests
isolate the locator from SLAM error on purpose.
"""

import numpy as np
import pytest

from msotq.config.perception import TargetLocatorConfig
from msotq.errors import InputError
from msotq.perception.camera_model import R_body_optical, camera_info
from msotq.perception.target_locator import TargetLocator, nearest_dominant_cluster
from msotq.types import DepthImage, Detection, LidarScan, PoseEstimate

INFO = camera_info(320, 240, 87.0)
CAM_HEIGHT_M = 0.34  # 0.30 m stand height + the 0.04 m mount
BASE_Z_M = 0.30


def locator(**overrides) -> TargetLocator:
    """The locator with some settings changed from the defaults."""
    return TargetLocator(TargetLocatorConfig(**overrides))


def T_base_cam() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R_body_optical
    T[:3, 3] = [0.2, 0.0, CAM_HEIGHT_M - BASE_Z_M]
    return T


def pose(x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> PoseEstimate:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [x, y, BASE_Z_M]
    return PoseEstimate(0.0, T)


def ray_depth(dist_face_m: float, half_width_m: float, height_m: float, occluder=None, wall_m: float = 12.0):
    """Depth image (camera frame) of: ground z=0, a box face at x=dist (camera x forward), a wall.

    Returns the depth and the box face's pixel bounds. `occluder` = (dist, y0, y1, top_z)."""
    v, u = np.mgrid[0:INFO.height, 0:INFO.width].astype(float)
    # forward (x) component of each ray is 1: the rays are (1, dy, dz)
    dy = -(u - INFO.cx) / INFO.fx  # left
    dz = -(v - INFO.cy) / INFO.fy  # up
    depth = np.full(u.shape, wall_m, np.float64)  # depth = forward distance for this camera
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(dz < 0, CAM_HEIGHT_M / -dz, np.inf)
    depth = np.minimum(depth, t_ground)
    y_hit, z_hit = dy * dist_face_m, CAM_HEIGHT_M + dz * dist_face_m
    face = (np.abs(y_hit) <= half_width_m) & (z_hit >= 0) & (z_hit <= height_m) & (dist_face_m < depth)
    depth[face] = dist_face_m
    if occluder is not None:
        d, y0, y1, top = occluder
        yo, zo = dy * d, CAM_HEIGHT_M + dz * d
        occ = (yo >= y0) & (yo <= y1) & (zo >= 0) & (zo <= top) & (d < depth)
        depth[occ] = d
    ys, xs = np.nonzero(face)
    box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
    return depth.astype(np.float32), box


def husky_face_on(dist_face_m: float, occluder=None):
    # Long side facing the camera: 1.01 m wide, 0.69 m deep, 0.41 m tall (the Husky's URDF).
    depth, box = ray_depth(dist_face_m, 0.505, 0.41, occluder)
    # A detector's box is a little loose: grow it by 4 px, which takes in ground and wall.
    box = box + np.array([-4, -4, 4, 4])
    centre_cam_body = np.array([dist_face_m + 0.345, 0.0, 0.205])  # x fwd, y left, z above ground
    return depth, box, centre_cam_body


def world_centre(centre_body: np.ndarray, p: PoseEstimate) -> np.ndarray:
    cam_in_base = T_base_cam()[:3, 3]
    in_base = np.array([cam_in_base[0] + centre_body[0], centre_body[1], centre_body[2] - BASE_Z_M])
    return p.T_world_base[:3, :3] @ in_base + p.T_world_base[:3, 3]


@pytest.mark.parametrize("dist", [2.0, 5.0, 7.5])
def test_centroid_with_ground_matches_the_true_centre(dist):
    depth, box, centre = husky_face_on(dist)
    p = pose(1.0, -2.0, 0.4)
    m = TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO, T_base_cam(), p)
    assert m is not None and m.source == "depth"
    truth = world_centre(centre, p)
    # Face-on, the true surface-to-centre offset is 0.345 m against the configured 0.31 m, so
    # ~0.04 m of error is expected; ground points left in would pull the estimate down and
    # towards the camera by far more (tens of centimetres).
    assert np.linalg.norm(m.position_world_m - truth) < 0.08
    # Without the visible-surface correction the centroid lies on the face, ~0.3 m short.
    short = np.linalg.norm(m.surface_centroid_world_m[:2] - truth[:2])
    assert 0.25 < short < 0.45


def test_ground_points_are_removed():
    depth, box, centre = husky_face_on(4.0)
    box[3] += 30  # a box reaching far down over the floor
    m = TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO, T_base_cam(), pose())
    assert m is not None
    assert np.linalg.norm(m.position_world_m - world_centre(centre, pose())) < 0.08


def test_small_occluder_in_front_is_ignored():
    # A post 1.5 m in front covering a corner of the box: its cluster is nearer but small.
    depth, box, centre = husky_face_on(6.0, occluder=(4.5, 0.2, 0.35, 0.6))
    m = TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO, T_base_cam(), pose())
    assert m is not None
    err = m.position_world_m - world_centre(centre, pose())
    # Along the ray the occluder would pull the estimate 1.5 m short; it must not. Across the
    # ray the hidden corner shifts the visible centroid by ~0.1 m: inherent, hence 0.15 m.
    assert abs(err[0]) < 0.08
    assert np.linalg.norm(err) < 0.15


def test_lidar_points_stand_in_where_depth_is_missing():
    depth, box, centre = husky_face_on(5.0)
    # LiDAR points sampled on the face (lidar frame = base frame here).
    ys, zs = np.meshgrid(np.linspace(-0.5, 0.5, 40), np.linspace(0.05, 0.4, 8))
    cam_x = T_base_cam()[0, 3]
    pts_base = np.c_[np.full(ys.size, cam_x + 5.0), ys.ravel(), zs.ravel() - BASE_Z_M]
    n = len(pts_base)
    scan = LidarScan(0.0, pts_base, np.ones(n), np.zeros(n), np.zeros(n, np.uint16))
    blind = DepthImage(0.0, np.full_like(depth, np.nan))
    m = TargetLocator().process([Detection(box, 0.9)], blind, INFO, T_base_cam(), pose(), lidar=scan,
                                T_base_lidar=np.eye(4))
    assert m is not None and m.source == "lidar"
    assert np.linalg.norm(m.position_world_m - world_centre(centre, pose())) < 0.1


def test_no_confident_detection_gives_none():
    depth, box, _ = husky_face_on(5.0)
    assert TargetLocator().process([Detection(box, 0.1)], DepthImage(0.0, depth), INFO, T_base_cam(),
                                   pose()) is None
    assert TargetLocator().process([], DepthImage(0.0, depth), INFO, T_base_cam(), pose()) is None


def test_bad_input_raises():
    depth, box, _ = husky_face_on(5.0)
    with pytest.raises(InputError, match="depth"):
        TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, depth[:100]), INFO, T_base_cam(), pose())
    with pytest.raises(InputError, match="T_base_cam"):
        TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO, np.eye(3), pose())


def test_nearest_dominant_cluster_prefers_the_near_big_group():
    r = np.r_[np.full(5, 2.0), np.full(50, 5.0) + np.linspace(0, 0.3, 50), np.full(40, 11.0)]
    keep = nearest_dominant_cluster(r, 0.35, 0.25)
    assert set(keep) == set(range(5, 55))


@pytest.mark.parametrize("dist", [2.0, 5.0, 7.5])
def test_a_box_on_something_taller_than_the_target_gives_none(dist):
    # Blocks are 0.5-1.4 m tall; the Husky 0.41 m. A steady false box on a 0.69 m block
    # must not become a fix, while the Husky itself (above) still is one.
    depth, box = ray_depth(dist, 0.6, 0.69)
    assert TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO, T_base_cam(), pose()) is None
    # The check can be switched off.
    assert locator(max_height_margin_m=None).process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO,
                                                     T_base_cam(), pose()) is not None


@pytest.mark.parametrize("dist", [2.0, 5.0, 7.5])
def test_the_husky_passes_the_height_check_with_depth_noise(dist):
    # The simulator's depth noise (sigma 0.01 m at 1 m, growing with depth squared: 0.56 m at
    # 7.5 m) scatters the face's points along their rays; the rays are nearly level, so their
    # heights above the fitted floor move by millimetres and the Husky still passes.
    rng = np.random.default_rng(3)
    depth, box, centre = husky_face_on(dist)
    noisy = (depth * (1.0 + 0.01 * depth * rng.standard_normal(depth.shape))).astype(np.float32)
    m = TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, noisy), INFO, T_base_cam(), pose())
    assert m is not None


def test_a_box_on_the_low_part_of_a_wall_gives_none() -> None:
    """A false box on the bottom 0.35 m of a 1.5 m wall 1.2 m away: its own points are no taller than the Husky, but the wall goes on above the box at the same
    depth, so it is not the target. The Husky with the far wall behind it still is."""
    depth, _ = ray_depth(1.2, 3.0, 1.5)
    v = np.arange(INFO.height)
    z_row = CAM_HEIGHT_M - (v - INFO.cy) / INFO.fy * 1.2  # height of each image row on the wall
    rows = np.nonzero((z_row >= 0.05) & (z_row <= 0.35))[0]
    box = np.array([120.0, rows.min(), 200.0, rows.max() + 1])
    assert TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO, T_base_cam(), pose()) is None
    assert locator(max_height_margin_m=None).process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO,
                                                     T_base_cam(), pose()) is not None
    depth, box, _ = husky_face_on(2.0)
    assert TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO, T_base_cam(), pose()) is not None


@pytest.mark.parametrize("dist", [0.7, 1.5, 4.0])
def test_a_small_box_in_the_middle_of_a_block_face_gives_none(dist: float) -> None:
    """A box on a dark patch of a 0.69 m block's texture, 0.13 x 0.07 m at 0.7 m, 0.35-0.40 m above the floor. The height checks pass such
    a box (its points and the rows above it are lower than the Husky plus 0.1 m); its size at
    that depth does not, while the Husky partly hidden behind a block's edge (0.25 m of it
    showing, full height) still gives a fix."""
    depth, _ = ray_depth(dist, 0.6, 0.69)
    v, u = np.arange(INFO.height), np.arange(INFO.width)
    z_row = CAM_HEIGHT_M - (v - INFO.cy) / INFO.fy * dist
    y_col = -(u - INFO.cx) / INFO.fx * dist
    rows, cols = np.nonzero((z_row >= 0.33) & (z_row <= 0.40))[0], np.nonzero(np.abs(y_col) <= 0.065)[0]
    box = np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], float)
    assert TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO, T_base_cam(), pose()) is None
    assert locator(min_box_extent_m=None).process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO,
                                                  T_base_cam(), pose()) is not None
    # The Husky 1 m further on, all but its left 0.25 m hidden behind a block (0.6 m tall),
    # boxed tightly on what shows: narrow but full height, so it still gives a fix.
    edge_m = (0.505 - 0.25) * dist / (dist + 1.0)  # the block's edge on the ray to y = 0.255 m
    depth, box, _ = husky_face_on(dist + 1.0, occluder=(dist, -1.5, edge_m, 0.6))
    rows = slice(int(box[1]) + 4, int(box[3]) - 4)
    cols = np.nonzero((np.abs(depth[rows] - (dist + 1.0)) < 0.01).any(axis=0))[0]
    narrow = np.array([cols.min(), box[1], cols.max() + 1, box[3]], float)
    m = TargetLocator().process([Detection(narrow, 0.9)], DepthImage(0.0, depth), INFO, T_base_cam(), pose())
    assert m is not None and abs(m.surface_centroid_world_m[0] - (0.2 + dist + 1.0)) < 0.05


def test_a_box_whose_points_all_lie_low_gives_none() -> None:
    """A box on the bottom 0.21 m of the arena's 1.5 m wall,
    0.9 m away, seen obliquely. Its size is the Husky's and the rows above it reach only
    0.56 m, so the height checks pass it; but nothing hides the Husky's top (0.41 m) from a
    camera at 0.34 m, and these points reach 0.21 m. The Husky itself still gives a fix."""
    depth, _ = ray_depth(0.9, 3.0, 1.5)
    v = np.arange(INFO.height)
    z_row = CAM_HEIGHT_M - (v - INFO.cy) / INFO.fy * 0.9
    rows = np.nonzero((z_row >= 0.0) & (z_row <= 0.21))[0]
    box = np.array([60.0, rows.min(), 160.0, rows.max() + 1])
    assert TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO, T_base_cam(), pose()) is None
    assert locator(min_top_fraction=None).process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO,
                                                  T_base_cam(), pose()) is not None
    for dist in (0.9, 3.0, 7.5):
        depth, box, _ = husky_face_on(dist)
        assert TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO, T_base_cam(),
                                       pose()) is not None


def test_a_box_cut_by_the_side_border_is_trusted_little_across_the_ray() -> None:
    """The same Husky, its box once inside the image and once reaching the left border (the
    target leaving the view): the cut fix's std across the ray is at least the configured
    0.8 m (its points may be the near part of the target only), along the ray it is as
    before, and the uncut fix keeps its small across-ray std (0.04 m + 0.5 % of range)."""
    depth, box, _ = husky_face_on(3.0)
    p = pose()
    whole = TargetLocator().process([Detection(box, 0.9)], DepthImage(0.0, depth), INFO, T_base_cam(), p)
    cut_box = box.copy()
    cut_box[0] = 0.0
    cut = TargetLocator().process([Detection(cut_box, 0.9)], DepthImage(0.0, depth), INFO, T_base_cam(), p)
    assert whole is not None and cut is not None

    def stds(m):  # along (world x: the camera looks along x) and across (world y) the ray
        return np.sqrt(m.covariance[0, 0]), np.sqrt(m.covariance[1, 1])

    along_whole, across_whole = stds(whole)
    along_cut, across_cut = stds(cut)
    assert across_whole < 0.1
    assert across_cut >= 0.79  # the ray is a few degrees off world x, so a little less than 0.8 on y
    assert along_cut == pytest.approx(along_whole, abs=0.02)
