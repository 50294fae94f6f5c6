"""`msotq demo`: the interim demo, a short recording with a summary and figures.

The closed loop replaces it once the mission runs; until then it shows the simulator.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from msotq.cli.common import check_duration, prepare_out_dir


def demo(
    out: Path = typer.Option(Path("out/demo"), "--out", "-o", help="Output folder."),
    duration: float = typer.Option(15.0, help="Simulated seconds."),
    scenario: str = typer.Option("default", help="default | corridor | blocks | open"),
    seed: int = typer.Option(1, help="World and route seed."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config overrides."),
) -> None:
    """Record a short run of the default scenario and draw its figures."""
    from msotq.config import load_config, save_config

    check_duration(duration)
    cfg = load_config(config, overrides={"sim": {"world": {"scenario": scenario}}})
    out_dir = prepare_out_dir(out)
    save_config(cfg, out_dir)
    from msotq.sim.demo import run_demo

    typer.echo(run_demo(cfg, seed=seed, duration_s=duration, out_dir=out_dir))
