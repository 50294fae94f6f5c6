"""One root exception with a subclass per stage.

The CLI catches these once: `InputError` (and subclasses) exit with code 2, anything else
from here with code 1. Messages name the file, the field and what was expected.
"""

from __future__ import annotations


class MsotqError(Exception):
    """Root of every error MSOT-Q raises on purpose."""


class InputError(MsotqError):
    """Bad input from the user: a file, a field, an argument. Exit code 2."""


class ConfigError(InputError):
    """A configuration file or key is invalid."""


class DataError(InputError):
    """A dataset, bag or file cannot be read as the format says."""


class SimError(MsotqError):
    """The simulator failed at run time."""


class SlamError(MsotqError):
    """The SLAM failed at run time."""


class PerceptionError(MsotqError):
    """Detection or target estimation failed at run time."""


class PlanningError(MsotqError):
    """Planning or control failed at run time."""


def input_error(path: object, field: str, expected: str, got: object | None = None) -> InputError:
    """The standard message: which file, which field, what was expected (and what came)."""
    msg = f"{path}: field '{field}': expected {expected}"
    if got is not None:
        msg += f", got {got!r}"
    return InputError(msg)
