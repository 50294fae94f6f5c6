"""`msotq track`: one closed-loop target-tracking run in simulation."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from msotq.cli.common import check_duration, prepare_out_dir


def track(
    scenario: str = typer.Option("default", help="default | corridor | blocks | open | crowd"),
    seed: int = typer.Option(1, help="World and route seed."),
    duration: float = typer.Option(60.0, help="Simulated seconds."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config overrides."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    record: bool = typer.Option(False, "--record", help="Also write run.rrd (rerun) and bag/ (ROS 2 MCAP)."),
    faults: str = typer.Option("none", help="Inject faults: none | standard (LiDAR 2 s, camera 5 s, target hidden "
                                            "10 s, one after another) | NAME@START[:DURATION],... with NAME in "
                                            "lidar, camera, target."),
) -> None:
    """Follow the target with the whole stack; writes report.json/.md, figures, TUM files,
    map.pcd, octomap.bt and config.yaml. Ctrl-C still writes the report up to that point."""
    run_and_report(scenario, seed, duration, out, config, progress, record, faults)


def run_and_report(scenario: str, seed: int, duration: float, out: Path, config: Optional[Path],
                   progress: bool = True, record: bool = False, faults: str = "none") -> None:
    """Check the arguments, run one mission, print its summary (shared with `msotq demo`)."""
    from msotq.config import load_config
    from msotq.eval.faults import fault_overrides, parse_faults

    check_duration(duration)
    overrides = fault_overrides(parse_faults(faults, duration))
    overrides.setdefault("sim", {})["world"] = {"scenario": scenario}
    cfg = load_config(config, overrides=overrides)
    out_dir = prepare_out_dir(out)
    from msotq.mission import run_mission

    res = run_mission(cfg, seed, duration, out_dir, progress=progress, record=record)
    typer.echo(summary_line(res.report))
    typer.echo(f"wrote {', '.join(sorted(res.files))} to {out_dir}")


def summary_line(r: dict) -> str:
    tr, sf = r.get("tracking", {}), r.get("safety", {})
    ape = r.get("slam_ape_m", {})
    parts = [f"{r.get('duration_s', 0):.1f} s" + (" (interrupted)" if r.get("interrupted") else "")]
    if tr:
        within = f" within {tr['tolerance_m']:.1f} m" if "tolerance_m" in tr else ""
        parts.append(f"tracked {100 * tr['tracked_fraction']:.0f}%{within} (longest {tr['longest_tracked_s']:.1f} s), "
                     f"losses {tr['losses']}, identity switches {tr.get('identity_switches', 'n/a')}, "
                     f"mean distance {tr['mean_following_distance_m']:.2f} m")
    if sf:
        parts.append(f"collisions {sf['collisions']}, falls {sf['falls']}")
    if "rmse" in ape:
        parts.append(f"APE RMSE {ape['rmse']:.3f} m")
    stack = r.get("compute_cpu_s_per_sim_s", {}).get("stack_total")
    if stack is not None:  # the real-time figure (#9's bar is 0.5), simulator excluded
        parts.append(f"stack {stack:.2f} CPU s per simulated s")
    for f in r.get("faults", []):
        parts.append(f"{f['fault']} at {f['start_s']:.1f} s: " + ("recovered" if f.get("recovered") else "NOT recovered"))
    return "; ".join(parts)
