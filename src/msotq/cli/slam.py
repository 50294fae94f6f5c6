"""`msotq slam DATA --mode auto|fused|lio|lo|vio|vo|rgbd --out DIR`: odometry over a recording (thin over slam.runner)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from msotq.cli.common import prepare_out_dir


def slam(
    data: Path = typer.Argument(..., help="Recording: sim folder, ROS 1/2 bag, KITTI sequence, EuRoC or TUM RGB-D "
                                          "folder, Ouster or Velodyne .pcap, folder of .pcd/.ply/.bin scans."),
    mode: str = typer.Option("auto", "--mode", "-m",
                             help="auto | fused | lio | lo | vio | vo | rgbd. auto: fused with LiDAR, stereo and IMU, else the richest the data allows."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder."),
    no_deskew: bool = typer.Option(False, "--no-deskew", help="No de-skew (and no warning for clouds without per-point time)."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config overrides."),
    lidar_topic: Optional[str] = typer.Option(None, "--lidar-topic", help="PointCloud2 topic (default: found)."),
    imu_topic: Optional[str] = typer.Option(None, "--imu-topic", help="Imu topic (default: found)."),
    metadata: Optional[Path] = typer.Option(None, "--metadata",
                                            help="Ouster sensor metadata JSON (default: FILE.json beside the pcap, "
                                                 "or the bag's metadata topic)."),
    backend: str = typer.Option("auto", "--backend", help="auto | core | reference (NumPy, slow)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Estimate the trajectory and map; writes trajectory.tum (and .kitti), map.pcd, timing.json, config.yaml."""
    import logging

    from msotq.config import load_config
    from msotq.errors import InputError
    from msotq.io import open_dataset
    from msotq.slam.runner import RunOptions, run_odometry

    if backend not in ("auto", "core", "reference"):
        raise InputError(f"--backend: expected auto, core or reference, got {backend!r}")
    logging.basicConfig(level=logging.WARNING, format="warning: %(message)s")
    cfg = load_config(config)
    if no_deskew:
        cfg = cfg.model_copy(update={"lio": cfg.lio.model_copy(update={"deskew": False})})
    out_dir = prepare_out_dir(out)
    ds = open_dataset(data, lidar_topic=lidar_topic, imu_topic=imu_topic, deskew=not no_deskew, metadata=metadata,
                      tum_camera=cfg.vo.rgbd.tum_camera)
    res = run_odometry(ds, mode, cfg, out_dir, RunOptions(deskew=not no_deskew, backend=backend), progress=progress)
    traj = res.trajectory()
    typer.echo(f"{res.mode}: {len(traj)} poses, path {traj.path_length_m():.2f} m; wrote "
               + ", ".join(sorted(p.name for p in res.files.values())) + f" to {out_dir}")
    gt = ds.ground_truth()
    if gt is not None and len(traj) >= 3:
        _report_ape(gt, traj, ds, out_dir)
    for key in ("images_missing", "stereo_unpaired", "nan_points_dropped", "backwards_skipped", "incomplete_scans",
                "odometry_nan_points_dropped",
                "odometry_backwards_skipped", "odometry_imu_gaps", "odometry_degenerate_updates"):
        if res.stats.get(key):
            typer.echo(f"  {key}: {res.stats[key]}")


def _report_ape(gt, traj, ds, out_dir: Path) -> None:
    """APE against the dataset's own ground truth (SE(3) Umeyama on positions), to ape.json."""
    import json

    from msotq.errors import InputError
    from msotq.eval.ape import ape_clock_offset, ape_in_gt_frame

    try:
        res = ape_in_gt_frame(gt, traj, ds.T_base_gt)
    except InputError as e:
        typer.echo(f"  APE: not computed ({e})")
        return
    what = "positions" if ds.gt_positions_only else "poses"
    typer.echo(f"  APE RMSE {res.rmse:.4f} m over {res.n} poses against the ground-truth {what} "
               f"(max {res.max:.4f} m)")
    report = {"against": what, "T_base_gt": ds.T_base_gt.tolist(), **res.to_dict()}
    if ds.gt_positions_only:  # a tracker on its own clock (EuRoC's Leica): also with its offset fitted
        off = ape_clock_offset(gt, traj, ds.T_base_gt)
        typer.echo(f"  APE RMSE {off.result.rmse:.4f} m with the ground truth's clock offset fitted "
                   f"({off.offset_s:+.4f} s), positions interpolated")
        report["clock_offset_fitted"] = {"offset_s": off.offset_s, **off.result.to_dict()}
    (out_dir / "ape.json").write_text(json.dumps(report, indent=1) + "\n")
