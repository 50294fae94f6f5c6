"""`msotq bench ...`: benchmarks that need the library (Table 1, scenario sweeps)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer

from msotq.cli.common import prepare_out_dir

app = typer.Typer(no_args_is_help=True, help="Benchmarks: SLAM Table 1, scenario sweeps.")


@app.command("slam")
def bench_slam(
    data: List[Path] = typer.Argument(..., help="Recordings with ground truth (sim folders, EuRoC, KITTI)."),
    out: Path = typer.Option(Path("out/bench_slam"), "--out", "-o", help="Output folder."),
    modes: str = typer.Option("fused,lio,vio,kiss-icp", "--modes", help="Comma-separated modes."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config overrides."),
) -> None:
    """APE MEAN/MEDIAN/MIN/RMSE per mode and recording (the paper's Table 1), as markdown and JSON."""
    from msotq.config import load_config, save_config
    from msotq.errors import InputError
    from msotq.eval.slam_bench import MODES, bench_dataset, markdown

    chosen = tuple(m.strip() for m in modes.split(",") if m.strip())
    unknown = [m for m in chosen if m not in MODES]
    if unknown:
        raise InputError(f"--modes: expected a subset of {','.join(MODES)}, got {','.join(unknown)}")
    cfg = load_config(config)
    out_dir = prepare_out_dir(out)
    save_config(cfg, out_dir)
    rows = []
    for path in data:
        typer.echo(f"{path}: running {', '.join(chosen)}", err=True)
        rows += bench_dataset(path, cfg, out_dir, chosen)
    table = markdown(rows)
    (out_dir / "table1.md").write_text(table + "\n")
    (out_dir / "table1.json").write_text(json.dumps([r.to_dict() for r in rows], indent=1, default=str))
    typer.echo(table)
