"""How the ``servocon`` command reports failures: one line on stderr and an exit code per kind of failure.

Every servocon exception class has its own exit code (:data:`EXIT_CODES`), so
scripts can tell a model error from a failed convergence without parsing text.
The code of an exception is that of the first class in its method resolution
order that has one, so subclasses added later inherit their parent's code until
they get their own.  ``--debug`` prints the traceback instead of the line.
Warnings are printed as ``servocon: warning: ...`` lines by a
:func:`warnings.showwarning` hook that only the command installs: the library
leaves warnings to Python's machinery.
"""

from __future__ import annotations

import functools
import sys
import traceback
import warnings
from collections.abc import Callable
from typing import Any

import typer

from servocon.exceptions import (
    ControlSingularityError,
    ConvergenceError,
    ModelError,
    ModelFileError,
    OptionError,
    OutputPathError,
    PhysicalValidityError,
    RealizationError,
    ResourceLimitError,
    ResultFileError,
    ServoconError,
    ServoconWarning,
    TrajectoryError,
    UncertainAnalysisError,
)

__all__ = ["EXIT_CODES", "EXIT_CODES_HELP", "exit_code", "one_line", "reporting_errors", "show_warning"]

EXIT_USAGE = 2  # the code click/typer give their own usage errors; option errors share it
EXIT_VERIFICATION_FAILED = 11  # reserved for `servocon solve --strict` when the check of the result fails
EXIT_FILE = 12
EXIT_RESULT_FILE = 14  # a saved result table that cannot be read (`servocon show`)
EXIT_SERVOCON_OTHER = 1  # a ServoconError subclass without a code of its own
EXIT_BUG = 70  # EX_SOFTWARE of sysexits.h: an exception servocon did not mean to raise
EXIT_INTERRUPTED = 130  # 128 + SIGINT, what shells report for Ctrl-C

# Exception class -> (exit code, what it means).  Looked up along the exception's MRO, most specific first.
EXIT_CODES: dict[type[BaseException], tuple[int, str]] = {
    OptionError: (EXIT_USAGE, "usage or option error"),
    ModelError: (3, "model error"),
    ModelFileError: (13, "model file error"),
    TrajectoryError: (4, "trajectory error"),
    RealizationError: (5, "realization error"),
    ControlSingularityError: (6, "control singularity"),
    ConvergenceError: (7, "convergence failure"),
    ResourceLimitError: (8, "resource limit"),
    MemoryError: (8, "resource limit"),
    PhysicalValidityError: (9, "physically invalid motion"),
    UncertainAnalysisError: (10, "uncertain analysis"),
    OutputPathError: (EXIT_FILE, "file or operating-system error"),
    ResultFileError: (EXIT_RESULT_FILE, "result file error"),
    OSError: (EXIT_FILE, "file or operating-system error"),
    ServoconError: (EXIT_SERVOCON_OTHER, "other servocon error"),
}


def _help_table() -> str:
    rows = {code: what for code, what in sorted(EXIT_CODES.values())}
    rows.update({EXIT_VERIFICATION_FAILED: "verification failed (--strict)", EXIT_BUG: "a bug in servocon"})
    rows[EXIT_INTERRUPTED] = "interrupted (Ctrl-C); SIGTERM ends the run as that signal does"
    return "; ".join(f"{code} {what}" for code, what in sorted(rows.items()))


EXIT_CODES_HELP = f"Exit codes: 0 success; {_help_table()}."


def exit_code(exc: BaseException) -> int:
    """The exit code of ``exc``: that of the most specific class in :data:`EXIT_CODES`, else :data:`EXIT_BUG`."""
    for cls in type(exc).__mro__:
        if cls in EXIT_CODES:
            return EXIT_CODES[cls][0]
    return EXIT_BUG


def one_line(text: str) -> str:
    """``text`` with its line breaks and runs of white space folded into single spaces."""
    return " ".join(str(text).split())


def error_message(exc: BaseException) -> str:
    """The one line that describes ``exc`` to a user of the command."""
    if isinstance(exc, ServoconError):
        return one_line(str(exc))
    if isinstance(exc, OSError):
        return one_line(f"file error: {exc}")
    if isinstance(exc, MemoryError):
        return one_line(f"out of memory {exc}: ask for a smaller run (a larger --dt or an earlier --t-end).")
    return one_line(
        f"unexpected {type(exc).__name__}: {exc}. This is a bug in servocon; please report it with the output "
        f"of the same command run with --debug (servocon --debug ...)."
    )


def show_warning(message: Any, category: type[Warning], filename: str, lineno: int, file=None, line=None) -> None:
    """A :func:`warnings.showwarning` that prints ``servocon: warning: <message>`` as one line on stderr."""
    kind = "" if issubclass(category, ServoconWarning) else f" ({category.__name__})"
    print(f"servocon: warning: {one_line(str(message))}{kind}", file=file or sys.stderr)


class _Settings:
    """Options of the whole command, set by the app callback before any subcommand runs."""

    debug = False


settings = _Settings()


def reporting_errors(command: Callable[..., Any]) -> Callable[..., Any]:
    """Decorate a typer command: warnings as one line each, errors as one line and their exit code."""

    @functools.wraps(command)
    def run(*args: Any, **kwargs: Any) -> Any:
        previous = warnings.showwarning
        warnings.showwarning = show_warning
        try:
            return command(*args, **kwargs)
        except (typer.Exit, typer.Abort, typer.TyperException):
            raise  # typer's own exits and usage errors (code 2) stay as typer reports them
        except KeyboardInterrupt:
            _report("interrupted", EXIT_INTERRUPTED)
        except Exception as exc:
            _report(error_message(exc), exit_code(exc))
        finally:
            warnings.showwarning = previous

    return run


def _report(message: str, code: int) -> None:
    """Print the line (after the traceback of the exception being handled, with --debug); exit with ``code``."""
    if settings.debug:
        typer.echo(traceback.format_exc().rstrip(), err=True)
    typer.echo(f"servocon: error: {message}", err=True)
    raise typer.Exit(code=code)
