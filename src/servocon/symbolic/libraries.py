"""Machine code in the disk cache: the shared library a compile produced is the cache entry itself (``*.so``).

A compile (CasADi's ``jit`` with the system C compiler, :mod:`servocon.symbolic.jit`) writes the generated C,
its object files and the shared library to a scratch directory ``servocon-jit-*`` in the temporary folder.
:func:`store_library` copies the library into the cache, atomically (a temporary file in the cache directory,
then ``os.replace``: a reader sees the whole library or none), and the scratch directory goes.
:func:`load_compiled` opens an entry with ``casadi.external``: the library is mapped from the cache itself, so a
load writes nothing anywhere and costs well under a millisecond.  (A function serialized with its library
embedded took 6-22 ms to decode on the paper's models, and wrote the library back to the temporary folder at
every load, where it stayed.)  The loaded function runs the same machine code as the one that was compiled.

A scratch directory that a killed compile left behind goes once nothing was written in it for an hour
(:func:`remove_stale_libraries`).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import casadi as ca

SCRATCH_PREFIX = "servocon-jit-"
# The suffix of a machine-code entry.
SUFFIX = ".so"
# A directory no compile has written to for this long belongs to a compile that was killed.
STALE_LIBRARY_SECONDS = 3600.0


def compiled_library(scratch: str | Path) -> Path:
    """The shared library a compile wrote to the scratch directory ``scratch`` (RuntimeError if not one)."""
    libraries = sorted(Path(scratch).glob("*.so"))
    if len(libraries) != 1:
        raise RuntimeError(f"the compile in {scratch} left {len(libraries)} shared libraries, not one")
    return libraries[0]


def store_library(scratch: str | Path, path: Path) -> None:
    """Copies the library compiled in ``scratch`` to the cache entry ``path``, atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, name = tempfile.mkstemp(dir=path.parent, prefix=".jit-", suffix=".tmp")
    os.close(descriptor)
    temporary = Path(name)
    try:
        shutil.copyfile(compiled_library(scratch), temporary)
        os.replace(temporary, path)  # a reader never sees half a library
    finally:
        temporary.unlink(missing_ok=True)


def load_compiled(path: Path, name: str) -> ca.Function:
    """The function ``name`` of the machine-code entry ``path`` (``casadi.external``).  Raises RuntimeError
    where the file is not a library that defines it (a partial or foreign file)."""
    return ca.external(name, str(path))


def remove_stale_libraries(folder: Path | None = None) -> None:
    """Removes the ``servocon-jit-*`` directories of ``folder`` (the temporary folder) in which nothing was
    written for :data:`STALE_LIBRARY_SECONDS`: left by a compile that was killed (or by servocon's earlier
    versions, which loaded machine code there)."""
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


__all__ = ["SUFFIX", "compiled_library", "load_compiled", "remove_stale_libraries", "store_library"]
