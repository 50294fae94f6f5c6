"""The machine facts that reports and bench results carry (msotq.eval.machine)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from msotq.eval.machine import SIMD_FLAGS, cpu_facts


def test_cpu_facts_name_the_cpu_its_simd_and_its_blas_kernels() -> None:
    facts = cpu_facts()
    info = Path("/proc/cpuinfo")
    if info.exists():
        text = info.read_text()
        names = [ln.split(":", 1)[1].strip() for ln in text.splitlines() if ln.startswith("model name")]
        if names:
            assert facts["cpu"] == names[0]
        flags = next((set(ln.split(":", 1)[1].split()) for ln in text.splitlines() if ln.startswith("flags")), set())
        assert facts["simd"] == [f for f in SIMD_FLAGS if f in flags]
    assert isinstance(facts["blas_core"], str)


@pytest.mark.skipif(not list((Path(np.__file__).resolve().parent.parent / "numpy.libs").glob("*openblas*")),
                    reason="NumPy without its bundled OpenBLAS")
def test_blas_core_follows_openblas_coretype() -> None:
    """OPENBLAS_CORETYPE picks the kernels (on this project's machines it changed a closed-loop
    run: docs/decisions/bench-machine-determinism.md); the record must follow it."""
    code = "import json; from msotq.eval.machine import blas_core; print(json.dumps(blas_core()))"
    env = dict(os.environ, OPENBLAS_CORETYPE="Sandybridge")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == "Sandybridge"
    plain = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    out = subprocess.run([sys.executable, "-c", code], env=plain, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) not in ("", None)
