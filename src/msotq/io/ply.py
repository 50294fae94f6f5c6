"""PLY point clouds (ascii, binary little- or big-endian): the vertex element's x, y, z, its
intensity and its per-point time where the file has them."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from msotq.errors import DataError
from msotq.io.point_time import time_field_of

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
INTENSITY_FIELDS = ("intensity", "scalar_intensity", "reflectivity", "scalar_Intensity")


@dataclass(frozen=True)
class PlyCloud:
    points: np.ndarray  # (N, 3) float64
    intensity: np.ndarray | None  # (N,) float32
    time: np.ndarray | None  # (N,) float64, in the file's own unit
    time_field: str | None
    time_is_float: bool = True  # the property's declared type (decides the unit of a constant field)
    fields: tuple[str, ...] = ()  # every vertex property, in file order


def read_ply(path: str | Path) -> PlyCloud:
    """Read the vertex element of a PLY file; a DataError names the file and what is wrong."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise DataError(f"{p}: cannot read PLY file ({e.strerror or e})") from e
    if not raw.startswith(b"ply"):
        raise DataError(f"{p}: not a PLY file (expected 'ply' on the first line)")
    end = raw.find(b"end_header")
    if end < 0:
        raise DataError(f"{p}: PLY header: expected an 'end_header' line, the file ended first")
    body_start = raw.index(b"\n", end) + 1
    fmt, elements = _header(p, raw[:end].decode("ascii", errors="replace").splitlines())
    offset = 0 if fmt != "ascii" else None
    vertex = None
    text_rows = raw[body_start:].decode("ascii", errors="replace").split("\n") if fmt == "ascii" else None
    row = 0
    for name, count, props in elements:
        if fmt != "ascii" and vertex is not None:
            break  # the elements after the vertices are not needed
        if any(ptype == "list" for _, ptype in props):
            if fmt != "ascii":
                raise DataError(f"{p}: PLY element '{name}' with list properties before 'vertex': not supported")
            row += count
            continue
        dtype = np.dtype([(pname, (">" if fmt == "binary_big_endian" else "<") + ptype) for pname, ptype in props])
        if fmt == "ascii":
            rows = text_rows[row:row + count]
            row += count
            if name == "vertex":
                try:
                    vals = np.array([r.split()[:len(props)] for r in rows], dtype=np.float64)
                except ValueError as e:
                    raise DataError(f"{p}: PLY vertex data: expected {len(props)} numbers per row ({e})") from e
                if vals.shape != (count, len(props)):
                    raise DataError(f"{p}: PLY vertex data: expected {count} rows, got {vals.shape[0]}")
                vertex = {pname: vals[:, k] for k, (pname, _) in enumerate(props)}
        else:
            size = dtype.itemsize * count
            if body_start + offset + size > len(raw):
                raise DataError(f"{p}: PLY element '{name}': expected {count} × {dtype.itemsize} bytes, "
                                f"the file is truncated")
            if name == "vertex":
                arr = np.frombuffer(raw, dtype, count, body_start + offset)
                vertex = {pname: arr[pname].astype(np.float64) for pname, _ in props}
            offset += size
    if vertex is None:
        raise DataError(f"{p}: PLY file has no 'vertex' element")
    missing = [c for c in "xyz" if c not in vertex]
    if missing:
        raise DataError(f"{p}: PLY vertex element: expected properties x, y, z; missing {', '.join(missing)}")
    points = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1)
    inten_name = next((f for f in INTENSITY_FIELDS if f in vertex), None)
    time_name = time_field_of(tuple(vertex))
    types = dict(next(props for name, _, props in elements if name == "vertex"))
    return PlyCloud(points, vertex[inten_name].astype(np.float32) if inten_name else None,
                    vertex[time_name] if time_name else None, time_name,
                    time_is_float=bool(time_name) and types[time_name].startswith("f"), fields=tuple(vertex))


def _header(p: Path, lines: list[str]) -> tuple[str, list[tuple[str, int, list[tuple[str, str]]]]]:
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for line in lines[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1] if len(words) > 1 else ""
            if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise DataError(f"{p}: PLY format '{fmt}': expected ascii, binary_little_endian or binary_big_endian")
        elif words[0] == "element" and len(words) == 3:
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            if words[1] == "list":
                if elements[-1][0] == "vertex":
                    raise DataError(f"{p}: PLY vertex property '{words[-1]}': list properties are not supported")
                elements[-1][2].append((words[-1], "list"))  # a face list: never read
                continue
            if words[1] not in _PLY_TYPES:
                raise DataError(f"{p}: PLY property '{words[-1]}': unknown type '{words[1]}'")
            elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
    if fmt is None:
        raise DataError(f"{p}: PLY header: expected a 'format' line")
    return fmt, elements
