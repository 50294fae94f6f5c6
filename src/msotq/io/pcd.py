"""Point Cloud Data files (PCL's .pcd, v0.7): binary writer, ascii/binary reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from msotq.errors import DataError

_PCD_TYPES = {("F", 4): np.float32, ("F", 8): np.float64, ("U", 1): np.uint8, ("U", 2): np.uint16,
              ("U", 4): np.uint32, ("U", 8): np.uint64, ("I", 1): np.int8, ("I", 2): np.int16,
              ("I", 4): np.int32, ("I", 8): np.int64}


def write_pcd(path: str | Path, points: np.ndarray, intensity: np.ndarray | None = None) -> Path:
    """Write N x 3 points (and optional N intensities) as binary PCD v0.7 with float32 fields."""
    p = Path(path)
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"write_pcd: points: expected shape (N, 3), got {pts.shape}")
    n = pts.shape[0]
    names = ["x", "y", "z"]
    cols = [pts[:, 0], pts[:, 1], pts[:, 2]]
    if intensity is not None:
        inten = np.asarray(intensity, dtype=np.float32).reshape(-1)
        if inten.shape[0] != n:
            raise ValueError(f"write_pcd: intensity: expected {n} values, got {inten.shape[0]}")
        names.append("intensity")
        cols.append(inten)
    rec = np.empty(n, dtype=[(c, "<f4") for c in names])
    for c, v in zip(names, cols):
        rec[c] = v
    k = len(names)
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(names)}\nSIZE {' '.join(['4'] * k)}\nTYPE {' '.join(['F'] * k)}\n"
        f"COUNT {' '.join(['1'] * k)}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {n}\nDATA binary\n"
    )
    with p.open("wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())
    return p


def read_pcd(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a PCD file (ascii or binary): (points (N,3) float64, intensity (N,) float32 or None).
    Other fields are ignored (`read_pcd_record` keeps them)."""
    rec = read_pcd_record(path)
    pts = np.column_stack([rec["x"], rec["y"], rec["z"]]).astype(np.float64)
    inten = rec["intensity"].astype(np.float32) if "intensity" in (rec.dtype.names or ()) else None
    return pts, inten


def read_pcd_record(path: str | Path) -> np.ndarray:
    """Every field of a PCD file, one record per point (a repeated name gets a `__k` suffix).
    `binary_compressed` raises DataError (use `pcl_convert_pcd_ascii_binary`)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise DataError(f"{p}: cannot read PCD file ({e.strerror or e})") from e
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise DataError(f"{p}: PCD header: expected a 'DATA' line, the file ended first")
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        names = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(names))]
        n = int(header["POINTS"][0]) if "POINTS" in header else \
            int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0])
        data_kind = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as e:
        raise DataError(f"{p}: PCD header: expected FIELDS, SIZE, TYPE and POINTS lines ({e})") from e
    if not (len(names) == len(sizes) == len(types) == len(counts)):
        raise DataError(f"{p}: PCD header: FIELDS, SIZE, TYPE and COUNT must have the same length")
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise DataError(f"{p}: PCD header: field '{axis}' missing; expected x, y, z")
    dtype_fields = []
    for name, size, typ, count in zip(names, sizes, types, counts):
        base = _PCD_TYPES.get((typ.upper(), size))
        if base is None:
            raise DataError(f"{p}: PCD field '{name}': unsupported TYPE {typ} SIZE {size}")
        dt = np.dtype(base).newbyteorder("<")
        dtype_fields.append((name, dt, (count,)) if count > 1 else (name, dt))
    # Duplicate names happen (PCL's '_' padding fields); make them unique for NumPy.
    seen: dict[str, int] = {}
    uniq = []
    for f in dtype_fields:
        k = seen.get(f[0], 0)
        seen[f[0]] = k + 1
        uniq.append((f[0] if k == 0 else f"{f[0]}__{k}",) + f[1:])
    dtype = np.dtype(uniq)
    if data_kind == "binary":
        need = n * dtype.itemsize
        if len(raw) - pos < need:
            raise DataError(f"{p}: PCD data truncated: expected {need} bytes for {n} points, "
                            f"got {len(raw) - pos}")
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=pos)
    elif data_kind == "ascii":
        rows = [r.split() for r in raw[pos:].decode("ascii", errors="replace").splitlines() if r.strip()]
        if len(rows) < n:
            raise DataError(f"{p}: PCD data truncated: expected {n} points, got {len(rows)}")
        ncol = sum(counts)
        try:
            flat = np.array([[float(v) for v in r[:ncol]] for r in rows[:n]], dtype=np.float64)
        except ValueError as e:
            raise DataError(f"{p}: PCD ascii data: expected numbers ({e})") from e
        if flat.shape != (n, ncol):
            raise DataError(f"{p}: PCD ascii data: expected {ncol} values per point")
        rec = np.zeros(n, dtype=dtype)
        col = 0
        for (name, *_), count in zip(uniq, counts):
            rec[name] = flat[:, col] if count == 1 else flat[:, col:col + count]
            col += count
    else:
        raise DataError(f"{p}: PCD DATA '{data_kind}': expected ascii or binary")
    return rec
