"""Faults during a run: which were injected, when, what the stack did meanwhile and how it came back.

The stages see only a fault's effect (no sweeps, black frames, a vanished target). This reads
the logged series afterwards and reports per fault the SLAM health, tracker states, planner modes
and reacquisition; ground truth enters only here. `fault_schedule` builds `--faults` overrides.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msotq.errors import InputError

FAULT_NAMES = ("lidar", "camera", "target")
DEFAULT_FAULT_DURATION_S = {"lidar": 2.0, "camera": 5.0, "target": 10.0}  # the figures
# `--faults standard`: the three faults one after another, each fraction of the run in; the
# last ends at 0.55 D + 10 s, which leaves a 45 s run 10 s to recover.
STANDARD_START_FRACTION = {"lidar": 0.18, "camera": 0.33, "target": 0.55}
STANDARD_MIN_DURATION_S = 30.0
EVENT_NAMES = {"lidar": "lidar dropout", "camera": "camera blackout", "target": "target hidden"}


@dataclass(frozen=True)
class FaultWindow:
    name: str  # lidar | camera | target
    start_s: float
    duration_s: float

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


def parse_faults(spec: str, run_duration_s: float) -> list[FaultWindow]:
    """`standard`, `none`, or a comma list `NAME@START[:DURATION]` (seconds; NAME one of
    lidar, camera, target; DURATION defaults to 2, 5 and 10 s)."""
    spec = spec.strip()
    if spec in ("", "none"):
        return []
    if spec == "standard":
        if run_duration_s < STANDARD_MIN_DURATION_S:
            raise InputError(f"--faults standard: needs --duration >= {STANDARD_MIN_DURATION_S:.0f} s to fit the three "
                             f"faults and a recovery, got {run_duration_s:g}")
        return [FaultWindow(n, round(STANDARD_START_FRACTION[n] * run_duration_s, 2), DEFAULT_FAULT_DURATION_S[n])
                for n in FAULT_NAMES]
    out: list[FaultWindow] = []
    for item in spec.split(","):
        name, _, when = item.strip().partition("@")
        start, _, dur = when.partition(":")
        try:
            if name not in FAULT_NAMES:
                raise ValueError
            w = FaultWindow(name, float(start), float(dur) if dur else DEFAULT_FAULT_DURATION_S[name])
        except ValueError:
            raise InputError(f"--faults: expected 'standard', 'none' or NAME@START[:DURATION] items with NAME in "
                             f"{', '.join(FAULT_NAMES)} (e.g. lidar@10,camera@20:5), got {item.strip()!r}") from None
        if not (0 <= w.start_s < run_duration_s) or w.duration_s <= 0:
            raise InputError(f"--faults: {item.strip()!r} must start within the run (0 to {run_duration_s:g} s) "
                             f"and last > 0 s")
        if any(o.name == name for o in out):
            raise InputError(f"--faults: {name} given twice; one window per fault")
        out.append(w)
    return out


def fault_overrides(windows: list[FaultWindow]) -> dict:
    """The config overrides (nested dicts for `load_config`) that inject the windows."""
    sim_faults: dict = {}
    mission: dict = {}
    for w in windows:
        if w.name == "lidar":
            sim_faults.update(lidar_dropout_start_s=w.start_s, lidar_dropout_duration_s=w.duration_s)
        elif w.name == "camera":
            sim_faults.update(camera_blackout_start_s=w.start_s, camera_blackout_duration_s=w.duration_s)
        else:
            mission.update(target_hidden_start_s=w.start_s, target_hidden_duration_s=w.duration_s)
    out: dict = {}
    if sim_faults:
        out["sim"] = {"faults": sim_faults}
    if mission:
        out["mission"] = mission
    return out


def configured_faults(cfg) -> list[FaultWindow]:  # noqa: ANN001 - MsotqConfig
    f, m = cfg.sim.faults, cfg.mission
    out = []
    if f.lidar_dropout_start_s >= 0 and f.lidar_dropout_duration_s > 0:
        out.append(FaultWindow("lidar", f.lidar_dropout_start_s, f.lidar_dropout_duration_s))
    if f.camera_blackout_start_s >= 0 and f.camera_blackout_duration_s > 0:
        out.append(FaultWindow("camera", f.camera_blackout_start_s, f.camera_blackout_duration_s))
    if m.target_hidden_start_s >= 0 and m.target_hidden_duration_s > 0:
        out.append(FaultWindow("target", m.target_hidden_start_s, m.target_hidden_duration_s))
    return out


def _first_true_at_or_after(t: np.ndarray, mask: np.ndarray, t0: float) -> float:
    idx = np.flatnonzero(mask & (t >= t0 - 1e-9))
    return float(t[idx[0]]) if len(idx) else float("nan")


def _states_in_order(labels: list[str]) -> list[str]:
    out: list[str] = []
    for x in labels:
        if not out or out[-1] != x:
            out.append(x)
    return out


def fault_report(w: FaultWindow, t: np.ndarray, tracked: np.ndarray, detected: np.ndarray, track_status: list[str],
                 planner_mode: list[str], position_error_m: np.ndarray, keyframes: np.ndarray,
                 keyframes_without_lio: np.ndarray, pose_age_s: np.ndarray, recover_window_s: float = 3.0) -> dict:
    """One fault's report.json entry: behaviour during it and recovery after. `tracked` is claimed and
    within tolerance of the truth; `position_error_m` is the fused pose's error in the evaluation frame."""
    t = np.asarray(t, float)
    end_run = float(t[-1]) if len(t) else float("nan")
    during = (t >= w.start_s - 1e-9) & (t < w.end_s - 1e-9)
    before = (t >= w.start_s - 2.0) & (t < w.start_s - 1e-9)
    after = (t >= w.end_s - 1e-9) & (t < w.end_s + recover_window_s)
    tracked = np.asarray(tracked, bool)
    status = np.asarray(track_status)
    modes = np.asarray(planner_mode)
    err = np.asarray(position_error_m, float)
    rep: dict = {"fault": EVENT_NAMES[w.name], "start_s": w.start_s, "end_s": w.end_s, "duration_s": w.duration_s,
                 "completed": bool(end_run >= w.end_s)}
    if not during.any():
        rep["note"] = "the run ended before the fault"
        return rep

    def nanmax(x: np.ndarray) -> float:
        x = x[np.isfinite(x)]
        return float(x.max()) if len(x) else float("nan")

    rep["tracked_before_fraction"] = float(tracked[before].mean()) if before.any() else float("nan")
    rep["tracked_during_fraction"] = float(tracked[during].mean())
    rep["detected_during_fraction"] = float(np.asarray(detected, bool)[during].mean())
    rep["tracker_states_during"] = _states_in_order(list(status[during]))
    rep["planner_modes_during"] = _states_in_order(list(modes[during]))
    rep["planner_modes_after"] = _states_in_order(list(modes[after]))
    t_back = _first_true_at_or_after(t, tracked, w.end_s)
    rep["tracked_again_after_end_s"] = t_back - w.end_s if np.isfinite(t_back) else float("nan")
    # Reacquisition: from the end of the fault to the first tracked sample, if tracking was
    # lost meanwhile; a target tracked straight through the fault was never lost.
    rep["target_lost_during"] = bool((~tracked[during]).any())
    kf = np.asarray(keyframes, np.int64)
    nolio = np.asarray(keyframes_without_lio, np.int64)
    new_kf = np.diff(kf, prepend=kf[:1])
    new_lidar_kf = new_kf - np.diff(nolio, prepend=nolio[:1])  # keyframes with a LiDAR measurement
    t_lidar = _first_true_at_or_after(t, new_lidar_kf > 0, w.end_s)
    rep["slam"] = {
        "keyframes_during": int(new_kf[during].sum()),
        "keyframes_without_lidar_during": int((new_kf - new_lidar_kf)[during].sum()),
        "lidar_keyframe_after_end_s": t_lidar - w.end_s if np.isfinite(t_lidar) else float("nan"),
        "max_dead_reckoning_s": nanmax(np.asarray(pose_age_s, float)[during | after]),
        "position_error_before_m": nanmax(err[before]) if before.any() else float("nan"),
        "position_error_max_during_m": nanmax(err[during]),
        "position_error_max_after_m": nanmax(err[after]) if after.any() else float("nan"),
    }
    rep["recovered"] = _recovered(w, rep)
    rep["what_the_stack_did"] = _in_words(w, rep)
    return rep


def _recovered(w: FaultWindow, r: dict) -> bool:
    if not r["completed"]:
        return False
    # SLAM is back when LiDAR keyframes come again and the pose lies within half a metre of the
    # truth (about the tracker's association gate).
    slam_ok = np.isfinite(r["slam"]["lidar_keyframe_after_end_s"]) and r["slam"]["position_error_max_after_m"] <= 0.5
    if w.name == "lidar":
        return bool(slam_ok)
    return bool(slam_ok and np.isfinite(r["tracked_again_after_end_s"]))


def _in_words(w: FaultWindow, r: dict) -> str:
    s = r["slam"]
    parts = [f"SLAM: {s['keyframes_during']} keyframes during ({s['keyframes_without_lidar_during']} without LiDAR), "
             f"LiDAR keyframes again {s['lidar_keyframe_after_end_s']:.1f} s after the end, "
             f"IMU-only prediction up to {s['max_dead_reckoning_s']:.1f} s, "
             f"position error {s['position_error_before_m']:.2f} m before, {s['position_error_max_during_m']:.2f} m max "
             f"during, {s['position_error_max_after_m']:.2f} m max after"]
    parts.append(f"tracker: {' -> '.join(r['tracker_states_during'])} (tracked {100 * r['tracked_during_fraction']:.0f}% "
                 f"of the fault)")
    parts.append(f"planner: {' -> '.join(r['planner_modes_during'])}")
    back = r["tracked_again_after_end_s"]
    if r["tracked_before_fraction"] == 0.0:
        parts.append("the target was already lost when the fault began")
    if not r["target_lost_during"]:
        parts.append("target held throughout")
    elif np.isfinite(back):
        parts.append(f"target tracked again {back:.1f} s after the fault ended")
    else:
        parts.append("target not tracked again before the run ended")
    return "; ".join(parts)
