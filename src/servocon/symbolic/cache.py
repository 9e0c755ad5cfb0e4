"""servocon's on-disk cache: ``$SERVOCON_CACHE``, by default ``~/.cache/servocon``.

It holds the compiled BDF blocks (:mod:`servocon.solvers.compiled`) and the results of the symbolic steps that
are expensive and deterministic (:mod:`servocon.symbolic.stored`): the derivation of a model from its
Lagrangian, the output Jacobian and bias, the symbolic rank of the analysis.  An entry is JSON (never pickle:
the directory may be shared, and reading an entry must not run code), named by a hash of everything that
determines its value, and written atomically.  An entry that cannot be read or does not decode is ignored and
written again; a directory that cannot be written only costs the time of computing the value again.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import json
import marshal
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

from servocon.version import __version__


def cache_directory() -> Path:
    configured = os.environ.get("SERVOCON_CACHE")  # the home directory is looked up only where it is needed
    return Path(configured) if configured is not None else Path.home() / ".cache" / "servocon"


def _library_versions() -> str:
    import casadi
    import sympy

    return f"servocon {__version__}|casadi {casadi.__version__}|sympy {sympy.__version__}"


def entry_key(kind: str, parts: Sequence[str], compute: Callable) -> str:
    """The name of an entry: a hash of its kind, of ``parts`` (the inputs that determine it, as text), of the
    servocon, CasADi and sympy versions (sympy's simplification may change between its versions) and of the
    code of ``compute``, the function that computes it: the source file that defines it (so that an edit of it
    within a version never reads an entry it would no longer compute), see :func:`_code`."""
    digest = hashlib.sha256()
    for text in (kind, _library_versions(), _code(compute), *parts):
        digest.update(text.encode("utf-8"))
        digest.update(b"\x00")  # a separator that none of the texts contains
    return digest.hexdigest()[:32]


@functools.cache
def package_digest() -> str:
    """A hash of servocon's source files (their paths and contents), computed once per process: the key of an
    entry whose value depends on much of servocon's code (the analysis), so that an edit of any of it within a
    version never reads an entry it would no longer compute.  Installed without its sources, the version stands
    for them (it is part of every key)."""
    root = Path(__file__).resolve().parent.parent
    # os.walk and plain strings, in the order and with the bytes of sorted(root.rglob("*.py")) (the same digest):
    # pathlib's objects per file took half of the time.
    files = []
    for directory, _, names in os.walk(root):
        relative = os.path.relpath(directory, root)
        parts = () if relative == os.curdir else tuple(relative.split(os.sep))
        files.extend((*parts, name) for name in names if name.endswith(".py"))
    digest = hashlib.sha256()
    for parts in sorted(files):
        digest.update("/".join(parts).encode("utf-8") + b"\x00")
        with open(os.path.join(root, *parts), "rb") as handle:
            digest.update(handle.read() + b"\x00")
    return digest.hexdigest()


def _code(compute: Callable) -> str:
    """What stands for the code of ``compute`` in a key: a hash of the source file that defines it, with the
    function's name and first line in it (an edit of the function, or of anything else in its file, changes
    it).  Hashing the file takes a fraction of the time ``inspect.getsource`` took to find the function's lines
    in it (it tokenizes them).  Installed without its sources, the bytecode stands for them."""
    try:
        function = inspect.unwrap(compute)  # a decorated function's own code, as inspect.getsource reads it
        path = inspect.getsourcefile(function)
        if path is not None:
            digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
            first_line = getattr(getattr(function, "__code__", None), "co_firstlineno", None)
            return f"{digest}|{function.__qualname__}|{first_line}"
    except (OSError, TypeError):
        pass
    return marshal.dumps(compute.__code__).hex()


def _path(kind: str, key: str) -> Path:
    return cache_directory() / f"{kind}-{key}.json"


#: What :func:`read_entry` returns for an entry that is not there or cannot be read.
MISSING = object()


def read_entry(kind: str, key: str):
    """The stored value of an entry, or :data:`MISSING` where there is none or it is unreadable (partial,
    corrupt, of another key)."""
    try:
        data = json.loads(_path(kind, key).read_text(encoding="utf-8"))
    except (OSError, ValueError):  # missing, unreadable, not UTF-8 or not JSON
        return MISSING
    if not isinstance(data, dict) or data.get("key") != key or "value" not in data:
        return MISSING
    return data["value"]


def write_entry(kind: str, key: str, value) -> None:
    """Store a JSON value, atomically: a reader sees the whole entry or none (temporary file in the same
    directory, then ``os.replace``)."""
    path = _path(kind, key)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        descriptor, name = tempfile.mkstemp(dir=path.parent, prefix=f".{kind}-", suffix=".tmp")
        temporary = Path(name)
        try:
            with os.fdopen(descriptor, "w", encoding="utf-8") as handle:
                json.dump({"key": key, "value": value}, handle)
            os.replace(temporary, path)
        finally:
            temporary.unlink(missing_ok=True)  # left only where writing failed
    except OSError:
        pass  # a read-only or full cache directory: the value is computed again next time


def cached(kind: str, parts: Sequence[str], compute: Callable, encode: Callable, decode: Callable, *arguments):
    """``compute(*arguments)``, or its value stored under ``(kind, parts, compute)`` on disk.

    ``encode`` turns the value into JSON data, or :data:`MISSING` where it cannot be stored exactly; ``decode``
    turns the data back, raising ``ValueError``, ``TypeError``, ``KeyError`` or ``IndexError`` on data it does not
    accept (the entry is then computed and stored again).  Exceptions of ``compute`` propagate; nothing is
    stored for them.
    """
    key = entry_key(kind, parts, compute)
    data = read_entry(kind, key)
    if data is not MISSING:
        try:
            return decode(data)
        except (ValueError, TypeError, KeyError, IndexError):
            pass
    value = compute(*arguments)
    data = encode(value)
    if data is not MISSING:
        write_entry(kind, key, data)
    return value
