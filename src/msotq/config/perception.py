"""Perception settings: the detector, the depth-centroid target locator and the target tracker."""

from __future__ import annotations

from typing import Optional

from pydantic import Field

from msotq.config.base import Section


class DetectorConfig(Section):
    model_path: Optional[str] = None  # None: the shipped yolov4_tiny_husky.onnx
    darknet_cfg: Optional[str] = None  # a user's darknet model, loaded through OpenCV dnn
    darknet_weights: Optional[str] = None
    imgsz: int = Field(320, ge=32)  # darknet models without width/height in [net] only
    # The operating threshold: the lowest on a 0.05 grid at which no Husky-free validation frame
    # of the mission worlds (137, the val splits of the training folders) gets a box with the
    # shipped model; it costs recall mainly at 8-12 m (docs/detector.md). AP is computed at 0.001.
    score_threshold: float = Field(0.55, ge=0, le=1)
    nms_iou: float = Field(0.45, gt=0, le=1)
    max_detections: int = Field(20, ge=1)
    # onnxruntime intra-op threads. One: bench.detector measured 4.4 ms wall / 4.4 ms CPU per
    # frame on one thread against 3.3 ms wall / 7.3 ms CPU on two (load 2.1), and two were
    # twice as slow as one on a loaded machine; the mission shares two cores with SLAM and sim.
    num_threads: int = Field(1, ge=1)


class TargetLocatorConfig(Section):
    min_score: float = Field(0.4, ge=0, le=1)
    box_shrink: float = Field(0.1, ge=0, lt=0.5)  # fraction cut off each side: box edges hold background
    base_height_m: float = Field(0.30, gt=0)  # the A1 trunk above the ground: the ground prior
    ground_clearance_m: float = Field(0.06, ge=0)  # points lower than this above the ground are ground
    cluster_gap_m: float = Field(0.35, gt=0)  # a larger jump in sorted depth starts a new cluster
    dominant_fraction: float = Field(0.25, gt=0, le=1)  # nearest cluster holding this share of points wins
    min_points: int = Field(8, ge=1)
    # Visible-surface bias: the points lie on the near faces, in front of the centre. For a
    # L × W footprint seen at heading θ the mean offset of the visible faces along the ray is
    # (L·W/2) / (W·|cos θ| + L·|sin θ|): 0.28–0.505 m for the Husky (its URDF). The
    # denominator is the apparent width, measured from the box; where the box is cut by the
    # image border, the median over uniform headings (0.31 m) is used instead.
    surface_to_centre_m: float = Field(0.31, ge=0)
    target_length_m: float = Field(1.01, gt=0)
    target_width_m: float = Field(0.69, gt=0)
    target_height_m: float = Field(0.41, gt=0)
    # No fix when the object's points (95th percentile) stand higher than the target's height
    # plus this, or the same surface goes on above the box that high (a false box on a block
    # or a wall); the LiDAR follower refuses unmapped points that tall too. None: no checks.
    max_height_margin_m: float | None = Field(0.10, ge=0)
    # No fix from a box whose width and height, at the object's depth, are both under this: a
    # Husky-like patch in a block's texture (sweep seed 7, 2026-12-13: a 0.13 x 0.07 m box in
    # the middle of a 0.69 m block's face). The Husky's box is 0.69-1.2 x 0.41 m; hidden in
    # part, it keeps one of them unless a block covers all but a corner. Boxes touching the
    # image border are exempt (their extent is cut). None: no check.
    min_box_extent_m: float | None = Field(0.3, gt=0)
    # No fix when the object's points (95th percentile of their heights) do not reach this
    # share of the target's height: nothing hides the Husky's top from a camera at 0.34 m, so a
    # box whose points all lie low is something else (sweep seed 8, 2026-12-14: a box on the
    # bottom 0.21 m of the arena's wall, 0.9 m away). Boxes touching the image's top border are
    # exempt. None: no check.
    min_top_fraction: float | None = Field(0.6, gt=0, le=1)
    max_range_m: float = Field(15.0, gt=0)
    # A box cut by the image's left or right border holds only part of the target, and the
    # visible points' median lies off its centre across the ray, toward the image's middle:
    # by (1 - f) W / 2 for a visible share f of the apparent width W (0.69-1.2 m), so up to
    # 0.6 m, RMS 0.35 m for f uniform. The error persists: while the target drives out of
    # the view its visible part stays at the border ray, so the fixes of one exit (about 5 at
    # 10 Hz) share it, and the filter, which takes them as independent, needs 0.35 * sqrt(5)
    # = 0.8 m. Such a fix's across-ray std is at least this, so that a target leaving the
    # view does not stall or bend the track's velocity (sweep seed 7, 2026-12-13: the last
    # fixes turned it 60° off and the search went the wrong way). None: no floor.
    border_cut_sigma_m: float | None = Field(0.8, gt=0)


class TrackerConfig(Section):
    lost_after_s: float = Field(3.0, gt=0)  # PREDICTED for less than this, then LOST
    gate_chi2: float = Field(11.34, gt=0)  # 3 dof, 99 %
    accel_noise_mps2: float = Field(1.0, gt=0)  # white-acceleration process noise
    measurement_noise_m: float = Field(0.15, gt=0)
    init_velocity_std_mps: float = Field(1.0, gt=0)
    # A new track (first sight, after the track went stale, or a fix outside its gate) needs
    # this many mutually consistent fixes, each within confirm_max_gap_s of the previous one:
    # one false box must not move the target (at 10 Hz detection, 3 fixes cost 0.2 s).
    confirm_fixes: int = Field(3, ge=1)
    confirm_max_gap_s: float = Field(0.5, gt=0)
    confirm_after_s: float = Field(1.0, ge=0)  # a track unseen this long needs confirming again
    # The target is a ground robot (the Husky drives at up to 1 m/s). A faster track comes
    # from biased fixes, such as a box cut by the image edge whose depth points fall on the
    # wall behind, and carries the prediction off: a closed-loop run (2026-12-13, seed 10)
    # predicted its lost target 2 m on in 1 s, through the arena's wall.
    max_speed_mps: float = Field(1.5, gt=0)


class LidarFollowConfig(Section):
    """`msotq.perception.lidar_follow`: the track carried on LiDAR while the camera misses it."""

    enabled: bool = True
    # Candidates lie this near the track's prediction (the Husky's 0.6 m half diagonal plus
    # a prediction error of 0.3 m: 10 Hz fixes of a target at under 1.5 m/s).
    gate_radius_m: float = Field(0.9, gt=0)
    min_points: int = Field(8, ge=1)
    min_height_m: float = Field(0.10, ge=0)  # above the floor: below is floor returns
    height_margin_m: float = Field(0.10, ge=0)  # above the target's height
    sigma_m: float = Field(0.20, gt=0)  # per axis: the visible-surface offset varies with heading
    # A target that drives behind a block is seen in part, and the median of its visible part
    # lies off its centre across the ray, toward that part: by 0.4-0.5 m before the last of it
    # goes (endurance run at e5aad64, 2026-12-24, a replay: its three losses, each at 4-5 m,
    # as a block's corner hid the Husky; the fixes bent the track's velocity, and it was 1 m
    # off 1.7-2.1 s after the last one). An edge of the object is its own when the beams just
    # past it, within `edge_window_deg` in azimuth (the sweep's 1024 steps lie 0.35° apart),
    # see nothing above the floor nearer than the edge plus `edge_depth_gap_m`. With one edge
    # its own and the other hidden, the fix is anchored on the free edge: the centre lies half
    # the target's width across the ray from it, that width taken at the heading of the
    # track's velocity (at `anchor_min_speed_mps` or more). Else (no heading, or both edges
    # hidden) the median stays and its across-ray sigma grows to half of what may be missing:
    # the target's diagonal less the width seen. False: the plain median.
    occlusion_anchor: bool = True
    edge_window_deg: float = Field(1.0, gt=0)
    edge_depth_gap_m: float = Field(0.3, gt=0)
    anchor_min_speed_mps: float = Field(0.3, ge=0)
    # A candidate point under a cell the map holds occupied above the target's height (the
    # cell above the one holding target height + `target.max_height_margin_m`) is static too:
    # the lower face of a block the map holds only above the track's exclusion zone
    # (`mission.target_map_exclusion_top_margin_m` says why). False: only the point's own cell.
    static_columns: bool = True
    # The map's cells that reach down to within `target.ground_clearance_m` of the floor under
    # the pose estimate are not static: they hold the ground's hits, and with the pose's z a
    # few centimetres low, the target's lowest points fall in them. The endurance run at
    # dbae162 (2026-12-24, a replay) lost the Husky at 59.2 s so: the pose 6 cm low, 47-282 of
    # its 230-420 points a sweep, 0.10-0.16 m above the floor, read static, and the fringe
    # rule above dropped almost all the rest. A block's low points there still go with the
    # fringe of its cells above. True: every occupied cell is static.
    floor_cells_static: bool = False
    # No fix from an object whose points all lie under this share of the target's height,
    # where the LiDAR's rings must hit that band (`LidarTargetFollower._target_points`: the
    # band spans a ring spacing, `sim.lidar`'s vertical field over its beams, as seen from the
    # sensor). As the camera's `target.min_top_fraction`. None: no check.
    min_top_fraction: float | None = Field(0.6, gt=0, le=1)
    # The search for a LOST track (`LidarTargetFollower.search`). It looks where the target
    # can have got to since it was last seen: within `gate_radius_m` of the last seen
    # position plus `search_speed_mps` (the Husky's top speed) times the time since, never
    # more than `search_radius_m`. Not around the track's prediction: a LOST track stands
    # where the filter carried it for `tracker.lost_after_s`, and a velocity bent by the last
    # fixes carried it 4.6-6.3 m from the Husky (sweep seeds 4 and 5, 2026-12-23: the search, 4 m
    # around that place, never took in the Husky 3-5 m from the A1).
    search_enabled: bool = True
    # It starts once a PREDICTED track has had no fix this long, not only at LOST. From
    # `tracker.confirm_after_s` on, any fix starts a tentative track that needs three
    # consistent ones, so a search fix never moves a live track in one step.
    search_after_s: float = Field(1.0, ge=0)
    search_speed_mps: float = Field(1.0, gt=0)
    search_radius_m: float = Field(8.0, gt=0)
    search_cell_m: float = Field(0.2, gt=0)  # the clusters' cells: the OctoMap's resolution
    # A cluster's highest point within these of the target's height. The 16 rings lie 2° apart,
    # at ±1° about the LiDAR's 0.43 m height: at range d the ring above it passes 0.43 +
    # 0.0175 d, over the 0.41 m Husky, and hits a block of the world's lowest, 0.5 m, out to
    # 4 m (0.52 m to 5 m), while the ring below passes under both tops. So, with 3 cm for the
    # pose's pitch error, the Husky's top reads under 0.44 m and a 0.5 m block's over it
    # within `search_max_range_m`; the lower bound keeps fragments out.
    search_top_above_m: float = Field(0.03, ge=0)
    search_top_below_m: float = Field(0.15, ge=0)
    search_max_range_m: float = Field(5.0, gt=0)
    # Most of a candidate is where the map held nothing before this sweep: the target moves,
    # and its points are kept out of the map (`Mission`), the world's stay.
    search_max_static_fraction: float = Field(0.5, ge=0, le=1)


class PerceptionConfig(Section):
    detector: DetectorConfig = DetectorConfig()
    target: TargetLocatorConfig = TargetLocatorConfig()
    tracker: TrackerConfig = TrackerConfig()
    lidar_follow: LidarFollowConfig = LidarFollowConfig()
