"""Atomic writing of result tables, text and figures.

Every file servocon writes is written atomically: the content goes to a
temporary file in the target's directory, is flushed and fsynced, and only then
renamed onto the target with :func:`os.replace`.  A crashed or interrupted run
therefore never leaves a half-written file that looks valid -- the target holds
either its previous content or the complete new one.

A Python exception (KeyboardInterrupt included) removes the temporary file on
its way out.  SIGTERM and SIGINT are handled too: while a write runs in the main
thread, a handler removes every live temporary file and then lets the signal
take the effect it had before (the previous Python handler is called; a default
disposition is restored and the signal re-raised, so the process still dies of
it; an ignored signal stays ignored).  Writes in other threads register their
temporary files, which that handler also removes, but Python lets only the main
thread install handlers.  A SIGKILL or a power cut can still leave a hidden
``.NAME.tmp-*`` file -- never a partial target.

Failures of the file system are raised as the :class:`OSError` the operating
system reported, naming the target path rather than the temporary file.
"""

from __future__ import annotations

import os
import shutil
import signal
import stat
import tempfile
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

from servocon.exceptions import OptionError
from servocon.files.output_paths import check_column_names, check_output_path

__all__ = [
    "atomic_files",
    "check_output_path",
    "save_figure_atomic",
    "scratch_directory",
    "write_csv",
    "write_text_atomic",
]

SCRATCH_PREFIX = ".servocon-scratch-"

# The signals that end a run from outside and must not leave a temporary file behind.  SIGKILL cannot be caught.
CLEANUP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
# Blocked while a temporary file is created and registered, so no signal sees it unregistered.
_CAN_BLOCK_SIGNALS = hasattr(signal, "pthread_sigmask")

_live_temporaries: set[Path] = set()  # temporary files and scratch directories in use, in every thread
_registry_lock = threading.Lock()
_previous_handlers: dict[int, Any] = {}  # the handlers replaced while main-thread writes run
_main_thread_writes = 0  # nesting depth of the writes in progress in the main thread


def _new_file_mode(target: Path) -> int:
    """The permissions the target would get from a plain ``open(target, "w")``."""
    try:
        return stat.S_IMODE(target.stat().st_mode)
    except FileNotFoundError:
        # os.umask can only be read by setting it; restore it immediately.
        umask = os.umask(0o022)
        os.umask(umask)
        return 0o666 & ~umask


def _remove_live_temporaries() -> None:
    """Remove every registered temporary file and directory (called from a signal handler: no locks, no raising)."""
    for tmp in list(_live_temporaries):
        try:
            if tmp.is_dir():
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                tmp.unlink()
        except OSError:
            pass  # already renamed onto its target or removed


def _on_signal(signum: int, frame: Any) -> None:
    """Remove the temporary files, then give the signal the effect it had before the write began."""
    previous = _previous_handlers.get(signum, signal.SIG_DFL)
    if previous == signal.SIG_IGN:
        return  # the signal was ignored: the write goes on, its temporary file is still needed
    if callable(previous):
        # E.g. Python's default SIGINT handler: it raises KeyboardInterrupt here, inside the write, and the
        # write's own cleanup removes the file.  A handler that returns lets the write complete.
        previous(signum, frame)
        return
    # The default disposition (or one not set from Python): clean up and die of the signal, as without us.
    _remove_live_temporaries()
    signal.signal(signum, previous if previous is not None else signal.SIG_DFL)
    os.kill(os.getpid(), signum)


def _install_signal_handlers() -> None:
    global _main_thread_writes
    if threading.current_thread() is not threading.main_thread():
        return  # signal.signal works only in the main thread
    if _main_thread_writes == 0:
        for signum in CLEANUP_SIGNALS:
            _previous_handlers[signum] = signal.signal(signum, _on_signal)
    _main_thread_writes += 1


def _restore_signal_handlers() -> None:
    global _main_thread_writes
    if threading.current_thread() is not threading.main_thread():
        return
    _main_thread_writes -= 1
    if _main_thread_writes == 0:
        for signum, previous in _previous_handlers.items():
            signal.signal(signum, previous if previous is not None else signal.SIG_DFL)
        _previous_handlers.clear()


@contextmanager
def _signals_blocked() -> Iterator[None]:
    """Hold SIGTERM and SIGINT back (POSIX) for the few statements inside; they are delivered afterwards."""
    if not _CAN_BLOCK_SIGNALS:
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, CLEANUP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _naming_target(exc: OSError, target: Path) -> OSError | None:
    """The same OS error naming the user's ``target`` instead of the temporary file (None: no errno to copy)."""
    if exc.errno is None:
        return None
    return type(exc)(exc.errno, exc.strerror, str(target))


@contextmanager
def _atomic_file(path: str | os.PathLike[str], mode: str, **open_kwargs: Any) -> Iterator[IO[Any]]:
    """Yield a temporary file next to ``path`` that replaces ``path`` when the block completes.

    On any exception (including KeyboardInterrupt), SIGTERM or SIGINT the
    temporary file is removed and ``path`` is left untouched; the exception
    propagates (an OSError naming ``path``), the signal takes its usual effect.
    """
    target = Path(path)
    # Signals wait while the handlers go in and the temporary file is created and registered: no signal can
    # find a temporary file its handler does not know, or leave the handlers installed.
    with _signals_blocked():
        _install_signal_handlers()
        try:
            fh = _create_temporary(target, mode, **open_kwargs)
        except BaseException:
            _restore_signal_handlers()
            raise
        tmp = Path(fh.name)
        with _registry_lock:
            _live_temporaries.add(tmp)
    try:
        with fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        # NamedTemporaryFile creates 0600; the result should be as readable as any other output.
        os.chmod(tmp, _new_file_mode(target))
        os.replace(tmp, target)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        renamed = _naming_target(exc, target) if isinstance(exc, OSError) else None
        if renamed is None:
            raise
        raise renamed from exc
    finally:
        with _registry_lock:
            _live_temporaries.discard(tmp)
        _restore_signal_handlers()


@contextmanager
def scratch_directory(parent: str | os.PathLike[str]) -> Iterator[Path]:
    """A hidden directory ``.servocon-scratch-*`` in ``parent`` for files that are moved into place one by one
    (same file system, so :func:`os.replace` is atomic); removed with what is left in it on leaving the block,
    on any exception, and on SIGTERM or SIGINT like the temporary files of the writers."""
    parent = Path(parent)
    with _signals_blocked():
        _install_signal_handlers()
        try:
            scratch = Path(tempfile.mkdtemp(dir=parent, prefix=SCRATCH_PREFIX))
        except BaseException:
            _restore_signal_handlers()
            raise
        with _registry_lock:
            _live_temporaries.add(scratch)
    try:
        yield scratch
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        with _registry_lock:
            _live_temporaries.discard(scratch)
        _restore_signal_handlers()


@contextmanager
def atomic_files(*paths: str | os.PathLike[str]) -> Iterator[list[Path]]:
    """Temporary paths, one per target in ``paths`` (all in one directory), whose files replace the targets
    when the block completes: only once every file is written, each is moved onto its target in turn.

    The temporary files live in a :func:`scratch_directory` beside the targets, so an exception, SIGTERM or
    SIGINT inside the block changes no target.  An OSError names the user's target, not the temporary file.
    """
    targets = [Path(p) for p in paths]
    parent = targets[0].parent
    by_temporary: dict[str, Path] = {}
    try:
        with scratch_directory(parent) as scratch:
            temporaries = [scratch / target.name for target in targets]
            by_temporary = {str(t): target for t, target in zip(temporaries, targets, strict=True)}
            yield temporaries
            for temporary, target in zip(temporaries, targets, strict=True):
                os.chmod(temporary, _new_file_mode(target))
                os.replace(temporary, target)
    except OSError as exc:
        name = str(exc.filename)
        if exc.filename is None or not name.startswith(str(parent / SCRATCH_PREFIX)):
            raise
        renamed = _naming_target(exc, by_temporary.get(name, targets[0]))
        if renamed is None:
            raise
        raise renamed from exc


def _create_temporary(target: Path, mode: str, **open_kwargs: Any) -> IO[Any]:
    """A new hidden file ``.NAME.tmp-XXXX.SUFFIX`` next to ``target``; an OSError names ``target``."""
    try:
        return tempfile.NamedTemporaryFile(
            mode=mode,
            dir=target.parent,
            prefix=f".{target.name}.tmp-",
            # Same suffix as the target, so tools keyed on the extension see the right type.
            suffix=target.suffix,
            delete=False,
            **open_kwargs,
        )
    except OSError as exc:
        renamed = _naming_target(exc, target)
        if renamed is None:
            raise
        raise renamed from exc


def write_csv(
    path: str | os.PathLike[str], columns: Sequence[str], array: np.ndarray, comments: Sequence[str] = ()
) -> None:
    """Write ``array`` to ``path`` as CSV: a header line of ``columns``, then one row per line.

    ``comments`` are written after the header as lines ``# <comment>``: numpy's ``loadtxt`` skips them by
    itself, pandas only with ``read_csv(path, comment="#")``.  servocon's own tables have none: their units
    and provenance go to a sidecar file (:mod:`servocon.files.tables`).

    Values are written with 17 significant digits, so reading the file back
    (e.g. ``np.loadtxt(path, delimiter=",", skiprows=1)``) gives exactly the
    same floats.  The file is replaced atomically.

    Raises :class:`ValueError` if ``array`` is not a 2-D numeric table with one
    column per name, or if a name would break the CSV header.
    """
    columns = [str(c) for c in columns]
    table = np.asarray(array, dtype=float)
    if table.ndim != 2:
        raise OptionError(f"write_csv expects a 2-D array (rows x columns), got an array of shape {table.shape}.")
    if len(columns) != table.shape[1]:
        raise OptionError(
            f"write_csv got {len(columns)} column names for an array with {table.shape[1]} columns; names: {columns}."
        )
    check_column_names(columns)
    lines = [str(c) for c in comments]
    if any("\n" in line or "\r" in line for line in lines):
        raise OptionError("write_csv comments must be single lines.")
    header = "\n".join([",".join(columns), *(f"# {line}" for line in lines)])
    with _atomic_file(path, "w", encoding="utf-8", newline="") as fh:
        if header:
            fh.write(header + "\n")
        _write_rows(fh, table)


# Values formatted by one % operation in _write_rows: about 2 MB of Python floats and 1.5 MB of text at once,
# whatever the table's size.
_CSV_VALUES_AT_ONCE = 65536


def _write_rows(fh: IO[str], table: np.ndarray) -> None:
    """The rows of the 2-D float ``table`` as ``np.savetxt(fh, table, delimiter=",", fmt="%.17g")`` writes them
    (the same text), a block of rows per % operation: savetxt formats and writes row by row in Python, which
    took about as long as the rest of writing a solve's table."""
    n_rows, n_columns = table.shape
    row = ",".join(["%.17g"] * n_columns) + "\n"
    rows_at_once = max(1, _CSV_VALUES_AT_ONCE // max(n_columns, 1))
    for start in range(0, n_rows, rows_at_once):
        block = table[start : start + rows_at_once]
        fh.write((row * len(block)) % tuple(block.ravel().tolist()))


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8, line endings as given) to ``path``, replacing it atomically."""
    with _atomic_file(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)


def save_figure_atomic(fig: Any, path: str | os.PathLike[str], **savefig_kwargs: Any) -> None:
    """Save the matplotlib figure ``fig`` to ``path`` via ``fig.savefig``, replacing ``path`` atomically.

    The format is ``savefig_kwargs["format"]`` if given, else the suffix of
    ``path`` (``.png``, ``.pdf``, ``.svg``, ...), else matplotlib's default
    ``savefig.format``.  Unlike ``savefig``, no extension is ever appended:
    the figure lands exactly at ``path``.
    """
    fmt = savefig_kwargs.pop("format", None) or Path(path).suffix.lstrip(".") or None
    if fmt is None:
        import matplotlib

        fmt = matplotlib.rcParams["savefig.format"]
    with _atomic_file(path, "wb") as fh:
        fig.savefig(fh, format=fmt, **savefig_kwargs)
