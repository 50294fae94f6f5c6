"""JSON output of run results: NumPy scalars and arrays as plain numbers and lists."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def json_default(o: object) -> object:
    """`json.dumps(..., default=json_default)`: NumPy values as Python ones, anything else as its str."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def write_json(path: Path, obj: object) -> Path:
    """Write `obj` indented by one space (the project's result files), NumPy values converted."""
    path.write_text(json.dumps(obj, indent=1, default=json_default))
    return path
