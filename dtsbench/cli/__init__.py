"""The ``dtsbench`` command: the modules of this package register its sub-commands on ``app``.

``main`` turns a DtsbenchError into one line on stderr and exit status 2 (never a traceback for bad input).
"""
from __future__ import annotations

import contextlib
import importlib
import sys
import traceback
import warnings

import typer
from typer import _click   # typer's own copy of click (pinned in pyproject): its usage errors

app = typer.Typer(name="dtsbench", no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False, help=(
    "dtsbench: a streaming benchmark for temporally consistent LiDAR semantic segmentation.\n\n"
    "Streams KITTI-format sequences scan by scan through a segmenter and a temporal fuser, "
    "and scores class-wise IoU (accumulated over each sequence), temporal consistency and "
    "latency-aware streaming IoU. With no data path it uses the embedded simulated benchmark."))

# Each module adds its commands to ``app`` on import, in this order (the order of ``--help``).
for _name in ("data", "evaluate", "train", "render", "sweep", "kernels"):
    importlib.import_module(f"dtsbench.cli.{_name}")


@contextlib.contextmanager
def one_line_warnings(ignored: "dict[str, int] | None" = None):
    """Every Python warning as ONE line ``dtsbench: warning: ...`` on stderr, around any progress bar; numba's
    notice of an old TBB layer is dropped. ``ignored``: add every IgnoredInputWarning's points and files to it."""

    def show(message, category, filename, lineno, file=None, line=None):
        from tqdm import tqdm
        for key in ("points", "files") if ignored is not None else ():
            ignored[key] = ignored.get(key, 0) + int(getattr(message, key, 0))
        tqdm.write(f"dtsbench: warning: {' '.join(str(message).split())}", file=sys.stderr)
    with warnings.catch_warnings():
        warnings.showwarning = show
        warnings.filterwarnings("ignore", message=r"(?s).*TBB threading layer")
        yield


def _broken_pipe() -> int:
    """Exit status 1 after a closed stdout, pointed at /dev/null so that the final flush is quiet."""
    import os
    with contextlib.suppress(OSError, ValueError, AttributeError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 1


def _raised_in(exc: BaseException) -> str:
    """``file:line`` of the frame that raised ``exc`` (the last one of its traceback)."""
    frames = traceback.extract_tb(exc.__traceback__)
    return f"{frames[-1].filename}:{frames[-1].lineno}" if frames else "<unknown>"


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``) and return its exit status: 0 success;
    2 a DtsbenchError (one line ``dtsbench: error: ...``), an output that cannot be written, or a
    usage error; 130 an interrupt ("dtsbench: interrupted")."""
    from dtsbench.errors import DtsbenchError
    try:
        # typer returns an ``Exit``'s status and turns a KeyboardInterrupt into ``Exit(130)``
        with one_line_warnings():
            rv = app(args=argv, standalone_mode=False)
    except DtsbenchError as exc:
        typer.echo(f"dtsbench: error: {' '.join(str(exc).split())}", err=True)   # one line, whatever it holds
        return 2
    except KeyboardInterrupt:  # outside typer's own handling (e.g. while it parses)
        rv = 130
    except typer.Exit as exc:
        rv = exc.exit_code
    except _click.exceptions.ClickException as exc:  # usage errors (typer raises its own click's)
        exc.show()
        return exc.exit_code
    except typer.Abort:
        typer.echo("dtsbench: aborted", err=True)
        return 1
    except BrokenPipeError:  # stdout closed early (dtsbench ... | head): stop quietly, as click does
        return _broken_pipe()
    except SystemExit as exc:
        if isinstance(exc.__context__, BrokenPipeError):  # rich's own answer to a closed stdout
            return _broken_pipe()
        # Only code dtsbench runs (a plugin, its import) raises SystemExit here: never a silent 0.
        typer.echo(f"dtsbench: error: {_raised_in(exc)}: raised SystemExit({exc.code!r}) during the run, "
                   "which stopped it (results of finished sequences are kept)", err=True)
        return 2
    except OSError as exc:  # an input or output the system refused (permissions, full disk, ...)
        where = exc.filename if exc.filename is not None else _raised_in(exc)
        typer.echo(f"dtsbench: error: {where}: {exc.strerror or exc}", err=True)
        return 2
    code = rv if isinstance(rv, int) and not isinstance(rv, bool) else 0
    if code == 130:
        typer.echo("dtsbench: interrupted", err=True)
    return code


def entry() -> None:
    sys.exit(main())
