"""Checks of output paths and formats, made before any work so that a long solve never ends in a refusal.

:func:`check_output_path` answers, without writing anything the user can see,
whether servocon could write a table, a figure or a directory of files at a
path: the name is not empty, its extension names a format servocon writes, its
directory exists and accepts new files, and nothing but a regular file stands
where the file should go: an atomic write puts a new file in place of the
target, which would take the place of a named pipe, a device or a link to one,
so such a target is refused.  A link to a regular file is replaced by the new
file, and the file it pointed to is left as it was.  :func:`check_column_names` refuses names that would break a CSV
header.  The writers in :mod:`servocon.files.atomic` check again when they write.
"""

from __future__ import annotations

import os
import stat
import tempfile
from collections.abc import Iterable
from pathlib import Path

from servocon.exceptions import ModelError, OptionError, OutputPathError

__all__ = ["OUTPUT_KINDS", "TABLE_SUFFIXES", "check_column_names", "check_output_path", "figure_suffixes", "file_path"]

# The table formats servocon writes (servocon.files.tables: CSV, MATLAB, netCDF, Parquet).
TABLE_SUFFIXES = (".csv", ".mat", ".nc", ".parquet")
OUTPUT_KINDS = ("table", "figure", "directory")
# Characters that a CSV header written without quoting cannot hold.
CSV_FORBIDDEN = (",", '"', "\r", "\n")


def figure_suffixes() -> tuple[str, ...]:
    """The extensions matplotlib's canvas can save (``.png``, ``.pdf``, ``.svg``, ...); imports matplotlib."""
    from matplotlib.figure import Figure

    return tuple(sorted(f".{name}" for name in Figure().canvas.get_supported_filetypes()))


def file_path(path, label: str) -> str:
    """``path`` as text, or an OptionError naming ``label`` for what is not a path (an int, None, bytes)."""
    if not isinstance(path, str | os.PathLike) or not isinstance(os.fspath(path), str):
        raise OptionError(f"{label} must be a file path (str or pathlib.Path), got {path!r}.")
    return os.fspath(path)


def check_output_path(path: str | os.PathLike[str], kind: str, option: str | None = None) -> Path:
    """Refuse an output path servocon could not write; return it as a :class:`~pathlib.Path`.

    ``kind`` is ``"table"`` (extension in :data:`TABLE_SUFFIXES`), ``"figure"``
    (an extension of :func:`figure_suffixes`) or ``"directory"`` (created with
    its parents if missing).  ``option`` (e.g. ``"--out"``) names the path in
    the messages.  Raises :class:`OptionError` for an empty path or an
    unsupported extension, :class:`OutputPathError` (an OSError) for a missing
    or read-only directory or a directory where a file should go.
    """
    if kind not in OUTPUT_KINDS:
        raise OptionError(f"kind must be one of {', '.join(OUTPUT_KINDS)}, got {kind!r}.")
    label = option or f"the {kind} path"
    text = file_path(path, label)
    if not str(text).strip():
        example = {"table": "result.csv", "figure": "result.png", "directory": "out"}[kind]
        raise OptionError(f"{label} is empty: give the path of the {kind} to write, e.g. {example}.")
    target = Path(text)
    if kind != "directory":
        _check_suffix(target, kind, label)
    try:
        if kind == "directory":
            _check_directory_target(target, label)
            return target
        if target.is_dir():
            raise OutputPathError(
                f"cannot write {label} '{text}': it is an existing directory; give a file name inside it, e.g. "
                f"'{target / ('result' + target.suffix)}'."
            )
        _check_not_special(target, text, label)
        _check_writable_directory(target.parent, target, label)
    except OutputPathError:
        raise
    except OSError as exc:  # what the system says of the path itself: a name too long, a loop of links, ...
        raise OutputPathError(f"cannot write {label} '{text}': {exc.strerror}. Choose another path.") from exc
    return target


def _check_not_special(target: Path, text: str, label: str) -> None:
    """Refuse an existing target that is not a regular file (after links): a pipe, a device, a socket."""
    try:
        mode = os.stat(target).st_mode
    except FileNotFoundError:
        if target.is_symlink():
            raise OutputPathError(
                f"cannot write {label} '{text}': it is a link to '{os.readlink(target)}', which does not exist. "
                f"Remove the link or choose another path."
            ) from None
        return
    except OSError as exc:
        raise OutputPathError(f"cannot write {label} '{text}': {exc.strerror}. Choose another path.") from exc
    if not stat.S_ISREG(mode):
        kind = (
            "a named pipe"
            if stat.S_ISFIFO(mode)
            else "a device"
            if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else ("a socket" if stat.S_ISSOCK(mode) else "not a regular file")
        )
        raise OutputPathError(
            f"cannot write {label} '{text}': it is {kind}{' (through a link)' if target.is_symlink() else ''}; "
            f"servocon writes tables and figures as regular files. Choose another path."
        )


def check_column_names(columns: Iterable[str]) -> None:
    """Refuse table column names (coordinates, inputs, outputs) that a CSV header cannot hold."""
    bad = [str(c) for c in columns if any(ch in str(c) for ch in CSV_FORBIDDEN)]
    if bad:
        raise ModelError(
            f"column names must not contain commas, quotes or line breaks: {bad}. Rename these coordinates, "
            f"inputs or outputs of the model (e.g. 'x_1' for 'x,1')."
        )


def _check_suffix(target: Path, kind: str, label: str) -> None:
    supported = TABLE_SUFFIXES if kind == "table" else figure_suffixes()
    suffix = target.suffix.lower()
    if suffix not in supported:
        found = f"extension '{target.suffix}'" if target.suffix else "no extension"
        raise OptionError(
            f"{label} '{target}' has {found}; servocon writes {kind}s as: {', '.join(supported)}. "
            f"Choose a file name with one of these extensions."
        )


def _check_directory_target(target: Path, label: str) -> None:
    """A directory to write files into: existing and writable, or creatable under its nearest existing parent."""
    if target.exists():
        if not target.is_dir():
            raise OutputPathError(f"cannot write {label} '{target}': it is an existing file, not a directory.")
        _check_writable_directory(target, target, label)
        return
    ancestor = target.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    _check_writable_directory(ancestor, target, label)


def _check_writable_directory(directory: Path, target: Path, label: str) -> None:
    """``directory`` exists, is a directory, and accepts a new file (probed: permission bits do not bind root)."""
    where = directory if str(directory) else Path(".")
    if not where.exists():
        raise OutputPathError(
            f"cannot write {label} '{target}': the directory '{where}' does not exist. Create it first or choose "
            f"another path."
        )
    if not where.is_dir():
        raise OutputPathError(f"cannot write {label} '{target}': '{where}' is not a directory. Choose another path.")
    try:
        handle, probe = tempfile.mkstemp(dir=where, prefix=f".{target.name}.probe-")
    except OSError as exc:
        raise OutputPathError(
            f"cannot write {label} '{target}': the directory '{where}' does not accept new files "
            f"({exc.strerror}). Choose a writable directory."
        ) from exc
    os.close(handle)
    os.unlink(probe)
