"""`msotq demo`: the default closed-loop scenario, headless (what `make demo` runs)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from msotq.cli.common import check_duration, prepare_out_dir


def demo(
    out: Path = typer.Option(Path("out/demo"), "--out", "-o", help="Output folder."),
    duration: float = typer.Option(60.0, help="Simulated seconds."),
    scenario: str = typer.Option("default", help="default | corridor | blocks | open"),
    seed: int = typer.Option(1, help="World and route seed."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config overrides."),
) -> None:
    """The A1 follows the Husky with the whole stack; report, figures and maps go to --out."""
    from msotq.cli.track import summary_line
    from msotq.config import load_config

    check_duration(duration)
    cfg = load_config(config, overrides={"sim": {"world": {"scenario": scenario}}})
    out_dir = prepare_out_dir(out)
    from msotq.mission import run_mission

    res = run_mission(cfg, seed, duration, out_dir, progress=True)
    typer.echo(summary_line(res.report))
    typer.echo(f"wrote {', '.join(sorted(res.files))} to {out_dir}")

