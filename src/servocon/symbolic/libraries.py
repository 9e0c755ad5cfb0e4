"""The files CasADi writes when it loads a function whose machine code is embedded in its cache entry.

A compiled function is saved with its shared library embedded (``jit_serialize="embed"``), and the entry
remembers the directory the library was compiled in: a scratch directory ``servocon-jit-*`` in the
temporary folder, removed once the entry was written.  Every load writes the library back to that path
(the same file name for every load of the entry) and creates an empty placeholder ``*.c`` beside it, and
neither goes when the process ends.  :func:`load_compiled` removes the placeholder at once: nothing reads
it.  The library stays, since another process that loads the same entry at the same moment may be about
to open it (a sweep's workers start together); it goes with its entry (:func:`remove_library`, called by
:mod:`servocon.symbolic.cache_usage`) or once no load has touched it for an hour
(:func:`remove_stale_libraries`).
"""

from __future__ import annotations

import re
import shutil
import tempfile
import time
from pathlib import Path

import casadi as ca

SCRATCH_PREFIX = "servocon-jit-"
LIBRARY_NAME = b"tmp_casadi_compiler_shell"
# A directory no load has written to for this long is used by no process that is loading it.
STALE_LIBRARY_SECONDS = 3600.0


def _encoded(text: bytes) -> bytes:
    """``text`` as CasADi's serialization writes bytes to a file: a letter ('a' + nibble) per half byte, the
    low half first."""
    return bytes(letter for byte in text for letter in (97 + (byte & 15), 97 + (byte >> 4)))


def _decoded(letters: bytes) -> bytes:
    return bytes(((letters[i + 1] - 97) << 4) | (letters[i] - 97) for i in range(0, len(letters) - 1, 2))


def embedded_library(entry: Path) -> Path | None:
    """The path the machine code of the cache file ``entry`` is written to when it is loaded (inside a
    ``servocon-jit-*`` directory), or None for an entry without machine code (or unreadable)."""
    try:
        letters = Path(entry).read_bytes()
    except OSError:
        return None
    marker, start = _encoded(LIBRARY_NAME), 0
    while (found := letters.find(marker, start)) >= 0:
        if found % 2 == 0:  # a whole byte's letters, not half of one and half of the next
            window = _decoded(letters[max(0, found - 8192) : found + 256])
            match = re.search(rb"(/[\x21-\x7e]*)/" + LIBRARY_NAME + rb"[A-Za-z0-9_]+\.so", window)
            if match and Path(match.group(1).decode()).name.startswith(SCRATCH_PREFIX):
                return Path(match.group(0).decode())
            return None
        start = found + 1
    return None


def load_compiled(entry: Path) -> ca.Function:
    """The function of the cache file ``entry`` (``casadi.Function.load``), without the empty placeholder
    source the load leaves beside its machine code.  Raises RuntimeError as the load does."""
    function = ca.Function.load(str(entry))
    library = embedded_library(entry)
    if library is not None:
        for placeholder in library.parent.glob("*.c"):
            try:
                if placeholder.stat().st_size == 0:
                    placeholder.unlink()
            except OSError:
                pass  # another load removed it first
    return function


def remove_library(entry: Path) -> None:
    """Removes the directory the machine code of ``entry`` is loaded into (before ``entry`` itself goes)."""
    library = embedded_library(entry)
    if library is not None:
        shutil.rmtree(library.parent, ignore_errors=True)


def remove_stale_libraries(folder: Path | None = None) -> None:
    """Removes the ``servocon-jit-*`` directories of ``folder`` (the temporary folder) in which nothing was
    written for :data:`STALE_LIBRARY_SECONDS`: left by loads of entries, or by a compile that was killed."""
    now = time.time()
    try:
        directories = list(Path(folder or tempfile.gettempdir()).glob(SCRATCH_PREFIX + "*"))
    except OSError:
        return
    for directory in directories:
        try:
            times = [directory.stat().st_mtime, *(path.stat().st_mtime for path in directory.iterdir())]
        except OSError:
            continue  # removed meanwhile, or not ours to read
        if directory.is_dir() and now - max(times) > STALE_LIBRARY_SECONDS:
            shutil.rmtree(directory, ignore_errors=True)


__all__ = ["embedded_library", "load_compiled", "remove_library", "remove_stale_libraries"]
