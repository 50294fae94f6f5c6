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
    from msotq.app.slam_table import MODES, bench_dataset, markdown, ratios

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
    (out_dir / "table1.json").write_text(json.dumps({"rows": [r.to_dict() for r in rows], "ratios": ratios(rows)},
                                                    indent=1, default=str))
    typer.echo(table)


@app.command("track")
def bench_track(
    seeds: Optional[str] = typer.Option(None, help="Seeds: ranges and lists, e.g. 1-20 or 1,4,7 (default 1-10, "
                                                   "or the suite's)."),
    scenarios: Optional[str] = typer.Option(None, help="Comma-separated scenarios; each runs every seed "
                                                       "(default: default); not with --suite."),
    duration: Optional[float] = typer.Option(None, help="Simulated seconds per run (default 300, or the suite's)."),
    suite: Optional[str] = typer.Option(None, help="A fixed suite: 'eval' (held out, with bars per scenario) or "
                                                   "'tuning' (the seeds defaults are tuned on)."),
    out: Path = typer.Option(Path("out/bench_track"), "--out", "-o", help="Output folder."),
    workers: int = typer.Option(2, help="Local worker processes."),
    ray_address: Optional[str] = typer.Option(None, "--ray-address",
                                              help="Run on Ray instead: 'local' or a cluster address (extra: ray)."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config overrides."),
) -> None:
    """Scenario sweep: success rate and median tracking metrics over many closed-loop runs."""
    from msotq.cli.common import check_duration
    from msotq.config import config_to_yaml, load_config, save_config
    from msotq.errors import InputError
    from msotq.app.eval_suite import case_config, get_suite, suite_jobs
    from msotq.app.scenario_sweep import Job, aggregate, markdown, parse_seeds, run_sweep, write_sweep

    if duration is not None:
        check_duration(duration)
    if workers < 1:
        raise InputError(f"--workers: expected at least 1, got {workers}")
    seed_list = parse_seeds(seeds) if seeds is not None else None
    cfg = load_config(config)
    chosen = get_suite(suite) if suite is not None else None
    if chosen is not None:
        if scenarios is not None:
            raise InputError("--scenarios: a suite fixes its scenarios; leave --scenarios out with --suite")
        for case in chosen.cases:  # validate every case's config before starting anything
            case_config(cfg, case)
    else:
        names = [s.strip() for s in (scenarios or "default").split(",") if s.strip()]
        for name in names:
            load_config(config, overrides={"sim": {"world": {"scenario": name}}})
    out_dir = prepare_out_dir(out)
    save_config(cfg, out_dir)
    if chosen is not None:
        jobs = suite_jobs(chosen, cfg, str(out_dir), seed_list, duration)
    else:
        text = config_to_yaml(cfg)
        jobs = [Job(sc, sd, duration or 300.0, str(out_dir / f"{sc}_seed{sd}"), text)
                for sc in names for sd in (seed_list or list(range(1, 11)))]
    rows = run_sweep(jobs, workers=workers, ray_address=ray_address)
    agg = aggregate(rows)
    write_sweep(out_dir, rows, agg)
    typer.echo(markdown(rows, agg) if chosen is None else _write_suite(out_dir, chosen, rows))


def _write_suite(out_dir: Path, suite, rows: list[dict]) -> str:
    """suite.md and suite.json: one table per case against its bars; returns the tables."""
    from msotq.app.eval_suite import suite_markdown, suite_summary

    table = suite_markdown(suite, rows)
    (out_dir / "suite.md").write_text(table + "\n")
    (out_dir / "suite.json").write_text(json.dumps({"suite": suite.name, "cases": suite_summary(suite, rows),
                                                    "runs": rows}, indent=1, default=str))
    return table


@app.command("merge")
def bench_merge(
    sweeps: List[Path] = typer.Argument(..., help="Folders of `msotq bench track` runs (each with sweep.json)."),
    out: Path = typer.Option(Path("out/bench_merge"), "--out", "-o", help="Output folder for the merged table."),
    suite: Optional[str] = typer.Option(None, help="Also tabulate the runs as this suite's cases, against its bars."),
) -> None:
    """One table from several sweeps: halves run at different times or on different machines."""
    from msotq.app.eval_suite import get_suite
    from msotq.app.scenario_sweep import aggregate, markdown, merge_sweeps, write_sweep

    chosen = get_suite(suite) if suite is not None else None
    rows = merge_sweeps(sweeps)
    out_dir = prepare_out_dir(out)
    agg = aggregate(rows)
    write_sweep(out_dir, rows, agg)
    typer.echo(markdown(rows, agg) if chosen is None else _write_suite(out_dir, chosen, rows))
