"""The facts of the machine that a run's numbers depend on: CPU, SIMD extensions and BLAS
kernels; runs compare bit for bit only where these agree (docs/decisions/bench-machine-determinism.md)."""

from __future__ import annotations

import ctypes
import glob
import platform
import subprocess
from pathlib import Path

import numpy as np

import msotq

SIMD_FLAGS = ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16")


def blas_core() -> str:
    """The kernel set NumPy's bundled OpenBLAS chose for this CPU (Haswell, SkylakeX, Zen, ...;
    OPENBLAS_CORETYPE overrides it); "" when NumPy links another BLAS."""
    libdir = Path(np.__file__).resolve().parent.parent / "numpy.libs"
    for path in sorted(glob.glob(str(libdir / "*openblas*.so*"))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                return fn().decode()
    return ""


def cpu_facts() -> dict[str, object]:
    """CPU model, the SIMD extensions in SIMD_FLAGS it has, and the BLAS kernel set."""
    cpu = platform.processor() or ""
    simd: list[str] = []
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():  # the first core's lines
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                simd = [f for f in SIMD_FLAGS if f in flags]
            elif not line.strip():
                break
    except OSError:
        pass
    return {"cpu": cpu, "simd": simd, "blas_core": blas_core()}


def code_version() -> dict:
    """The package version and, from a git checkout, its commit ("+dirty" if uncommitted), so that a
    report names the code that made it even when the code moves on during a long sweep."""
    out = {"msotq": msotq.__version__, "git_commit": None}
    here = Path(msotq.__file__).resolve().parent
    try:
        top = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True, cwd=here,
                             timeout=5, check=False).stdout.strip()
        # Only our own checkout: an installed copy inside some other repository (a venv in a
        # user's project) must not report that repository's commit.
        if not top or (Path(top) / "src" / "msotq").resolve() != here:
            return out
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=here,
                                timeout=5, check=False)
        if commit.returncode == 0 and commit.stdout.strip():
            dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "."],
                                   capture_output=True, text=True, cwd=here, timeout=5, check=False)
            out["git_commit"] = commit.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass  # not a checkout (an installed wheel), or no git: the version alone
    return out
