"""`msotq bag ...`: filters over recordings (fault injection)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(no_args_is_help=True, help="Recording filters: inject sensor faults into a copy of a recording.")


def parse_window(text: str | None, option: str) -> tuple[float, float]:
    """'START:DURATION' in seconds -> (start, duration); None -> disabled (-1, 0)."""
    from msotq.errors import InputError

    if text is None:
        return -1.0, 0.0
    try:
        start, dur = (float(x) for x in text.split(":"))
    except ValueError:
        raise InputError(f"{option}: expected START:DURATION in seconds (e.g. 20:3), got {text!r}") from None
    if start < 0 or dur <= 0:
        raise InputError(f"{option}: expected START >= 0 and DURATION > 0, got {text!r}")
    return start, dur


@app.command("inject-faults")
def inject_faults(
    src: Path = typer.Argument(..., help="A sim recording folder (bag/ + calibration.yaml)."),
    out: Path = typer.Option(..., "--out", "-o", help="New recording folder to write."),
    lidar_dropout: Optional[str] = typer.Option(None, help="Drop the LiDAR over START:DURATION seconds."),
    camera_blackout: Optional[str] = typer.Option(None, help="Black every image over START:DURATION seconds."),
) -> None:
    """Copy a recording with the LiDAR dropped and/or the camera black over time windows."""
    from msotq.config.sim import FaultConfig
    from msotq.errors import InputError
    from msotq.io.bag_faults import inject_faults as run

    if lidar_dropout is None and camera_blackout is None:
        raise InputError("inject-faults: give --lidar-dropout and/or --camera-blackout")
    ls, ld = parse_window(lidar_dropout, "--lidar-dropout")
    cs, cd = parse_window(camera_blackout, "--camera-blackout")
    faults = FaultConfig(lidar_dropout_start_s=ls, lidar_dropout_duration_s=ld, camera_blackout_start_s=cs,
                         camera_blackout_duration_s=cd)
    rep = run(src, out, faults)
    typer.echo(f"{out}: dropped {rep.dropped or 'nothing'}, blacked {rep.blacked or 'nothing'}, "
               f"copied {rep.copied} messages (faults.json)")
