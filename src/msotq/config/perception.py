"""Perception settings: the detector, the depth-centroid target locator, the target tracker and
the LiDAR follower. Evidence behind tuned values: docs/decisions/perception-*.md."""

from __future__ import annotations

from typing import Optional

from pydantic import Field

from msotq.config.base import Section


class DetectorConfig(Section):
    model_path: Optional[str] = Field(None, description="The ONNX model; None: the shipped yolov4_tiny_husky.onnx.")
    darknet_cfg: Optional[str] = Field(None, description="A user's darknet .cfg, loaded through OpenCV dnn.")
    darknet_weights: Optional[str] = Field(None, description="The darknet .weights that go with `darknet_cfg`.")
    imgsz: int = Field(320, ge=32, description="Input size in px for darknet models without width/height in [net].")
    score_threshold: float = Field(0.55, ge=0, le=1, description=(
        "The operating threshold: the lowest on a 0.05 grid at which no Husky-free validation frame "
        "gets a box with the shipped model (docs/detector.md); AP is computed at 0.001."))
    nms_iou: float = Field(0.45, gt=0, le=1, description="IoU above which NMS drops the lower-scored box.")
    max_detections: int = Field(20, ge=1, description="Boxes kept per frame after NMS.")
    num_threads: int = Field(1, ge=1, description=(
        "onnxruntime intra-op threads: one, as the mission shares two cores with SLAM and the sim "
        "(docs/decisions/perception-detector-threads.md)."))


class TargetLocatorConfig(Section):
    min_score: float = Field(0.4, ge=0, le=1, description="Boxes scoring lower are ignored.")
    box_shrink: float = Field(0.1, ge=0, lt=0.5, description=(
        "Fraction cut off each side of the box, whose edges hold background."))
    base_height_m: float = Field(0.30, gt=0, description="The A1 trunk above the ground: the ground prior.")
    ground_clearance_m: float = Field(0.06, ge=0, description="Points lower than this above the ground are ground.")
    cluster_gap_m: float = Field(0.35, gt=0, description="A larger jump in sorted depth starts a new cluster.")
    dominant_fraction: float = Field(0.25, gt=0, le=1, description=(
        "The nearest depth cluster holding this share of the points is the target."))
    min_points: int = Field(8, ge=1, description="Fewer points in the box give no fix.")
    surface_to_centre_m: float = Field(0.31, ge=0, description=(
        "Visible-surface offset along the ray for a box cut by the image border: the median of "
        "(L·W/2) / (W·|cos θ| + L·|sin θ|) over uniform headings for the Husky."))
    target_length_m: float = Field(1.01, gt=0, description="The target's length (the Husky's URDF).")
    target_width_m: float = Field(0.69, gt=0, description="The target's width (the Husky's URDF).")
    target_height_m: float = Field(0.41, gt=0, description="The target's height (the Husky's URDF).")
    max_height_margin_m: float | None = Field(0.10, ge=0, description=(
        "No fix when the object's points (95th percentile), or the same surface above the box, stand "
        "higher than the target plus this (docs/decisions/perception-taller-than-target.md); None: no check."))
    min_box_extent_m: float | None = Field(0.3, gt=0, description=(
        "No fix from a box off the image border whose width and height at the object's depth are both "
        "under this (docs/decisions/perception-min-box-extent.md); None: no check."))
    min_top_fraction: float | None = Field(0.6, gt=0, le=1, description=(
        "No fix from a box off the image's top border whose points (95th percentile) stay under this "
        "share of the target's height (docs/decisions/perception-top-band.md); None: no check."))
    max_range_m: float = Field(15.0, gt=0, description="Depth and LiDAR points farther than this are ignored.")
    border_cut_sigma_m: float | None = Field(0.8, gt=0, description=(
        "The least across-ray std of a fix from a box cut by the image's side border "
        "(docs/decisions/perception-border-cut-sigma.md); None: no floor."))


class TrackerConfig(Section):
    lost_after_s: float = Field(3.0, gt=0, description="PREDICTED for less than this without a fix, then LOST.")
    gate_chi2: float = Field(11.34, gt=0, description="The χ² gate on a fix: 3 dof, 99 %.")
    accel_noise_mps2: float = Field(1.0, gt=0, description="White-acceleration process noise.")
    measurement_noise_m: float = Field(0.15, gt=0, description="The least std of a fix, per axis.")
    init_velocity_std_mps: float = Field(1.0, gt=0, description="A new track's velocity std, per axis.")
    confirm_fixes: int = Field(3, ge=1, description=(
        "Mutually consistent fixes a new track needs, so that one false box never moves the target "
        "(3 cost 0.2 s at 10 Hz)."))
    confirm_max_gap_s: float = Field(0.5, gt=0, description="The most time between two confirming fixes.")
    confirm_after_s: float = Field(1.0, ge=0, description="A track unseen this long needs confirming again.")
    max_speed_mps: float = Field(1.5, gt=0, description=(
        "The track's speed cap, above the Husky's 1 m/s: faster comes from biased fixes "
        "(docs/decisions/perception-tracker-max-speed.md)."))
    ambiguity_margin_m: float = Field(0.5, ge=0, description=(
        "Of two candidates in the gate, the nearer to the prediction is the target only if the other lies this much "
        "farther; else no fix, the track coasts (docs/decisions/perception-identity.md)."))
    camera_candidates: int = Field(3, ge=1, description=(
        "Detection boxes, best score first, located per frame for the gate to choose the track's from."))
    appearance_min_similarity: float = Field(0.5, ge=0, le=1, description=(
        "A box whose colour histogram's Bhattacharyya coefficient to the track's is below this is not the target, "
        "once the track's histogram is learnt (docs/decisions/perception-identity.md)."))
    appearance_margin: float = Field(0.15, ge=0, le=1, description=(
        "Two ambiguous boxes: the one more like the track by this coefficient margin is the target."))
    appearance_learn_fixes: int = Field(5, ge=1, description=(
        "Confident fixes (unambiguous, camera, VISIBLE) before the track's histogram is used."))
    appearance_rate: float = Field(0.1, gt=0, le=1, description=(
        "Weight of a confident fix's histogram in the track's running one."))
    rival_forget_s: float = Field(5.0, ge=0, description=(
        "A look-alike seen while the track had a fix elsewhere is a rival: fixes on it never feed the track, "
        "until this long after it was last seen so (past LOST, 3 s); 0 keeps no rivals "
        "(docs/decisions/perception-rivals.md)."))
    rival_min_separation_m: float = Field(1.2, gt=0, description=(
        "How far from the track's fix another candidate must lie, the same tick, to be a rival: twice the "
        "target's half diagonal, so two fixes on one object never make it its own rival."))
    rival_claim_radius_m: float = Field(0.9, gt=0, description=(
        "A fix within this of a rival's prediction (and in its χ² gate) is the rival's: the LiDAR follower's gate "
        "radius, so a rival coasting unseen never claims the far side of the arena."))
    max_rivals: int = Field(4, ge=0, description="Rivals kept at once; the one unseen longest goes first.")


class LidarFollowConfig(Section):
    """`msotq.perception.lidar_follow`: the track carried on LiDAR while the camera misses it."""

    enabled: bool = Field(True, description="Whether the LiDAR carries the track while the camera misses it.")
    gate_radius_m: float = Field(0.9, gt=0, description=(
        "Candidates lie this near the track's prediction: the Husky's 0.6 m half diagonal plus 0.3 m of "
        "prediction error."))
    min_points: int = Field(8, ge=1, description="Fewer points give no fix.")
    min_height_m: float = Field(0.10, ge=0, description="Points lower than this above the floor are floor returns.")
    height_margin_m: float = Field(0.10, ge=0, description="Points this far above the target's height are not the target.")
    sigma_m: float = Field(0.20, gt=0, description=(
        "A fix's std per axis: the visible-surface offset varies with heading."))
    occlusion_anchor: bool = Field(True, description=(
        "Anchor a part-hidden object's fix on its own free edge, or else widen its across-ray sigma "
        "(docs/decisions/perception-occlusion-anchor.md); False: the plain median."))
    edge_window_deg: float = Field(1.0, gt=0, description=(
        "Azimuth window past an edge whose beams decide if the edge is the object's own (sweep steps 0.35°)."))
    edge_depth_gap_m: float = Field(0.3, gt=0, description=(
        "An edge is the object's own when no beam in the window sees anything nearer than it plus this."))
    anchor_min_speed_mps: float = Field(0.3, ge=0, description=(
        "The least track speed whose heading gives the target's width across the ray for anchoring."))
    static_columns: bool = Field(True, description=(
        "A point under a mapped cell above the target's height is static too, a block the track's "
        "exclusion zone keeps out of the map below (docs/decisions/perception-static-columns.md); "
        "False: only the point's own cell."))
    floor_cells_static: bool = Field(False, description=(
        "Whether map cells reaching down to the floor's clearance count as static; they hold ground hits "
        "(docs/decisions/perception-floor-cells.md)."))
    min_top_fraction: float | None = Field(0.6, gt=0, le=1, description=(
        "No fix from an object whose points all lie under this share of the target's height where a "
        "LiDAR ring must hit that band (docs/decisions/perception-top-band.md); None: no check."))
    search_enabled: bool = Field(True, description=(
        "Search the sweep around where the target was last seen for a track without fixes "
        "(docs/decisions/perception-search-reach.md)."))
    search_after_s: float = Field(1.0, ge=0, description=(
        "The search starts once a PREDICTED track has had no fix this long, not only at LOST "
        "(docs/decisions/perception-search-after.md)."))
    search_speed_mps: float = Field(1.0, gt=0, description=(
        "The target's top speed: the search reaches this far per second since it was last seen."))
    search_radius_m: float = Field(8.0, gt=0, description="The most the search reaches from where it was last seen.")
    search_cell_m: float = Field(0.2, gt=0, description="The clusters' cells: the OctoMap's resolution.")
    search_top_above_m: float = Field(0.03, ge=0, description=(
        "A cluster's top lies at most this above the target's height: the Husky's top reads under it and "
        "a 0.5 m block's over it within `search_max_range_m` (docs/decisions/perception-search-top.md)."))
    search_top_below_m: float = Field(0.15, ge=0, description=(
        "A cluster's top lies at most this below the target's height, which keeps fragments out."))
    search_max_range_m: float = Field(5.0, gt=0, description=(
        "The search's range from the sensor, within which the 16 rings tell the Husky's top from a block's."))
    search_max_static_fraction: float = Field(0.5, ge=0, le=1, description=(
        "The most of a candidate in cells the map held before this sweep: the target moves and stays "
        "out of the map."))


class PerceptionConfig(Section):
    detector: DetectorConfig = Field(DetectorConfig(), description="YOLOv4-tiny through ONNX Runtime.")
    target: TargetLocatorConfig = Field(TargetLocatorConfig(), description="The target's position from the depth "
                                                                           "points in its box.")
    tracker: TrackerConfig = Field(TrackerConfig(), description="The Kalman tracker that keeps the target through "
                                                                "occlusion.")
    lidar_follow: LidarFollowConfig = Field(LidarFollowConfig(), description="The LiDAR follower and search while "
                                                                             "the camera has no fix.")
