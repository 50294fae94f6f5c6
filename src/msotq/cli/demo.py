"""`msotq demo`: the default closed-loop scenario, headless (what `make demo` runs)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def demo(
    out: Path = typer.Option(Path("out/demo"), "--out", "-o", help="Output folder."),
    duration: float = typer.Option(60.0, help="Simulated seconds."),
    scenario: str = typer.Option("default", help="default | corridor | blocks | open | crowd"),
    seed: int = typer.Option(1, help="World and route seed."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config overrides."),
    record: bool = typer.Option(False, "--record", help="Also write run.rrd (rerun) and bag/ (ROS 2 MCAP)."),
    faults: str = typer.Option("none", help="none | standard | NAME@START[:DURATION],... (see msotq track)."),
) -> None:
    """The A1 follows the Husky with the whole stack; report, figures and maps go to --out."""
    from msotq.cli.track import run_and_report

    run_and_report(scenario, seed, duration, out, config, record=record, faults=faults)
