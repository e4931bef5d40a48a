"""The `demcal` command: thin -- it parses, calls the library, prints.

Each package owns its command group in its own `cli.py`; this module only
mounts them and turns every user error into one line on stderr and exit code 2:

- a DemcalError (the library's named errors) is printed as it is;
- a usage error (unknown option, bad integer) is printed on one line, with the help hint;
- any OSError, UnicodeDecodeError, sqlite3.Error or ValueError that still escapes from a
  command (a path or value from the user that no check caught) is one line too, tagged with
  its type and the hint to rerun with ``--debug``, which shows the traceback instead
  (``DEMCAL_DEBUG=1`` does the same). This fallback is a safety net, not the way errors are
  reported: the tests/cli sweep fails on any fallback line, so a bug cannot hide behind it.

A DemcalWarning (legal but suspicious) is one ``warning:`` line on stderr; the exit code stays 0.
"""

from __future__ import annotations

import os
import sqlite3
import sys
import warnings

import typer
from rich.console import Console

from demcal.errors import DemcalError, DemcalWarning, one_line

app = typer.Typer(
    name="demcal",
    help="Calibrate DEM parameters of agricultural bulk materials against physical tests.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="show the Python traceback of an error "
                               "(also: DEMCAL_DEBUG=1)"),
) -> None:
    """Calibrate DEM parameters of agricultural bulk materials against physical tests."""


err_console = Console(stderr=True)

# --- command groups: each package's cli module, mounted here -----------------
from demcal.doe.cli import app as _doe_app  # noqa: E402
from demcal.lab.cli import app as _lab_app  # noqa: E402
from demcal.measure.cli import app as _measure_app  # noqa: E402
from demcal.measure.cli import repose_photo as _repose_photo  # noqa: E402
from demcal.particles.cli import app as _particles_app  # noqa: E402
from demcal.rigs.cli import repose_command as _repose_command  # noqa: E402
from demcal.rigs.rig_cli import rig_app as _rig_app  # noqa: E402
from demcal.study.cli import calibrate as _calibrate  # noqa: E402
from demcal.study.cli import study_app as _study_app  # noqa: E402

app.command("calibrate")(_calibrate)
app.add_typer(_study_app, name="study")
app.command("repose")(_repose_command)
app.add_typer(_rig_app, name="rig")
app.add_typer(_measure_app, name="measure")
app.add_typer(_doe_app, name="doe")
app.add_typer(_lab_app, name="lab")
_lab_app.command("repose-photo")(_repose_photo)
app.add_typer(_particles_app, name="particles")


@app.command()
def version() -> None:
    """Print the demcal version."""
    from demcal import __version__

    typer.echo(__version__)


# Exceptions that, escaping a command, come from the user's files or values (not a bug as such).
USER_INPUT_ERRORS = (OSError, sqlite3.Error, ValueError)  # UnicodeDecodeError is a ValueError


def _print_error(message: str) -> None:
    from rich.markup import escape  # "[target]" in a message is text, not markup

    err_console.print(f"[bold red]error:[/bold red] {escape(one_line(message))}", highlight=False, soft_wrap=True)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """DemcalWarning -> one ``warning:`` line; other warnings as Python prints them."""
    if issubclass(category, DemcalWarning):
        from rich.markup import escape

        err_console.print(f"[bold yellow]warning:[/bold yellow] {escape(one_line(message))}", highlight=False,
                          soft_wrap=True)
    else:
        _python_showwarning(message, category, filename, lineno, file, line)


_python_showwarning = warnings.showwarning  # the default, kept before main() swaps it


def _debug_requested(args: list[str]) -> bool:
    return "--debug" in args or os.environ.get("DEMCAL_DEBUG", "").strip().lower() not in ("", "0", "false", "no")


def _cli_exception_types() -> tuple[type, ...]:
    """typer's usage-error base class (its own since typer 0.20, click's before)."""
    found = [getattr(typer, "TyperException", None)]
    try:
        import click

        found.append(click.ClickException)
    except ImportError:  # pragma: no cover - newer typer does not need click
        pass
    return tuple(t for t in found if isinstance(t, type))


CLI_ERRORS = _cli_exception_types()


def _usage_message(exc: Exception) -> str:
    message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
    ctx = getattr(exc, "ctx", None)
    if ctx is not None and getattr(exc, "exit_code", 1) == 2:  # a usage error: say where the help is
        message += f" (see '{ctx.command_path} --help')"
    return message


def main(argv: list[str] | None = None) -> None:
    """Entry point of the console script: every user error is one line on stderr, exit 2."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = _debug_requested(args)
    args = [a for a in args if a != "--debug"]
    with warnings.catch_warnings():
        warnings.simplefilter("always", DemcalWarning)  # the same warning for two files is two lines
        warnings.showwarning = _show_warning
        code = _run(args, debug)
    sys.exit(code)


def _run(args: list[str], debug: bool) -> int:
    try:
        code = app(args=args, prog_name="demcal", standalone_mode=False)
    except DemcalError as exc:
        if debug:
            raise
        _print_error(str(exc))
        return 2
    except CLI_ERRORS as exc:  # usage errors: unknown option, bad value, missing argument
        if type(exc).__name__ == "NoArgsIsHelpError" and getattr(exc, "ctx", None) is not None:
            text = exc.ctx.get_help()  # `demcal lab` alone: the group's help (rich prints it itself)
            if text.strip():
                typer.echo(text, err=True)
            return 2
        _print_error(_usage_message(exc))
        return int(getattr(exc, "exit_code", 2))
    except (typer.Abort, KeyboardInterrupt):
        _print_error("interrupted")
        return 130
    except USER_INPUT_ERRORS as exc:
        if debug:
            raise
        where = ""
        if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in str(exc):
            where = f" ({exc.filename})"
        _print_error(f"{exc}{where} [{type(exc).__name__}; rerun with --debug for the traceback, and report it "
                     "if the input looks right]")
        return 2
    return code if isinstance(code, int) else 0


if __name__ == "__main__":
    main()
