"""Atomic writing of result tables, text and figures.

Every file servocon writes is written atomically: the content goes to a
temporary file in the target's directory, is flushed and fsynced, and only then
renamed onto the target with :func:`os.replace`.  A crashed or interrupted run
therefore never leaves a half-written file that looks valid -- the target holds
either its previous content or the complete new one.  Failures of the file
system are raised as the :class:`OSError` the operating system reported.
"""

from __future__ import annotations

import os
import stat
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["save_figure_atomic", "write_csv", "write_text_atomic"]


def _new_file_mode(target: Path) -> int:
    """The permissions the target would get from a plain ``open(target, "w")``."""
    try:
        return stat.S_IMODE(target.stat().st_mode)
    except FileNotFoundError:
        # os.umask can only be read by setting it; restore it immediately.
        umask = os.umask(0o022)
        os.umask(umask)
        return 0o666 & ~umask


@contextmanager
def _atomic_file(path: str | os.PathLike[str], mode: str, **open_kwargs: Any) -> Iterator[IO[Any]]:
    """Yield a temporary file next to ``path`` that replaces ``path`` when the block completes.

    On any exception (including KeyboardInterrupt) the temporary file is
    removed, ``path`` is left untouched and the exception propagates.
    """
    target = Path(path)
    fh = tempfile.NamedTemporaryFile(
        mode=mode,
        dir=target.parent,
        prefix=f".{target.name}.tmp-",
        # Same suffix as the target, so tools keyed on the extension see the right type.
        suffix=target.suffix,
        delete=False,
        **open_kwargs,
    )
    tmp = Path(fh.name)
    try:
        with fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        # NamedTemporaryFile creates 0600; the result should be as readable as any other output.
        os.chmod(tmp, _new_file_mode(target))
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_csv(path: str | os.PathLike[str], columns: Sequence[str], array: np.ndarray) -> None:
    """Write ``array`` to ``path`` as CSV: a header line of ``columns``, then one row per line.

    Values are written with 17 significant digits, so reading the file back
    (e.g. ``np.loadtxt(path, delimiter=",", skiprows=1)``) gives exactly the
    same floats.  The file is replaced atomically.

    Raises :class:`ValueError` if ``array`` is not a 2-D numeric table with one
    column per name, or if a name would break the CSV header.
    """
    columns = [str(c) for c in columns]
    table = np.asarray(array, dtype=float)
    if table.ndim != 2:
        raise ValueError(f"write_csv expects a 2-D array (rows x columns), got an array of shape {table.shape}.")
    if len(columns) != table.shape[1]:
        raise ValueError(
            f"write_csv got {len(columns)} column names for an array with {table.shape[1]} columns; names: {columns}."
        )
    bad = [c for c in columns if any(ch in c for ch in ',"\r\n')]
    if bad:
        raise ValueError(f"column names must not contain commas, quotes or line breaks: {bad}.")
    with _atomic_file(path, "w", encoding="utf-8", newline="") as fh:
        np.savetxt(fh, table, delimiter=",", header=",".join(columns), comments="", fmt="%.17g")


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
