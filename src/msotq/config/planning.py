"""Planner (OctoMap, peacock library, S = M ∘ D, recovery) and velocity-MPC settings.

Defaults follow TROT-Q (shared/REFERENCES.md) where it has a figure; docs/decisions/planning-*.md
and control-*.md hold the evidence behind our own choices.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from msotq.config.base import Section


class OccupancyConfig(Section):
    resolution_m: float = Field(0.2, ge=0.05, le=0.5, description="Map cell size, m (TROT-Q: 0.2 m).")
    prob_hit: float = Field(0.9, gt=0.5, lt=1.0, description="OctoMap hit probability (TROT-Q: 0.9).")
    prob_miss: float = Field(0.4, gt=0.0, lt=0.5, description="OctoMap miss probability (TROT-Q: 0.4).")
    clamping_thres_max: float = Field(
        0.971, gt=0.5, lt=1.0, description="OctoMap's upper clamp on a cell's probability: a person who stood still "
        "is free again after ceil(logit(this) / -logit(prob_miss)) free rays (docs/decisions/planning-occupancy-clearing.md).")
    max_range_m: float = Field(
        8.0, gt=0.5, description="Rays are cut here, m: cheaper than 12 m per insertion and knows as much of the "
        "floor near the path (docs/decisions/planning-occupancy-range.md).")
    merge_endpoints: bool = Field(
        True, description="Merge ray ends in one map cell into their centroid before insertion: fewer rays, "
        "every hit in the cell it would have hit.")
    bounds_min_m: tuple[float, float, float] = Field(
        (-12.0, -12.0, -0.4), description="Lower corner of the query cache's world box, m (the arena plus a margin).")
    bounds_max_m: tuple[float, float, float] = Field(
        (12.0, 12.0, 1.2), description="Upper corner of the query cache's world box, m.")
    ground_z_m: float = Field(0.0, description="Nominal floor height in the world frame, m.")
    step_height_m: float = Field(0.15, gt=0.0, description="The step height the A1 can walk over, m.")
    body_height_m: float = Field(0.45, gt=0.0, description="Height above the floor that must be free for the body, m.")
    clearance_cap_m: float = Field(
        2.0, gt=0.0, description="Cap of the clearance field, m (the planner scores up to 0.6 m), so that a refresh "
        "recomputes it only near changed obstacles.")
    footprint_radius_m: float = Field(
        0.25, ge=0.0, description="Columns within this of the estimated base, m, are marked free with floor under "
        "the feet, which the LiDAR cannot see; 0 turns it off (docs/decisions/planning-footprint-clearing.md).")
    lazy_inner_updates: bool = Field(
        True, description="Insert with OctoMap's lazy_eval: inner nodes wait for `prune` / `write_bt`, queries "
        "read leaves.")
    prune_every_updates: int = Field(
        200, ge=1, description="Insertions between full prune passes (about 0.15 s of Python each).")


class PeacockConfig(Section):
    speed_classes_mps: tuple[float, ...] = Field(
        (0.3, 0.5, 0.8, 1.0, 1.5), description="Forward speed rows of the library (s = 0), m/s, up to the A1's "
                                               "1.5 m/s.")
    lateral_rows_mps: tuple[tuple[float, float], ...] = Field(
        ((0.5, 0.25), (0.5, -0.25)), description="Side-stepping rows as body (v, s), m/s, facing the path's "
        "heading less atan2(s, v).")
    max_heading_deg: float = Field(90.0, gt=0.0, le=180.0, description="Columns end at headings from -this to +this, deg.")
    heading_step_deg: float = Field(5.0, gt=0.0, description="End-heading step between columns, deg (TROT-Q: 37 at 5°).")
    duration_s: float = Field(3.5, gt=0.0, description="Trajectory duration, s (TROT-Q: 0.5 m/s over 3.5 s).")
    sample_dt_s: float = Field(0.1, gt=0.0, description="Time between trajectory samples, s.")
    initial_yaw_rate_classes_radps: tuple[float, ...] = Field(
        (0.0,), description="One library per initial yaw rate, rad/s, TRACK scoring the one nearest the ω command; "
        "only the straight start by default (docs/decisions/planning-initial-yaw-rate.md).")

    @model_validator(mode="after")
    def _has_a_straight_start(self) -> "PeacockConfig":
        if 0.0 not in self.initial_yaw_rate_classes_radps:
            raise ValueError("initial_yaw_rate_classes_radps: expected 0.0 among the classes")
        return self


class ScoringConfig(Section):
    robot_radius_m: float = Field(0.3, gt=0.0, description="Footprint cylinder radius, m (TROT-Q's 0.25 m plus a margin).")
    footprint_offsets_m: tuple[float, ...] = Field(
        (-0.2, 0.1), description="Body-frame x offsets, m, of extra robot_radius_m discs checked along trajectories: "
        "the A1 spans x -0.35..+0.23 m, so one disc at the base leaves its rear outside.")
    clearance_good_m: float = Field(0.6, gt=0.0, description="Clearance beyond this scores fully, m.")
    check_from_fraction: float = Field(
        0.0, ge=0.0, lt=1.0, description="Fraction of a trajectory's time before which samples go unchecked "
        "(TROT-Q checks 0.4T..T; we check all).")
    unknown_sample_weight: float = Field(
        0.09 / 0.11, ge=0.0, le=1.0, description="Weight of an unknown sample in M (TROT-Q: 0.09 against 0.11).")
    unknown_end_weight: float = Field(
        0.8, ge=0.0, le=1.0, description="M is scaled by this for an unknown end point (TROT-Q counts it occupied, "
        "which never lets the fast rows win).")
    unknown_stop_margin_m: float = Field(
        0.3, ge=0.0, description="Margin, m, added to the stopping distance that an unseen sample beyond the blind "
        "radius must lie beyond, else the trajectory is invalid.")
    reaction_time_s: float = Field(
        0.5, ge=0.0, description="Reaction time in that stopping distance, s (the trot's 0.5-1 s rise time).")
    sensor_blind_radius_m: float = Field(0.6, ge=0.0, description="The LiDAR cannot see the body band this close, m.")
    target_prediction_s: float = Field(
        3.5, ge=0.0, description="D aims at the target's position this far ahead at its tracked velocity, s, so that "
        "a target driving away is followed at speed.")
    target_speed_cap_mps: float = Field(2.0, ge=0.0, description="A tracker velocity above this is not trusted, m/s.")
    window_s: float = Field(0.5, gt=0.0, description="Dynamic window: velocities reachable within this from the current ones, s.")
    max_accel_mps2: float = Field(1.0, gt=0.0, description="Linear acceleration of the dynamic window, m/s².")
    max_yaw_accel_radps2: float = Field(2.0, gt=0.0, description="Yaw acceleration of the dynamic window, rad/s².")
    window_change_penalty: float = Field(
        0.2, ge=0.0, le=1.0, description="The window factor is 1 - this × the velocity change "
        "(docs/decisions/planning-window-penalty.md).")
    lateral_row_weight: float = Field(
        0.85, ge=0.0, le=1.0, description="M of the side-stepping rows is scaled by this: the A1 tracks them worse "
        "than forward rows, so they win where they help, not by default.")
    distance_gain: float = Field(10.0, gt=0.0, description="D = gain / distance^exponent (TROT-Q: 10).")
    distance_exponent: float = Field(1.0, gt=0.0, description="The exponent of distance in D (TROT-Q: 1).")
    distance_floor_m: float = Field(0.1, gt=0.0, description="Distance floor in D, m, capping it where an end point meets the goal.")
    following_distance_m: float = Field(1.5, gt=0.0, description="Stop within this of the target, m (TROT-Q: 1.5 m).")
    face_target_deg: float = Field(
        20.0, ge=0.0, description="Stopped at the following distance, turn in place to face a target this far off "
        "the heading, deg (docs/decisions/planning-face-target.md).")
    face_target_yaw_rate_radps: float = Field(
        0.6, gt=0.0, description="Yaw rate of that turn (and of GIVE_WAY's turn toward the target), rad/s.")
    turn_in_place_beyond_deg: float = Field(
        60.0, gt=0.0, le=180.0, description="TRACK turns in place toward a goal farther off the heading than this, "
        "deg: outside the camera's ±43° (docs/decisions/planning-turn-in-place.md).")
    turn_in_place_until_deg: float | None = Field(
        40.0, ge=0.0, le=180.0, description="Once turning in place, go on until the goal is within this, deg "
        "(None: until within turn_in_place_beyond_deg).")
    turn_in_place_yaw_rate_radps: float = Field(1.0, gt=0.0, description="Yaw rate of TRACK's turn in place, rad/s.")
    give_way_distance_m: float = Field(
        1.2, gt=0.0, description="Nearer than this the target drives at the robot, m: GIVE_WAY; above the Husky's "
        "own 1 m yield distance, so that the two never wait on each other.")
    give_way_release_m: float = Field(1.7, gt=0.0, description="GIVE_WAY goes on until the target is this far, m.")
    give_way_step_m: float = Field(1.0, gt=0.0, description="Length of each step aside, m (docs/decisions/planning-give-way.md).")
    give_way_speed_mps: float = Field(0.3, gt=0.0, description="Speed of that step, m/s: within the A1's 0.3 m/s sideways.")
    approach_decel_mps2: float = Field(
        0.5, gt=0.0, description="Deceleration assumed when approaching the target, m/s²: the trot's command ramp "
        "(docs/decisions/planning-approach-braking.md).")
    approach_reaction_s: float = Field(0.3, ge=0.0, description="Replanning delay assumed in that approach, s.")
    target_decel_mps2: float = Field(
        1.5, gt=0.0, description="How hard the target may brake, m/s² (the Husky route's 1.5 m/s²).")
    view_half_angle_deg: float = Field(
        30.0, ge=0.0, lt=90.0, description="D's view factor is full within this of the end heading, deg: inside the "
        "camera's ±43°.")
    view_min_factor: float = Field(0.5, ge=0.0, le=1.0, description="D's view factor at 90° off and beyond.")
    tie_tolerance: float = Field(0.01, ge=0.0, description="Scores within this of max S, relative, tie (toward straight).")
    known_fraction_min: float = Field(
        0.2, ge=0.0, le=1.0, description="Below this known fraction around the robot the map counts as empty: "
        "slowest row only.")
    carrot_lookahead_m: float | None = Field(
        5.25, gt=0.0, description="With the target behind an obstacle, TRACK aims at a carrot this far ahead on the "
        "A* path, m, and at least following_distance_m of path short of the target; D then favours the row that "
        "ends there, so this sets the speed round obstacles: 5.25 m is the 1.5 m/s row's reach. None: the median "
        "trajectory's reach, about 2 m, which the 0.56 m/s side-stepping rows end at "
        "(docs/decisions/planning-carrot-lookahead.md).")

    @model_validator(mode="after")
    def _give_way_inside_following(self) -> "ScoringConfig":
        if not self.give_way_distance_m < self.following_distance_m:
            raise ValueError(f"give_way_distance_m: expected less than following_distance_m "
                             f"({self.following_distance_m}), got {self.give_way_distance_m}")
        if not self.give_way_release_m > self.give_way_distance_m:
            raise ValueError(f"give_way_release_m: expected more than give_way_distance_m "
                             f"({self.give_way_distance_m}), got {self.give_way_release_m}")
        return self


class EscapeConfig(Section):
    """ESCAPE: every peacock trajectory is invalid (a dead end, a wall across the fan, the
    robot too close to an obstacle): back off, follow the A* path, or turn in place."""

    back_off_speed_mps: float = Field(0.2, gt=0.0, description="Speed straight back while inside the footprint margin, m/s.")
    back_off_distance_m: float = Field(0.5, gt=0.0, description="Length of a back-off or step-clear, m.")
    path_speed_mps: float = Field(0.3, gt=0.0, description="Speed along the A* path to the goal, m/s.")
    turn_first_rad: float = Field(1.0, gt=0.0, description="Turn in place first when the path leaves this far off the heading, rad.")
    yaw_rate_radps: float = Field(1.0, gt=0.0, description="Yaw rate of ESCAPE's turns in place, rad/s.")
    turn_clearance_margin_m: float = Field(
        0.15, ge=0.0, description="Below this clearance beyond the footprint, m, step away from the obstacle before "
        "any turn in place: the turn sweeps the feet (docs/decisions/planning-escape.md).")


class RecoveryConfig(Section):
    unknown_cell_cost: float = Field(3.0, ge=1.0, description="A* cost of an unknown cell, relative to a seen free one.")
    comfort_clearance_m: float | None = Field(
        0.45, gt=0.0, description="A* prefers cells with this much clearance, m (the footprint plus SEARCH's turning "
        "margin); None: no preference.")
    near_obstacle_cost: float = Field(2.0, ge=0.0, description="Extra A* cost per cell at most, below comfort_clearance_m.")
    arrival_radius_m: float = Field(0.6, gt=0.0, description="RECOVER has arrived within this of its goal, m.")
    lost_nearby_m: float = Field(
        1.2, ge=0.0, description="A target lost this near, m, is beside the robot out of view: scan where the robot "
        "stands, since walking there leads into it (docs/decisions/planning-recovery-goal.md).")
    goal: Literal["prediction", "last_seen"] = Field(
        "last_seen", description="Where RECOVER first goes: the tracker's prediction, or the track's last fix, nearer "
        "a target that turned before it was lost (docs/decisions/planning-recovery-goal.md).")
    search_yaw_rate_radps: float = Field(
        0.8, gt=0.0, description="Scan yaw rate, rad/s: a full scan takes 7.9 s (docs/decisions/planning-search.md).")
    search_turn_rad: float = Field(6.3, gt=0.0, description="Turn per scan, rad: a full turn.")
    path_speed_mps: float = Field(
        0.8, gt=0.0, description="Speed along the A* path on open floor, m/s, to catch up with a 1 m/s Husky "
        "(docs/decisions/planning-search.md).")
    path_speed_near_obstacle_mps: float = Field(
        0.4, gt=0.0, description="Speed along the A* path at comfort_clearance_m and below, m/s.")
    open_clearance_m: float = Field(1.0, gt=0.0, description="Clearance from which the floor counts as open, m.")
    min_heading_speed_factor: float = Field(
        0.25, gt=0.0, le=1.0, description="Path speed is scaled by cos of the heading error, at least this, so that "
        "the robot turns before it walks.")
    replan_period_s: float = Field(1.0, gt=0.0, description="A* replanning period, s.")
    max_search_rounds: int = Field(
        3, ge=1, description="Scans in all, each after the first pursue_step_m farther along the lost track, then "
        "`after_search`.")
    pursue_step_m: float = Field(3.0, gt=0.0, description="How far each round moves the goal on, m.")
    pursue_min_speed_mps: float = Field(
        0.1, ge=0.0, description="A target slower than this when lost, m/s, is searched for where it was only.")
    after_search: Literal["watch", "stop"] = Field(
        "watch", description="Once the rounds are used up: turn in place on until the target is seen again, or "
        "stand still.")
    watch_clearance_m: float | None = Field(
        1.5, gt=0.0, description="Before watching, a robot with less room than this about it, m, walks to the "
        "roomiest free cell within watch_radius_m; None: watch from where the search ended.")
    watch_radius_m: float = Field(4.0, gt=0.0, description="How far away that cell may be, m.")


class MpcConfig(Section):
    horizon: int = Field(10, ge=1, le=50, description="MPC horizon, steps.")
    dt_s: float = Field(0.1, gt=0.0, description="MPC step, s.")
    w_position: float = Field(1.0, ge=0.0, description="Eq. 16 position weight (TROT-Q: 1).")
    w_yaw: float = Field(1.0, ge=0.0, description="Eq. 16 yaw weight (TROT-Q: 1).")
    w_input: float = Field(0.5, ge=0.0, description="Eq. 16 input weight (TROT-Q: 0.5).")
    w_smooth: float = Field(2.0, ge=0.0, description="Eq. 16 smoothness weight (TROT-Q: 2).")
    v_bounds_mps: tuple[float, float] = Field((-0.5, 1.5), description="Forward speed bounds (min, max), m/s.")
    s_bounds_mps: tuple[float, float] = Field((-0.3, 0.3), description="Sideways speed bounds (min, max), m/s.")
    omega_bounds_radps: tuple[float, float] = Field((-1.5, 1.5), description="Yaw rate bounds (min, max), rad/s.")
    solver: Literal["core_de", "scipy_de", "slsqp"] = Field(
        "core_de", description="Our C++ DE, SciPy's DE (the paper's solver) or SLSQP.")
    de_population: int = Field(
        24, ge=4, description="Population of our DE, tuned on bench/data/mpc_states.npz "
        "(docs/decisions/control-mpc-de.md).")
    de_max_generations: int = Field(40, ge=0, description="Generations of our DE before the polish.")
    de_f_min: float = Field(0.3, gt=0.0, description="Lower bound of the DE's mutation factor F.")
    de_f_max: float = Field(0.9, gt=0.0, description="Upper bound of the DE's mutation factor F.")
    de_crossover: float = Field(0.9, ge=0.0, le=1.0, description="Crossover rate CR (the starting CR when self-adaptive).")
    de_strategy: Literal["rand1bin", "currenttobest1bin", "best1bin"] = Field(
        "best1bin", description="The DE's mutation strategy.")
    de_self_adaptive: bool = Field(True, description="jDE-style self-adaptive F and CR per member.")
    de_polish_iterations: int = Field(
        5, ge=0, description="Bounded Gauss-Newton polish steps on the best member at most; 0 gives pure DE.")
    de_rtol: float = Field(1e-6, ge=0.0, description="The DE stops when its cost spread is below atol + this × |best cost|.")
    de_local_fraction: float = Field(0.75, ge=0.0, le=1.0, description="Fraction of random members drawn near the warm start.")
    de_local_sigma: float = Field(0.1, ge=0.0, description="Their spread, as a fraction of each bound range.")
    de_seed: int = Field(1, ge=0, description="Random seed of our DE.")
    scipy_de_popsize: int = Field(5, ge=1, description="SciPy DE population size multiplier.")
    scipy_de_maxiter: int = Field(20, ge=1, description="SciPy DE generations.")
    scipy_de_polish: bool = Field(False, description="SciPy DE's own L-BFGS-B polish.")
    infeasible_error_m: float = Field(
        0.15, gt=0.0, description="The reference counts as infeasible when the solution's mean position error "
        "exceeds this, m.")

    @model_validator(mode="after")
    def _bounds_ordered(self) -> "MpcConfig":
        for name in ("v_bounds_mps", "s_bounds_mps", "omega_bounds_radps"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name}: expected (min, max) with min <= max, got {(lo, hi)}")
        return self


class PlanningConfig(Section):
    rate_hz: float = Field(10.0, ge=1.0, description="Planning rate, Hz (the paper replans at ≥ 10 Hz).")
    occupancy: OccupancyConfig = Field(OccupancyConfig(), description="The OctoMap and its dense query cache.")
    peacock: PeacockConfig = Field(PeacockConfig(), description="The library of candidate trajectories.")
    scoring: ScoringConfig = Field(ScoringConfig(), description="S = M ∘ D: the map and distance scores, and TRACK.")
    recovery: RecoveryConfig = Field(RecoveryConfig(), description="A* to where the target was last seen (RECOVER).")
    escape: EscapeConfig = Field(EscapeConfig(), description="Backing off when every trajectory is blocked (ESCAPE).")
    mpc: MpcConfig = Field(MpcConfig(), description="The velocity MPC solved by differential evolution.")
