"""The command line runs NumPy's BLAS on one thread unless the user asks for more."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = "import os, msotq.cli; print(os.environ['OMP_NUM_THREADS'], os.environ['OPENBLAS_NUM_THREADS'])"


@pytest.mark.parametrize("given,expected", [(None, "1 1"), ("3", "3 1")])
def test_the_cli_defaults_blas_threads_to_one_and_keeps_the_users_choice(given: str | None, expected: str) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    if given is not None:
        env["OMP_NUM_THREADS"] = given
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == expected.split()


def test_numpy_is_not_loaded_before_the_thread_defaults_are_set() -> None:
    """OpenBLAS reads the variables once, when NumPy loads: importing the CLI must not load it first."""
    probe = "import sys, msotq.cli; print('numpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
