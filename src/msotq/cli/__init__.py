"""The `msotq` command line: thin over library functions. Heavy imports sit inside commands."""

from __future__ import annotations

import os

# One BLAS / OpenMP thread unless the user asks for more, set before NumPy loads: the stack's matrices
# are small, so a second OpenBLAS thread only spins, nearly doubling the stack's CPU time for the
# same wall time (docs/decisions/cli-blas-threads.md).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from pathlib import Path
from typing import Optional

import typer

from msotq import __version__
from msotq.errors import InputError, MsotqError

app = typer.Typer(add_completion=False, no_args_is_help=True, help="MSOT-Q: quadruped SLAM and target tracking.")


def _version_callback(value: bool) -> None:
    if value:
        from msotq import _core  # proves that the extension loads

        typer.echo(f"msotq {__version__} (core {_core.__core_version__})")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version_callback, is_eager=True,
                                 help="Print the version and check that the C++ core loads."),
) -> None:
    """MSOT-Q command line."""


@app.command("dump-config")
def dump_config(
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML file to merge over the defaults."),
    explain: bool = typer.Option(False, "--explain", help="Precede each setting with its description as a comment."),
) -> None:
    """Print the effective configuration (the defaults, or a file merged over them) as YAML."""
    from msotq.config import config_to_yaml, explained_yaml, load_config

    cfg = load_config(config)
    typer.echo(explained_yaml(cfg) if explain else config_to_yaml(cfg), nl=False)


def _register_subcommands() -> None:
    from msotq.cli import sim

    app.add_typer(sim.app, name="sim")
    from msotq.cli import demo as demo_cli

    app.command("demo")(demo_cli.demo)
    from msotq.cli import detector as detector_cli

    app.add_typer(detector_cli.app, name="detector")
    from msotq.cli import eval as eval_cli

    app.add_typer(eval_cli.app, name="eval")
    from msotq.cli import slam as slam_cli

    app.command("slam")(slam_cli.slam)
    from msotq.cli import track as track_cli

    app.command("track")(track_cli.track)
    from msotq.cli import bench as bench_cli

    app.add_typer(bench_cli.app, name="bench")
    from msotq.cli import bag as bag_cli

    app.add_typer(bag_cli.app, name="bag")


_register_subcommands()


def main(argv: list[str] | None = None) -> int:
    """Entry point: known errors become one line on stderr, exit 2 for bad input, 1 at run time.
    Usage errors keep typer's exit 2; the console script calls `sys.exit(main())`, tests `main([...])`."""
    try:
        app(args=argv, prog_name="msotq")
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    except InputError as e:
        typer.echo(f"error: {e}", err=True)
        return 2
    except MsotqError as e:
        typer.echo(f"error: {e}", err=True)
        return 1
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        return 130
    return 0
