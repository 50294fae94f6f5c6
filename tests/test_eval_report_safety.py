"""The report's tracking and safety sections and the sweep's row, from a synthetic run log: the
headline `tracked_fraction` is the 0.5 m one, identity switches and per-tick safety counts reach
report.json and the sweep table."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from msotq.app.scenario_sweep import aggregate, markdown, summarise
from msotq.config import load_config
from msotq.eval.report import RunLog, RunSummary, write_outputs
from msotq.eval.safety import OBSTACLE, PEDESTRIAN, SafetyTally

N = 40  # rows at 10 Hz


def synthetic_run() -> RunSummary:
    """The target drives along x; the track is 0.3 m off (tracked) for 20 rows, 0.7 m off (within
    1 m only) for 10, and on a distractor 3 m aside for 10 (an identity switch)."""
    g = RunLog()
    distractor = np.array([[0.0, 3.0]])
    for i in range(N):
        t = 0.1 * i
        T = np.eye(4)
        T[:3, 3] = [0.5 * t - 1.5, 0.0, 0.3]
        target = np.array([0.5 * t, 0.0, 0.2])
        est = target + ([0.3, 0, 0] if i < 20 else [0, 0.7, 0] if i < 30 else [*(distractor[0] - target[:2] + [0.1, 0]), 0])
        g.t_s.append(t)
        g.est_T_world_base.append(T)
        g.gt_T_world_base.append(T)
        g.est_target_xyz.append(est)
        g.gt_target_xyz.append(target)
        g.track_status.append("predicted" if i % 2 else "visible")
        g.detected.append(i % 2 == 0)
        g.visible_gt.append(True)
        g.planner_mode.append("follow")
        g.command.append((0.5, 0.0, 0.0))
        g.in_collision.append(i == 5)
        g.gt_actor_xy.append(distractor + [0.0, 0.0])
        g.keyframes.append(i)
        g.keyframes_without_lio.append(0)
        g.keyframes_without_vo.append(0)
        g.pose_age_s.append(0.0)
    tally = SafetyTally(dt_s=0.002, clearance_rate_hz=50.0, clearance_range_m=1.0, has_people=True)
    for on in [False, True, False] + [False] * 10:
        tally.contacts[OBSTACLE].update(on)
    tally.contacts[PEDESTRIAN].update(True)
    tally.falls.update(True)
    tally.min_clearance_static_m, tally.min_clearance_people_m = 0.0, 0.42
    stages = ("slam",)
    return RunSummary(
        cfg=load_config(), seed=7, duration_s=0.1 * N, log=g, keyframes=[], events=[],
        locomotion_events=[SimpleNamespace(kind="fall", stamp_s=1.0, detail="")] * 2, locomotion_stats={},
        lidar_fixes=0, lidar_search_fixes=0, safety=tally, actor_kinds=("distractor",), target_yielded_s=0.0,
        slam_stats={}, slam_health=[], slam_cpu_s={}, stack_stages=stages, stage_wall_s={"slam": 1.0},
        stage_cpu_s={"slam": 1.0}, motor_cpu_s=0.0, record_cpu_s=0.0, sim_cpu_s={}, sim_wall_s={}, wall_s=1.0,
        map_points=None, write_octomap=lambda p: (_ for _ in ()).throw(RuntimeError("no map")), world_boxes=[])


def test_report_and_sweep_row_carry_the_stricter_metric_and_the_safety_counts(tmp_path) -> None:
    res = write_outputs(synthetic_run(), tmp_path)
    r = json.loads((tmp_path / "report.json").read_text())
    tr, sf = r["tracking"], r["safety"]
    assert tr["tolerance_m"] == 0.5 and tr["loose_tolerance_m"] == 1.0
    assert tr["tracked_fraction"] == pytest.approx(20 / N)
    assert tr["tracked_fraction_loose"] == pytest.approx(30 / N)
    assert (tr["identity_switches"], tr["identity_switch_ticks"]) == (1, 10)
    assert tr["identity_switch_ticks_by_kind"] == {"distractor": 10}
    assert (sf["collisions"], sf["people_collisions"]) == (1, 1)
    assert sf["actor_collisions"] == {"pedestrian": 1, "distractor": 0}
    assert (sf["falls"], sf["controller_falls"]) == (1, 2)
    assert sf["min_clearance_people_m"] == pytest.approx(0.42) and sf["time_in_collision_s"] == pytest.approx(0.002)
    timeline = (tmp_path / "timeline.csv").read_text().splitlines()
    assert [row.split(",")[13] for row in timeline[1:]] == ["1"] * 20 + ["0"] * 20  # the `tracked` column: 0.5 m
    assert "identity_switches" in (tmp_path / "report.md").read_text()
    row = {"scenario": "default", "seed": 7, **summarise(res.report)}
    assert (row["tracked_fraction"], row["identity_switches"], row["falls"]) == (pytest.approx(0.5), 1, 1)
    assert (row["collisions"], row["people_collisions"]) == (1, 1)  # the keys `app.eval_suite`'s bars read
    table = markdown([row], aggregate([row]))
    head = table.splitlines()[0]
    for column in ("tracked (0.5 m) %", "identity switches", "collisions", "falls"):
        assert column in head
    assert "| 50 | 75 | 1 (10 ticks) | 1 (+ pedestrian 1) | 1 (controller 2) |" in table


def test_a_trunk_rocking_on_the_floor_is_one_fall_and_a_fall_after_standing_again_is_another() -> None:
    """A fallen trunk crossing the tilt threshold back and forth (tens of ms apart) is one fall; upright
    for `fall_recovery_s` (0.1 s here) ends it, and the next fall counts."""
    tally = SafetyTally(dt_s=0.002, clearance_rate_hz=50.0, clearance_range_m=1.0, has_people=False,
                        fall_recovery_s=0.1)
    rocking = ([True] * 10 + [False] * 20) * 6  # 30 ms fallen, 40 ms past the threshold, six times
    for on in rocking + [False] * 50 + [True] * 5:
        tally.falls.update(on)
    assert tally.falls.episodes == 2 and tally.falls.ticks == 65
    # Contacts keep one episode per onset: a 2 ms touch counts.
    for on in [True, False, True]:
        tally.contacts[OBSTACLE].update(on)
    assert tally.collisions == 2
