"""One closed-loop mission from the command line's point of view: build, run, report."""

from __future__ import annotations

from pathlib import Path

from msotq.config import MsotqConfig, save_config
from msotq.eval import report
from msotq.eval.report import RunReport
from msotq.eval.run_recording import RunRecorder
from msotq.mission.loop import Mission


def write_outputs(mission: Mission, out_dir: str | Path, interrupted: bool = False) -> RunReport:
    """Report, figures, trajectories, maps and config of a (possibly interrupted) run."""
    return report.write_outputs(mission.summary(), Path(out_dir), interrupted)


def run_mission(cfg: MsotqConfig, seed: int, duration_s: float, out_dir: str | Path, progress: bool = True,
                record: bool = False) -> RunReport:
    """Build, run and report one closed-loop mission; on Ctrl-C the report covers what ran.
    `record` also writes the rerun `.rrd` and the MCAP bag (`msotq.eval.run_recording`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out)
    mission = Mission(cfg, seed, duration_s)
    try:
        if record:
            mission.recorder = RunRecorder(out, cfg, mission.calibration)
        completed = mission.run(progress=progress)
        if mission.recorder is not None:
            mission.recorder.close()
        return write_outputs(mission, out, interrupted=not completed)
    finally:
        if mission.recorder is not None:
            mission.recorder.close()
        mission.close()
