"""Planner (OctoMap, peacock library, S = M ∘ D, recovery) and velocity-MPC settings.

Defaults follow TROT-Q (shared/REFERENCES.md) where it has a figure; our own choices say why.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from msotq.config.base import Section


class OccupancyConfig(Section):
    resolution_m: float = Field(0.2, ge=0.05, le=0.5)  # TROT-Q 0.2 m
    prob_hit: float = Field(0.9, gt=0.5, lt=1.0)  # TROT-Q hit 0.9 / miss 0.4
    prob_miss: float = Field(0.4, gt=0.0, lt=0.5)
    # Rays are cut here. `bench.occupancy_range` (16 × 1024 rays, 20 scans along a walk): 8 m
    # costs 0.75 × the CPU of 12 m per insertion and knows as much of the floor within 4 m of
    # the path (91 % against 87 %) and more within 8 m (67 % against 59 %): grazing rays from far
    # off clear floor cells that nearer scans had hit.
    max_range_m: float = Field(8.0, gt=0.5)
    # Ray ends in one map cell are merged into their centroid before insertion. The centroid
    # stays in the cell, so every hit lands where it would have, and only the rays are fewer:
    # `bench.occupancy_range` measures the saving and how much of the map changes.
    merge_endpoints: bool = True
    # The query cache covers this box in the world frame (the arena plus a margin).
    bounds_min_m: tuple[float, float, float] = (-12.0, -12.0, -0.4)
    bounds_max_m: tuple[float, float, float] = (12.0, 12.0, 1.2)
    ground_z_m: float = 0.0  # nominal floor height in the world frame
    step_height_m: float = Field(0.15, gt=0.0)  # A1 can step about this much
    body_height_m: float = Field(0.45, gt=0.0)  # the volume above the floor that must be free
    # The clearance field is capped here (the planner scores clearance up to 0.6 m), so that
    # a refresh recomputes it only near changed obstacles.
    clearance_cap_m: float = Field(2.0, gt=0.0)
    # Where the robot stands, the map is told so (`OccupancyMap.update_from_footprint`): its
    # body's volume is free and there is floor under its feet, for the columns within this of
    # the estimated base (the A1's feet stand about 0.2 m from it). The LiDAR cannot see the
    # ground there (`scoring.sensor_blind_radius_m`), so a phantom it left before, a drop or
    # an obstacle from a floor return read 0.2 m high by a pitch error 6 m off, stayed under
    # the robot and made every trajectory and A* path start blocked (closed-loop seed 10,
    # 2026-12-22: 70 s turning in place at one spot, target lost for 35 s). 0 turns it off.
    footprint_radius_m: float = Field(0.25, ge=0.0)
    # Insert with OctoMap's lazy_eval: the inner nodes' summaries (and pruning along the
    # rays) wait for `prune` / `write_bt`; every query reads leaves. `bench.occupancy_range`
    # times both ways in one run.
    lazy_inner_updates: bool = True
    # A full pass over the tree (pyoctomap exposes only the per-node `pruneNode`) costs
    # ~0.15 s of Python, so it runs rarely; with lazy insertion it is also what collapses
    # uniform subtrees.
    prune_every_updates: int = Field(200, ge=1)


class PeacockConfig(Section):
    # Rows: speed classes (s = 0) up to the A1's 1.0 m/s, then lateral rows given as body
    # (v, s) (side-stepping while facing the path's heading less atan2(s, v)); columns: end
    # headings from -max to +max in heading_step steps.
    speed_classes_mps: tuple[float, ...] = (0.3, 0.5, 0.8, 1.0)
    lateral_rows_mps: tuple[tuple[float, float], ...] = ((0.5, 0.25), (0.5, -0.25))
    max_heading_deg: float = Field(90.0, gt=0.0, le=180.0)
    heading_step_deg: float = Field(5.0, gt=0.0)  # TROT-Q: 37 columns at 5 degrees
    duration_s: float = Field(3.5, gt=0.0)  # TROT-Q: v 0.5 m/s over 3.5 s
    sample_dt_s: float = Field(0.1, gt=0.0)
    # One library per initial yaw rate (rad/s): every curve starts turning at that rate, and
    # TRACK scores the library nearest the current ω command. With the default (0.0,) every
    # curve starts straight; replanned every 0.1 s, a turn then only ever follows the gentle
    # start of the widest arc (closed-loop seed 9: 0.2–0.34 rad/s with the target 52–62° off).
    # Tried with ±0.3, ±0.6, ±0.9 (docs/benchmarks.md, session 18): the A1 turned faster at
    # speed and followed closer, and one of six runs fell; so off.
    initial_yaw_rate_classes_radps: tuple[float, ...] = (0.0,)

    @model_validator(mode="after")
    def _has_a_straight_start(self) -> "PeacockConfig":
        if 0.0 not in self.initial_yaw_rate_classes_radps:
            raise ValueError("initial_yaw_rate_classes_radps: expected 0.0 among the classes")
        return self


class ScoringConfig(Section):
    robot_radius_m: float = Field(0.3, gt=0.0)  # footprint cylinder (TROT-Q 0.25 m + margin)
    # The A1 standing, from its links' bounding boxes: x -0.35..+0.23 m (the rear knees point
    # back), y ±0.15 m, so a 0.3 m disc at the base leaves the rear 5 cm outside it and its
    # corners 8 cm; in a turn round a corner the rear cuts inside the centre's path. Trajectory
    # samples are therefore checked with discs of robot_radius_m at these body-frame x offsets
    # too (0.15 m clear of the outline's sides and ends, 0.09 m of its corners), each needing
    # robot_radius_m or, where that disc already stands nearer now, no less than now (so that a
    # robot backed up to a wall can still leave it forward). A* and the mode logic keep the
    # single disc: their poses have no heading.
    footprint_offsets_m: tuple[float, ...] = (-0.2, 0.1)
    clearance_good_m: float = Field(0.6, gt=0.0)  # clearance beyond this scores fully
    check_from_fraction: float = Field(0.0, ge=0.0, lt=1.0)  # TROT-Q checks 0.4T..T; we check all
    unknown_sample_weight: float = Field(0.09 / 0.11, ge=0.0, le=1.0)  # TROT-Q 0.09 vs 0.11
    # Unknown space with caution (TROT-Q counts an unknown end point as occupied, which kept
    # the fast rows, whose ends lie where the LiDAR has not seen the floor yet, from ever
    # being chosen): an unknown end point scales M by this instead.
    unknown_end_weight: float = Field(0.8, ge=0.0, le=1.0)
    # A sample whose body band has not been seen free, farther than the sensor's blind
    # radius, must lie beyond the stopping distance at the trajectory's speed v (v times the
    # reaction time, the trot's 0.5-1 s rise time, plus v^2 / 2a at max_accel_mps2, plus a
    # margin); nearer, the trajectory is invalid: fast rows into unseen space are cut first.
    unknown_stop_margin_m: float = Field(0.3, ge=0.0)
    reaction_time_s: float = Field(0.5, ge=0.0)
    sensor_blind_radius_m: float = Field(0.6, ge=0.0)  # the LiDAR cannot see the body band this close
    # D aims at where the target will be when a trajectory ends (its tracked velocity, for
    # at most this long), not where it is now: a target driving away is followed at speed.
    target_prediction_s: float = Field(3.5, ge=0.0)
    target_speed_cap_mps: float = Field(2.0, ge=0.0)  # a tracker velocity above this is not trusted
    # Dynamic window: the velocities reachable within window_s from the current ones.
    window_s: float = Field(0.5, gt=0.0)
    max_accel_mps2: float = Field(1.0, gt=0.0)
    max_yaw_accel_radps2: float = Field(2.0, gt=0.0)
    # The window factor is 1 - this x the change (session 1: 0.5, which held the A1 at its
    # current speed class in the closed loop; 0.2 tracked better in `msotq track --seed 1`).
    window_change_penalty: float = Field(0.2, ge=0.0, le=1.0)
    # M of the side-stepping rows is scaled by this (bench.locomotion: 6 % tracking error
    # sideways against 1-2.5 % forward), so they win where they help, not by default.
    lateral_row_weight: float = Field(0.85, ge=0.0, le=1.0)
    distance_gain: float = Field(10.0, gt=0.0)  # TROT-Q D = 10 / distance
    distance_exponent: float = Field(1.0, gt=0.0)  # D = gain / distance^this (TROT-Q: 1)
    distance_floor_m: float = Field(0.1, gt=0.0)  # caps D where an end point meets the goal
    following_distance_m: float = Field(1.5, gt=0.0)  # stop within this (TROT-Q 1.5 m)
    face_target_deg: float = Field(20.0, ge=0.0)  # stopped there, turn in place to face a target this far off
    # ... at the scan's rate. (The two falls of a 4-seed sweep during such turns were the Husky
    # driving into the A1, not the turn: `sim.target.yield_distance_m` and give_way fix that.)
    face_target_yaw_rate_radps: float = Field(0.6, gt=0.0)
    # Farther off the heading than this, the goal (the target, or the A* carrot) lies outside
    # the camera's ±43° with a margin: TRACK turns in place toward it first, at this rate, and
    # (`turn_in_place_until_deg`) goes on until it is within 40°, in the camera's view. The
    # fan cannot turn the robot there: each of its curves starts straight (zero yaw rate), and
    # replanned every 0.1 s only the start of one is ever followed, so that even the widest
    # arc turned the A1 at 0.22-0.25 rad/s. The sweep's losses at 25bead1 (2026-12-24) began
    # so: the Husky drove off past the A1's side, 70-118° off the heading, and the A1, on the
    # LiDAR follower alone, arced after it at 0.6 m/s while the gap grew from 1.5 m to 5-6 m,
    # until a block hid the Husky (seed 3 at 44-53 s, seed 9 at 160-172 s: their planner
    # logs, ground truth for evaluation only). It was 120° (the fan's ±90° end headings plus
    # the view factor's 30°) until then: seed 9, 2026-12-20, the widest arc took the A1 on a
    # 2 m-radius loop away from a Husky behind it.
    turn_in_place_beyond_deg: float = Field(60.0, gt=0.0, le=180.0)
    # Once turning in place, go on until the goal is within this (None: stop turning as soon
    # as it is back within turn_in_place_beyond_deg). Else the fan's gentle arcs take over
    # again at that edge, still outside the camera's view.
    turn_in_place_until_deg: float | None = Field(40.0, ge=0.0, le=180.0)
    turn_in_place_yaw_rate_radps: float = Field(1.0, gt=0.0)
    # Nearer than this the target is driving at the robot: back away (GIVE_WAY). Above the
    # Husky's own yield distance (1 m base to base), so that the two never wait on each other.
    give_way_distance_m: float = Field(1.2, gt=0.0)
    give_way_release_m: float = Field(1.7, gt=0.0)  # GIVE_WAY goes on until the target is this far
    give_way_step_m: float = Field(1.0, gt=0.0)  # each step back and aside
    give_way_speed_mps: float = Field(0.3, gt=0.0)  # within the A1's 0.3 m/s sideways
    # Approaching the target, rows faster than can stop at the following distance are out:
    # the trot's command ramp (locomotion.limits.accel_v_mps2) and the replanning delay.
    approach_decel_mps2: float = Field(0.5, gt=0.0)
    approach_reaction_s: float = Field(0.3, ge=0.0)
    target_decel_mps2: float = Field(1.5, gt=0.0)  # how hard the target may brake (the Husky route's 1.5 m/s²)
    # D's view factor (ours): full within this of the end heading, view_min_factor at 90°+.
    view_half_angle_deg: float = Field(30.0, ge=0.0, lt=90.0)  # inside the camera's ±43°
    view_min_factor: float = Field(0.5, ge=0.0, le=1.0)
    tie_tolerance: float = Field(0.01, ge=0.0)  # relative to max S
    known_fraction_min: float = Field(0.2, ge=0.0, le=1.0)  # below: the map counts as empty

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

    back_off_speed_mps: float = Field(0.2, gt=0.0)  # straight back while inside the footprint margin
    back_off_distance_m: float = Field(0.5, gt=0.0)
    path_speed_mps: float = Field(0.3, gt=0.0)  # along the A* path to the goal
    turn_first_rad: float = Field(1.0, gt=0.0)  # turn in place first when the path is this far off the heading
    yaw_rate_radps: float = Field(1.0, gt=0.0)
    # Turning in place sweeps the footprint and the trot drifts while it turns: below this
    # clearance beyond the footprint, step away from the obstacle before any scan turn.
    turn_clearance_margin_m: float = Field(0.15, ge=0.0)


class RecoveryConfig(Section):
    unknown_cell_cost: float = Field(3.0, ge=1.0)  # A* prefers seen free space
    # A* also prefers cells with room to turn: up to near_obstacle_cost more per cell below
    # comfort_clearance_m (the footprint plus SEARCH's turning margin). None: no preference.
    comfort_clearance_m: float | None = Field(0.45, gt=0.0)
    near_obstacle_cost: float = Field(2.0, ge=0.0)
    arrival_radius_m: float = Field(0.6, gt=0.0)
    # A target lost this near (from TRACK, STOP, GIVE_WAY or ESCAPE: not yet recovering) is
    # beside the robot, out of the camera's view, not gone: scan for it where the robot stands.
    # Walking to where it was seen leads into it, since the map leaves the tracked target's
    # own points out (the 600 s endurance run at 583a36e: lost 0.95 m off while giving way,
    # RECOVER's A* touched the Husky three times at 171.6-172.9 s).
    lost_nearby_m: float = Field(1.2, ge=0.0)
    # Where RECOVER first goes: `prediction`, the tracker's guess when the track was lost
    # (the last fix carried on for lost_after_s at the track's velocity), or `last_seen`, the
    # track's position at its last fix. A target that turned or doubled back just before it was
    # lost is nearer the last seen position: sweep seeds 4 and 9 at 184ec5f (2026-12-20) lost
    # a Husky that made a U-turn, or turned at a wall, and went 3 m the wrong way to the
    # prediction. Rerun with `last_seen`, seeds 4, 5 and 9 tracked more (85 → 96 %, 95.0 → 95.3 %,
    # 80 → 82 %) and seeds 3 and 10 the same (the Husky had not turned); seeds 7 and 9 on
    # 2026-12-21 (another CPU) tracked 99.5 % and 97.7 % with it. The search still goes on along
    # the track's heading after its first scan.
    goal: Literal["prediction", "last_seen"] = "last_seen"
    # A full scan takes 2π / this: 7.9 s at 0.8 rad/s (10.5 s at 0.6, the sweep at 55713a3).
    # TRACK turns at up to 1.2 rad/s; SEARCH steps clear of obstacles before it turns.
    search_yaw_rate_radps: float = Field(0.8, gt=0.0)
    search_turn_rad: float = Field(6.3, gt=0.0)  # a full turn per scan
    # Along the A* path: path_speed_mps on open floor (clearance ≥ open_clearance_m), down to
    # path_speed_near_obstacle_mps at comfort_clearance_m and below, and slower still while the
    # robot faces away from the path (× cos of the heading error, at least
    # min_heading_speed_factor), so that it turns before it walks. The Husky drives at up to
    # 1 m/s: at a flat 0.5 m/s a robot left 5 m behind took 13-15 s to see it again (sweep
    # seeds 9 and 10 at 55713a3).
    path_speed_mps: float = Field(0.8, gt=0.0)
    path_speed_near_obstacle_mps: float = Field(0.4, gt=0.0)
    open_clearance_m: float = Field(1.0, gt=0.0)
    min_heading_speed_factor: float = Field(0.25, gt=0.0, le=1.0)
    replan_period_s: float = Field(1.0, gt=0.0)
    # After a full scan without the target, go on pursue_step_m along its last velocity and
    # scan again; max_search_rounds scans in all, then `after_search`. A target stopped when lost
    # (slower than pursue_min_speed_mps) is searched for where it was only.
    max_search_rounds: int = Field(3, ge=1)
    pursue_step_m: float = Field(3.0, gt=0.0)
    pursue_min_speed_mps: float = Field(0.1, ge=0.0)
    # Once the rounds are used up: `watch` turns in place on at the scan's rate until the
    # target is seen again (a target that doubled back past the robot comes back into view:
    # sweep seed 4, 2026-12-13, had stopped for good after its 3 rounds went the wrong way);
    # `stop` stands still.
    after_search: Literal["watch", "stop"] = "watch"
    # Before it watches, a robot with less room than watch_clearance_m about it (a corner, a
    # passage: the camera sees little from there) walks to the roomiest free cell within
    # watch_radius_m. None: watch from where the search ended.
    watch_clearance_m: float | None = Field(1.5, gt=0.0)
    watch_radius_m: float = Field(4.0, gt=0.0)


class MpcConfig(Section):
    horizon: int = Field(10, ge=1, le=50)
    dt_s: float = Field(0.1, gt=0.0)
    # Eq. 16 weights (TROT-Q: position 1, yaw 1, input 0.5, smoothness 2).
    w_position: float = Field(1.0, ge=0.0)
    w_yaw: float = Field(1.0, ge=0.0)
    w_input: float = Field(0.5, ge=0.0)
    w_smooth: float = Field(2.0, ge=0.0)
    v_bounds_mps: tuple[float, float] = (-0.5, 1.0)
    s_bounds_mps: tuple[float, float] = (-0.3, 0.3)
    omega_bounds_radps: tuple[float, float] = (-1.5, 1.5)
    solver: Literal["core_de", "scipy_de", "slsqp"] = "core_de"
    # Our C++ DE, tuned on bench/data/mpc_states.npz (bench/mpc.py): jDE-style self-adaptive
    # F and CR, 40 generations, then at most 5 bounded Gauss-Newton polish steps on the best
    # member (de_polish_iterations = 0 gives pure DE; 100 generations of it reach ~1.01x).
    de_population: int = Field(24, ge=4)
    de_max_generations: int = Field(40, ge=0)
    de_f_min: float = Field(0.3, gt=0.0)
    de_f_max: float = Field(0.9, gt=0.0)
    de_crossover: float = Field(0.9, ge=0.0, le=1.0)  # the starting CR when self-adaptive
    de_strategy: Literal["rand1bin", "currenttobest1bin", "best1bin"] = "best1bin"
    de_self_adaptive: bool = True
    de_polish_iterations: int = Field(5, ge=0)
    de_rtol: float = Field(1e-6, ge=0.0)
    de_local_fraction: float = Field(0.75, ge=0.0, le=1.0)  # random members near the warm start
    de_local_sigma: float = Field(0.1, ge=0.0)  # their spread, as a fraction of each bound range
    de_seed: int = Field(1, ge=0)
    # SciPy DE (the paper's solver).
    scipy_de_popsize: int = Field(5, ge=1)
    scipy_de_maxiter: int = Field(20, ge=1)
    scipy_de_polish: bool = False
    # Reference infeasible when the solution's mean position error exceeds this.
    infeasible_error_m: float = Field(0.15, gt=0.0)

    @model_validator(mode="after")
    def _bounds_ordered(self) -> "MpcConfig":
        for name in ("v_bounds_mps", "s_bounds_mps", "omega_bounds_radps"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name}: expected (min, max) with min <= max, got {(lo, hi)}")
        return self


class PlanningConfig(Section):
    rate_hz: float = Field(10.0, ge=1.0)  # the paper replans at >= 10 Hz
    occupancy: OccupancyConfig = OccupancyConfig()
    peacock: PeacockConfig = PeacockConfig()
    scoring: ScoringConfig = ScoringConfig()
    recovery: RecoveryConfig = RecoveryConfig()
    escape: EscapeConfig = EscapeConfig()
    mpc: MpcConfig = MpcConfig()
