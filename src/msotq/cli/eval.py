"""`msotq eval ...`: trajectory metrics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from msotq.cli.common import prepare_out_dir

app = typer.Typer(no_args_is_help=True, help="Evaluate estimates against ground truth.")


def _read(path: Path, fmt: str, stamps_from: Optional[Path]):
    from msotq.errors import InputError
    from msotq.io.tum import read_kitti_poses, read_times, read_tum

    if fmt == "tum":
        return read_tum(path)
    if fmt == "kitti":
        stamps = read_times(stamps_from) if stamps_from is not None else None
        return read_kitti_poses(path, stamps)
    raise InputError(f"--format: expected tum or kitti, got {fmt!r}")


@app.command("ape")
def ape_cmd(
    gt: Path = typer.Argument(..., help="Ground-truth trajectory file."),
    est: Path = typer.Argument(..., help="Estimated trajectory file."),
    align: bool = typer.Option(True, "--align/--no-align", help="SE(3) Umeyama alignment (no scale), as evo's -a."),
    fmt: str = typer.Option("tum", "--format", help="tum | kitti (KITTI: poses matched by line, or by --times)."),
    times: Optional[Path] = typer.Option(None, "--times", help="KITTI times.txt giving each line's stamp."),
    max_diff: float = typer.Option(0.01, "--max-diff", help="Largest stamp difference to pair poses, s."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Folder for ape.json and config.yaml."),
) -> None:
    """Translation APE (m): mean, median, min, RMSE, max - the statistics of `evo_ape ... -a`."""
    from msotq.config import load_config, save_config
    from msotq.eval.ape import ape

    gt_traj = _read(gt, fmt, times)
    est_traj = _read(est, fmt, times)
    res = ape(gt_traj, est_traj, align=align, max_time_diff_s=max_diff)
    length_m = gt_traj.path_length_m()
    typer.echo(f"APE (translation, m) over {res.n} poses{' after SE(3) alignment' if align else ''}:")
    for key in ("mean", "median", "min", "rmse", "max", "std"):
        typer.echo(f"  {key:<7}{getattr(res, key):.6f}")
    if length_m > 0:
        typer.echo(f"  rmse / ground-truth path length {length_m:.2f} m = {100 * res.rmse / length_m:.3f} %")
    if out is not None:
        out_dir = prepare_out_dir(out)
        report = {"gt": str(gt), "est": str(est), "align": align, "format": fmt, "max_diff_s": max_diff,
                  "gt_path_length_m": length_m, **res.to_dict()}
        (out_dir / "ape.json").write_text(json.dumps(report, indent=2) + "\n")
        save_config(load_config(), out_dir)
