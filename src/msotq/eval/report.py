"""What a closed-loop run leaves behind: report.json and report.md, the timeline, TUM
trajectories, maps and figures, all computed from the run's log after the run.

Ground truth enters here, for evaluation only. Estimates are mapped into the simulator's world
through the first pose's position and yaw (`anchor_yaw_translation`), which no stage ever sees.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from msotq.config import MsotqConfig, save_config
from msotq.eval import report_figures
from msotq.eval.ape import ape
from msotq.eval.faults import configured_faults, fault_report
from msotq.eval.machine import code_version, cpu_facts
from msotq.eval.map_accuracy import map_accuracy
from msotq.eval.safety import SafetyTally
from msotq.eval.tracking import identity_switches, time_fraction, tracked_mask, tracking_metrics
from msotq.io.json_out import write_json
from msotq.io.pcd import write_pcd
from msotq.io.tum import write_tum
from msotq.types import PoseEstimate, Trajectory, TrackStatus


@dataclass
class RunLog:
    """Time series at the log rate. `gt_*` and `visible_gt` are ground truth (evaluation only)."""

    t_s: list[float] = field(default_factory=list)
    est_T_world_base: list[np.ndarray] = field(default_factory=list)
    gt_T_world_base: list[np.ndarray] = field(default_factory=list)
    est_target_xyz: list[np.ndarray] = field(default_factory=list)
    gt_target_xyz: list[np.ndarray] = field(default_factory=list)
    track_status: list[str] = field(default_factory=list)
    detected: list[bool] = field(default_factory=list)
    visible_gt: list[bool] = field(default_factory=list)
    planner_mode: list[str] = field(default_factory=list)
    command: list[tuple[float, float, float]] = field(default_factory=list)
    in_collision: list[bool] = field(default_factory=list)  # touched a wall or block since the last row
    gt_actor_xy: list[np.ndarray] = field(default_factory=list)  # (N, 2) per row, `RunSummary.actor_kinds` order
    fix_source: list[str] = field(default_factory=list)  # the last tracker fix's source ("" none)
    # SLAM health: keyframes so far, those without a LiDAR / VO measurement, and how old the
    # keyframe is that the IMU propagates the pose from (seconds of dead reckoning).
    keyframes: list[int] = field(default_factory=list)
    keyframes_without_lio: list[int] = field(default_factory=list)
    keyframes_without_vo: list[int] = field(default_factory=list)
    pose_age_s: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class RunSummary:
    """Everything the report is computed from: the log, the stages' counters and timings, the
    maps, and the true world's boxes (evaluation only)."""

    cfg: MsotqConfig
    seed: int
    duration_s: float  # simulated
    log: RunLog
    keyframes: list[PoseEstimate]
    events: list[dict]
    locomotion_events: list  # LocomotionEvent: kind, stamp_s, detail
    locomotion_stats: dict
    lidar_fixes: int
    lidar_search_fixes: int
    safety: SafetyTally  # the per-tick contact, fall and clearance checks
    actor_kinds: tuple[str, ...]  # each actor's kind, in the order of `RunLog.gt_actor_xy`'s rows
    target_yielded_s: float
    slam_stats: dict
    slam_health: list  # per keyframe and source: .source, .ok
    slam_cpu_s: dict[str, float]
    stack_stages: tuple[str, ...]
    stage_wall_s: dict[str, float]
    stage_cpu_s: dict[str, float]
    motor_cpu_s: float
    record_cpu_s: float
    sim_cpu_s: dict[str, float]
    sim_wall_s: dict[str, float]
    wall_s: float
    map_points: np.ndarray | None
    write_octomap: Callable[[Path], Path]
    world_boxes: list
    recorder_summary: dict | None = None
    recorder_files: dict[str, Path] = field(default_factory=dict)


@dataclass
class RunReport:
    out_dir: Path
    report: dict
    files: dict[str, Path]
    interrupted: bool = False


def write_outputs(run: RunSummary, out_dir: Path, interrupted: bool = False) -> RunReport:
    """Report, figures, trajectories, maps and config of a (possibly interrupted) run."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {"config.yaml": save_config(run.cfg, out)}
    g = run.log
    t = np.asarray(g.t_s)
    report: dict = {"scenario": run.cfg.sim.world.scenario, "seed": run.seed,
                    "duration_s": run.duration_s, "interrupted": interrupted, "code": code_version(),
                    "machine": cpu_facts()}
    if len(t) < 2:
        report["error"] = "run too short to evaluate"
        (out / "report.json").write_text(json.dumps(report, indent=1))
        files["report.json"] = out / "report.json"
        return RunReport(out, report, files, interrupted)

    gt_T = np.stack(g.gt_T_world_base)
    est_T = np.stack(g.est_T_world_base)
    have = np.isfinite(est_T[:, 0, 0])
    # Evaluation frame: both worlds are gravity-aligned, so only the first pose's position and
    # yaw tie them (4-DoF, as in VIO evaluation); its roll/pitch error must not tilt the run.
    i0 = int(np.argmax(have))
    T_sim_est = anchor_yaw_translation(gt_T[i0], est_T[i0]) if have.any() else np.eye(4)
    est_in_sim = np.einsum("ij,njk->nik", T_sim_est, np.where(have[:, None, None], est_T, np.eye(4)))
    tgt_est = np.stack(g.est_target_xyz)
    tgt_est_sim = tgt_est @ T_sim_est[:3, :3].T + T_sim_est[:3, 3]
    tgt_gt = np.stack(g.gt_target_xyz)
    claimed = np.isin(np.asarray(g.track_status), [TrackStatus.VISIBLE.value, TrackStatus.PREDICTED.value])
    m = run.cfg.mission
    tracked = tracked_mask(claimed, tgt_est_sim[:, :2], tgt_gt[:, :2], m.tracked_tolerance_m)
    metrics = tracking_metrics(t, tracked, np.asarray(g.visible_gt), gt_T[:, :2, 3], tgt_gt[:, :2])
    loose = tracked_mask(claimed, tgt_est_sim[:, :2], tgt_gt[:, :2], m.tracked_loose_tolerance_m)
    actors_xy = np.stack(g.gt_actor_xy) if g.gt_actor_xy else np.zeros((len(t), 0, 2))
    switches = identity_switches(t, claimed, tgt_est_sim[:, :2], tgt_gt[:, :2], actors_xy, run.actor_kinds,
                                 m.tracked_tolerance_m)
    report["tracking"] = {**metrics.to_dict(), "tolerance_m": m.tracked_tolerance_m,
                          "tracked_fraction_loose": time_fraction(t, loose), "loose_tolerance_m": m.tracked_loose_tolerance_m,
                          "identity_switches": switches.episodes, "identity_switch_ticks": switches.ticks,
                          "identity_switch_s": switches.time_s, "identity_switch_ticks_by_kind": switches.ticks_by_kind}
    report["detected_fraction"] = float(np.mean(g.detected))
    # Tracker updates the LiDAR follower gave while the camera had no fix (at the detection rate).
    report["lidar_follow_fixes"] = run.lidar_fixes
    report["lidar_search_fixes"] = run.lidar_search_fixes
    controller_falls = sum(1 for e in run.locomotion_events if e.kind == "fall")
    report["safety"] = {**run.safety.report(controller_falls, run.duration_s), "target_yielded_s": run.target_yielded_s}
    kf = run.keyframes
    files_traj = {}
    if kf:
        est_traj = Trajectory(np.array([k.stamp_s for k in kf]), np.stack([k.T_world_base for k in kf]))
        files_traj["robot_est.tum"] = write_tum(out / "robot_est.tum", est_traj)
    gt_traj = Trajectory(t, gt_T)
    files_traj["robot_gt.tum"] = write_tum(out / "robot_gt.tum", gt_traj)
    ok_t = np.isfinite(tgt_est_sim[:, 0])
    if ok_t.any():
        files_traj["target_est.tum"] = write_tum(out / "target_est.tum", Trajectory(t[ok_t], _positions_to_poses(tgt_est[ok_t])))
    files_traj["target_gt.tum"] = write_tum(out / "target_gt.tum", Trajectory(t, _positions_to_poses(tgt_gt)))
    files.update(files_traj)
    if kf and len(kf) >= 3:
        try:
            a = ape(gt_traj, est_traj, align=True, max_time_diff_s=0.5 / run.cfg.mission.log_rate_hz)
            report["slam_ape_m"] = a.to_dict()
        except Exception as e:  # noqa: BLE001 - a report is still written without the APE
            report["slam_ape_m"] = {"error": str(e)}
    report["slam"] = dict(run.slam_stats)
    report["slam"]["health_bad"] = {src: int(sum(1 for h in run.slam_health if h.source == src and not h.ok))
                                    for src in ("lio", "vo")}
    sim_t = max(run.duration_s, 1e-9)
    for key, spent in (("compute_s_per_sim_s", run.stage_wall_s), ("compute_cpu_s_per_sim_s", run.stage_cpu_s)):
        report[key] = {k: spent[k] / sim_t for k in run.stack_stages}
        report[key]["stack_total"] = sum(spent[k] for k in run.stack_stages) / sim_t
    # The slam stage's parts (`FusedDriver.cpu_s`: LIO, VO, GTSAM graph, map downsampling); the rest
    # is the driver's buffering and the IMU propagation of the pose the other stages ask for.
    report["slam_cpu_s_per_sim_s"] = {k: v / sim_t for k, v in run.slam_cpu_s.items()}
    report["sim_cpu_s_per_sim_s"] = {k: v / sim_t for k, v in run.sim_cpu_s.items()}
    # Part of the simulator's "motion" (which times all of the A1's before-step hook).
    report["sim_cpu_s_per_sim_s"]["motor_drivers"] = run.motor_cpu_s / sim_t
    report["sim_s_per_sim_s"] = {k: v / sim_t for k, v in run.sim_wall_s.items()}
    if run.recorder_summary is not None:
        report["record"] = {"cpu_s_per_sim_s": run.record_cpu_s / sim_t, **run.recorder_summary}
        files.update(run.recorder_files)
    report["wall_s"] = run.wall_s
    report["real_time_factor"] = sim_t / report["wall_s"] if report["wall_s"] > 0 else float("nan")
    position_error = np.where(have, np.linalg.norm(est_in_sim[:, :3, 3] - gt_T[:, :3, 3], axis=1), np.nan)
    est_xyz_sim = np.where(have[:, None], est_in_sim[:, :3, 3], np.nan)
    files["timeline.csv"] = write_timeline(out / "timeline.csv", g, est_xyz_sim, tgt_est_sim, tracked, position_error)
    if run.actor_kinds:
        files["actors.csv"] = write_actors(out / "actors.csv", g, run.actor_kinds, tgt_est_sim)
    report["faults"] = [fault_report(w, t, tracked, np.asarray(g.detected), g.track_status, g.planner_mode, position_error,
                                     np.asarray(g.keyframes), np.asarray(g.keyframes_without_lio), np.asarray(g.pose_age_s))
                        for w in configured_faults(run.cfg)]
    report["events"] = sorted(run.events + [{"t_s": e.stamp_s, "event": e.kind, "detail": e.detail}
                                            for e in run.locomotion_events], key=lambda e: e["t_s"])
    report["locomotion_command_stats"] = dict(run.locomotion_stats)

    pts = run.map_points
    if pts is not None and len(pts):
        files["map.pcd"] = write_pcd(out / "map.pcd", pts)
    try:
        files["octomap.bt"] = run.write_octomap(out / "octomap.bt")
    except Exception as e:  # noqa: BLE001
        report["octomap_error"] = str(e)

    obstacles = [(b.center_m[:2], b.half_extents_m[:2], b.yaw_rad) for b in run.world_boxes]
    files["top_view.png"] = report_figures.top_view(out / "top_view.png", gt_T[:, :2, 3], tgt_gt[:, :2], obstacles,
                                                    est_in_sim[have, :2, 3], title="A1 following the target")
    if pts is not None and len(pts):
        map_sim = pts @ T_sim_est[:3, :3].T + T_sim_est[:3, 3]
        report["map_accuracy"] = map_accuracy(map_sim, run.world_boxes)  # evaluation: the true world
        files["map.png"] = report_figures.map_with_trajectories(out / "map.png", map_sim, est_in_sim[have, :3, 3],
                                                                gt_T[:, :3, 3])
    dist = np.linalg.norm(gt_T[:, :2, 3] - tgt_gt[:, :2], axis=1)
    files["distance.png"] = report_figures.distance_and_visibility(out / "distance.png", t, dist, np.asarray(g.visible_gt),
                                                                   run.cfg.planning.scoring.following_distance_m)
    if isinstance(report.get("slam_ape_m"), dict) and "rmse" in report["slam_ape_m"]:
        files["ape.png"] = report_figures.ape_table(out / "ape.png", {"fused": report["slam_ape_m"]})
    write_json(out / "report.json", report)
    files["report.json"] = out / "report.json"
    (out / "report.md").write_text(report_markdown(report))
    files["report.md"] = out / "report.md"
    return RunReport(out, report, files, interrupted)


def anchor_yaw_translation(T_sim_base: np.ndarray, T_est_base: np.ndarray) -> np.ndarray:
    """T_sim_est that maps the estimate's gravity-aligned world into the simulator's: the yaw
    and position of one pose pair, no roll or pitch."""
    def yaw(T: np.ndarray) -> float:
        return float(np.arctan2(T[1, 0], T[0, 0]))

    dyaw = yaw(T_sim_base) - yaw(T_est_base)
    c, s = np.cos(dyaw), np.sin(dyaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = T_sim_base[:3, 3] - T[:3, :3] @ T_est_base[:3, 3]
    return T


def write_timeline(path: Path, g: RunLog, est_xyz_sim: np.ndarray, tgt_est_sim: np.ndarray, tracked: np.ndarray,
                   position_error_m: np.ndarray) -> Path:
    """The logged time series, one row per log tick, estimates in the simulator's world
    (the evaluation frame): what the report's figures and fault entries were computed from."""
    gt = np.stack(g.gt_T_world_base)[:, :3, 3]
    tgt_gt = np.stack(g.gt_target_xyz)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "est_x_m", "est_y_m", "est_z_m", "gt_x_m", "gt_y_m", "gt_z_m", "pose_error_m",
                    "target_est_x_m", "target_est_y_m", "target_gt_x_m", "target_gt_y_m", "track_status", "tracked",
                    "detected", "visible_gt", "planner_mode", "v_mps", "s_mps", "omega_radps", "in_collision",
                    "keyframes", "keyframes_without_lio", "keyframes_without_vo", "pose_age_s"])
        for i, t in enumerate(g.t_s):
            w.writerow([f"{t:.3f}", *(f"{x:.4f}" for x in est_xyz_sim[i]), *(f"{x:.4f}" for x in gt[i]),
                        f"{position_error_m[i]:.4f}", *(f"{x:.4f}" for x in tgt_est_sim[i, :2]),
                        *(f"{x:.4f}" for x in tgt_gt[i, :2]), g.track_status[i], int(tracked[i]), int(g.detected[i]),
                        int(g.visible_gt[i]), g.planner_mode[i], *(f"{x:.3f}" for x in g.command[i]),
                        int(g.in_collision[i]), g.keyframes[i], g.keyframes_without_lio[i], g.keyframes_without_vo[i],
                        f"{g.pose_age_s[i]:.3f}"])
    return path


def write_actors(path: Path, g: RunLog, actor_kinds: tuple[str, ...], tgt_est_sim: np.ndarray) -> Path:
    """Each actor's true position beside the track and its last fix's source, one row per log tick:
    which actor a track that left the target went to (evaluation only)."""
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "target_est_x_m", "target_est_y_m", "fix_source",
                    *(f"{k}{i}_{c}_m" for i, k in enumerate(actor_kinds) for c in "xy")])
        sources = g.fix_source + [""] * (len(g.t_s) - len(g.fix_source))
        for i, t in enumerate(g.t_s):
            w.writerow([f"{t:.3f}", *(f"{x:.4f}" for x in tgt_est_sim[i, :2]), sources[i],
                        *(f"{x:.4f}" for x in np.asarray(g.gt_actor_xy[i]).ravel())])
    return path


def _positions_to_poses(xyz: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(xyz), 1, 1))
    T[:, :3, 3] = xyz
    return T



def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.3f}"
    if isinstance(v, (list, tuple)):  # e.g. each reacquisition's time
        return ", ".join(f"{x:.1f}" for x in v) or "–"
    return str(v)


def report_markdown(r: dict) -> str:
    lines = [f"# MSOT-Q run: scenario `{r['scenario']}`, seed {r['seed']}", "",
             f"Simulated {r['duration_s']:.1f} s" + (" (interrupted)" if r.get("interrupted") else "") + ".", ""]
    tr = r.get("tracking", {})
    if tr:
        lines += ["## Tracking", "", "| metric | value |", "|---|---|"]
        lines += [f"| {k} | {_cell(v)} |" for k, v in tr.items()]
        lines += [f"| detected_fraction | {r.get('detected_fraction', float('nan')):.3f} |", ""]
    if "safety" in r:
        sf = r["safety"]
        actors = sf.get("actor_collisions", {})
        people = sf.get("min_clearance_people_m")
        lines += ["## Safety (ground truth, every physics tick)", "",
                  f"collisions with walls and blocks: {sf['collisions']}, with actors: "
                  + (", ".join(f"{k} {v}" for k, v in actors.items()) or "n/a") + ", "
                  f"falls: {sf['falls']} (the controller's own: {sf.get('controller_falls', 'n/a')}), "
                  f"contacts with the target: {sf.get('target_contacts', 'n/a')}, "
                  f"the target waited for the A1: {sf.get('target_yielded_s', float('nan')):.1f} s", "",
                  f"least clearance (up to {sf.get('clearance_range_m', float('nan')):.1f} m, checked at "
                  f"{sf.get('clearance_rate_hz', float('nan')):.0f} Hz): static obstacles "
                  f"{sf.get('min_clearance_static_m', float('nan')):.3f} m, people "
                  + (f"{people:.3f} m" if people is not None else "none in the world"), ""]
    ape = r.get("slam_ape_m", {})
    if "rmse" in ape:
        lines += ["## SLAM APE (fused, aligned) [m]", "", "| MEAN | MEDIAN | MIN | RMSE | MAX |", "|---|---|---|---|---|",
                  f"| {ape['mean']:.3f} | {ape['median']:.3f} | {ape['min']:.3f} | {ape['rmse']:.3f} | {ape['max']:.3f} |", ""]
    acc = r.get("map_accuracy", {})
    if acc.get("n_points"):
        lines += ["## Map (`map.pcd`) against the true surfaces [m]", "",
                  f"| points | median | p90 | p95 | within {acc['within_m']:.2f} m |", "|---|---|---|---|---|",
                  f"| {acc['n_points']} | {acc['median_m']:.3f} | {acc['p90_m']:.3f} | {acc['p95_m']:.3f} | "
                  f"{100 * acc['within_fraction']:.1f} % |", ""]
    comp = r.get("compute_s_per_sim_s", {})
    if comp:
        cpu = r.get("compute_cpu_s_per_sim_s", {})
        lines += ["## Compute (s per simulated s)", "", "| stage | CPU s/s | wall s/s |", "|---|---|---|"]
        lines += [f"| {k} | {cpu.get(k, float('nan')):.3f} | {v:.3f} |" for k, v in comp.items()]
        lines += [f"| slam: {k} | {v:.3f} | |" for k, v in r.get("slam_cpu_s_per_sim_s", {}).items()]
        lines += ["", f"Real-time factor (whole run incl. simulator): {r.get('real_time_factor', float('nan')):.2f}", ""]
    faults = r.get("faults", [])
    if faults:
        lines += ["## Faults", "", "| fault | start [s] | end [s] | tracked during | tracked again after [s] | "
                  "max dead reckoning [s] | max pose error during / after [m] | recovered |", "|---|---|---|---|---|---|---|---|"]
        for f in faults:
            if "slam" not in f:
                lines.append(f"| {f['fault']} | {f['start_s']:.1f} | {f['end_s']:.1f} | {f.get('note', '')} | | | | no |")
                continue
            sl = f["slam"]
            lines.append(f"| {f['fault']} | {f['start_s']:.1f} | {f['end_s']:.1f} | {100 * f['tracked_during_fraction']:.0f}% | "
                         f"{f['tracked_again_after_end_s']:.1f} | {sl['max_dead_reckoning_s']:.1f} | "
                         f"{sl['position_error_max_during_m']:.2f} / {sl['position_error_max_after_m']:.2f} | "
                         f"{'yes' if f['recovered'] else 'no'} |")
        lines += [""] + [f"- {f['fault']}: {f['what_the_stack_did']}" for f in faults if "what_the_stack_did" in f] + [""]
    ev = r.get("events", [])
    if ev:
        lines += ["## Events", ""] + [f"- {e.get('t_s', float('nan')):.2f} s: {e.get('event')}{_event_detail(e)}"
                                      for e in ev[:100]]
    return "\n".join(lines) + "\n"


def _event_detail(e: dict) -> str:
    if e.get("event") == "collision" and "a1_links" in e:
        return f" ({', '.join(e['a1_links'])} on a {'/'.join(e['obstacles'])}, in {e['planner_mode']})"
    if e.get("event") == "target contact" and "a1_links" in e:
        return f" ({', '.join(e['a1_links'])}, in {e['planner_mode']})"
    return ""


