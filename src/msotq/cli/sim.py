"""`msotq sim ...`: simulated recordings."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from msotq.cli.common import check_duration, prepare_out_dir

app = typer.Typer(no_args_is_help=True, help="Simulated world and recordings.")


@app.command("record")
def record(
    scenario: str = typer.Option("default", help="default | corridor | blocks | open | crowd"),
    seed: int = typer.Option(1, help="World and route seed."),
    duration: float = typer.Option(20.0, help="Simulated seconds."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config overrides."),
    motion: Optional[str] = typer.Option(
        None, help="walking (the A1 trots, steered along the route by a path follower on its own "
                   "dead-reckoned pose) | kinematic (the base is set along the route each tick); "
                   "default: the config's sim.a1_motion.mode (walking)."),
    sensors: str = typer.Option("lidar,rgbd,stereo,imu", help="Comma-separated subset of lidar,rgbd,stereo,imu."),
) -> None:
    """Record a ROS 2 bag (MCAP) of LiDAR, RGB-D, stereo and IMU, with ground-truth TUM files."""
    from msotq.config import load_config, save_config

    check_duration(duration)
    from msotq.errors import InputError

    over: dict = {"world": {"scenario": scenario}}
    if motion is not None:
        if motion not in ("walking", "kinematic"):
            raise InputError(f"--motion: expected walking or kinematic, got {motion!r}")
        over["a1_motion"] = {"mode": motion}
    cfg = load_config(config, overrides={"sim": over})
    out_dir = prepare_out_dir(out)
    save_config(cfg, out_dir)

    from msotq.locomotion.walking import make_base_motion
    from msotq.sim.bag_recorder import record_run
    from msotq.sim.simulation import ALL_SENSORS

    chosen = frozenset(x.strip() for x in sensors.split(",") if x.strip())
    if not chosen or not chosen <= ALL_SENSORS:
        raise InputError(f"--sensors: expected a comma-separated subset of {sorted(ALL_SENSORS)}, got {sensors!r}")
    summary = record_run(cfg, seed=seed, duration_s=duration, out_dir=out_dir, sensors=chosen,
                         base_motion=make_base_motion(cfg, chosen))
    typer.echo(summary.to_text())


@app.command("preview")
def preview(
    out: Path = typer.Option(Path("out/preview"), "--out", "-o", help="Output folder."),
    duration: float = typer.Option(15.0, help="Simulated seconds."),
    scenario: str = typer.Option("default", help="default | corridor | blocks | open | crowd"),
    seed: int = typer.Option(1, help="World and route seed."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config overrides."),
) -> None:
    """A short recording of the world and sensors (no stack), with a summary and figures."""
    from msotq.config import load_config, save_config

    check_duration(duration)
    cfg = load_config(config, overrides={"sim": {"world": {"scenario": scenario}}})
    out_dir = prepare_out_dir(out)
    save_config(cfg, out_dir)
    from msotq.locomotion.walking import make_base_motion
    from msotq.sim.demo import run_demo

    typer.echo(run_demo(cfg, seed=seed, duration_s=duration, out_dir=out_dir, base_motion=make_base_motion(cfg)))
