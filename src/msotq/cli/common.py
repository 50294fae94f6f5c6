"""Argument checks shared by the commands; each raises InputError with a one-line reason."""

from __future__ import annotations

import math
import os
from pathlib import Path

from msotq.errors import InputError


def check_duration(duration_s: float, max_s: float = 24 * 3600.0) -> None:
    if not math.isfinite(duration_s) or duration_s <= 0 or duration_s > max_s:
        raise InputError(f"--duration: expected seconds in (0, {max_s:.0f}], got {duration_s}")


def prepare_out_dir(out: Path) -> Path:
    """Create the output folder and check that it is writable."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{out}: cannot create output folder ({e.strerror})") from e
    if not out.is_dir() or not os.access(out, os.W_OK):
        raise InputError(f"{out}: output folder is not writable")
    return out
