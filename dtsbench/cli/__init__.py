"""The ``dtsbench`` command: one sub-command per job, each in a module of this package.

Every module registers its commands on ``app``; ``main`` turns a DtsbenchError into one line on
stderr and exit status 2 (never a traceback for bad input).
"""
from __future__ import annotations

import importlib
import sys

import typer

app = typer.Typer(
    name="dtsbench",
    help=(
        "dtsbench: a streaming benchmark for temporally consistent LiDAR semantic segmentation.\n\n"
        "Streams KITTI-format sequences scan by scan through a segmenter and a temporal fuser, "
        "and scores class-wise IoU (accumulated over each sequence), temporal consistency and "
        "latency-aware streaming IoU. With no data path it uses the embedded simulated benchmark."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Each module adds its commands to ``app`` on import, in this order (the order of ``--help``).
_COMMAND_MODULES = ("data", "sim", "evaluate", "train", "render")
for _name in _COMMAND_MODULES:
    importlib.import_module(f"dtsbench.cli.{_name}")


def main(argv: list[str] | None = None) -> int:
    from dtsbench.errors import DtsbenchError

    try:
        app(args=argv, standalone_mode=False)
    except DtsbenchError as exc:
        typer.echo(f"dtsbench: error: {exc}", err=True)
        return 2
    except KeyboardInterrupt:
        typer.echo("dtsbench: interrupted", err=True)
        return 130
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except SystemExit as exc:
        return int(exc.code or 0)
    except Exception as exc:  # click usage errors arrive here in non-standalone mode
        import click

        if isinstance(exc, click.exceptions.ClickException):
            exc.show()
            return exc.exit_code
        if isinstance(exc, click.exceptions.Abort):
            typer.echo("dtsbench: aborted", err=True)
            return 1
        raise
    return 0


def entry() -> None:
    sys.exit(main())
