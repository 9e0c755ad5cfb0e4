"""What servocon's disk cache (:func:`~servocon.symbolic.cache.cache_directory`) holds, and room made in it.

Every entry is a value servocon can compute again: machine code (``*.so``; ``*.casadi`` from servocon's earlier
versions) and the results of symbolic and analysis steps (``*.json``).  Nothing evicts them on its own, so a user
who solves many different structures (robots of every size, sweeps over model files) sees the directory grow;
:func:`prune_cache` removes the entries used least recently until the cache fits a size, :func:`clear_cache`
removes them all.

A compile first makes room (:func:`make_room`): the cache is kept within ``$SERVOCON_CACHE_MAX_SIZE`` (default
:data:`DEFAULT_MAX_SIZE`), the entries used least recently going first.

Removing is safe while other processes use the cache: a process that has an entry open keeps reading it (POSIX
unlink), one that finds it gone computes it again, and an entry whose compile is running (its lock is held by a
live process, :func:`~servocon.symbolic.background.compile_in_progress`) is never touched.  A temporary file of
an atomic write that a killed process left behind is removed once it is older than :data:`STALE_TEMPORARY_SECONDS`.
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

from servocon.exceptions import OptionError
from servocon.symbolic.background import compile_in_progress
from servocon.symbolic.cache import cache_directory
from servocon.symbolic.libraries import remove_stale_libraries

# An atomic write renames its temporary file within seconds, and a background compile removes its source when
# it ends; one this old belongs to a process that died.
STALE_TEMPORARY_SECONDS = 3600.0
# The size a cache is kept within: a few hundred robots' machine code (a 12-joint chain's block is ~10 MB).
DEFAULT_MAX_SIZE = "2G"
MAX_SIZE_VARIABLE = "SERVOCON_CACHE_MAX_SIZE"
TEMPORARY_PATTERNS = ("*.tmp", ".vm-*.casadi")
# ".casadi": machine code as servocon's earlier versions stored it, listed so that it is pruned like the rest.
ENTRY_SUFFIXES = (".so", ".casadi", ".json")
# Files that live beside an entry: a compile's lock and the marker of a block's first run (background).
COMPANION_SUFFIXES = (".lock", ".seen")
_KIND = re.compile(r"^(?P<kind>.+?)-[0-9a-f]{16,}$")

# Sizes as people write them: 500M, 2G, 100k, 1.5GB, or bytes.
_SIZE = re.compile(r"^\s*(?P<number>\d+(?:\.\d*)?|\.\d+)\s*(?P<unit>[kmgt]?)(?:i?b)?\s*$", re.IGNORECASE)
_UNITS = {"": 1, "k": 1024, "m": 1024**2, "g": 1024**3, "t": 1024**4}


@dataclass(frozen=True)
class CacheEntry:
    """One entry: its file, its kind (the name before the key: ``bdf`` for a step block, ``analysis``...), its
    size in bytes (companions included) and when it was last used (the later of access and modification time,
    seconds since the epoch; file systems mounted ``relatime`` update the access time about once a day)."""

    path: Path
    kind: str
    size: int
    last_used: float


def parse_size(text: str) -> int:
    """``"500M"`` -> bytes (binary units k, M, G, T, with or without ``B``); ValueError naming the form."""
    match = _SIZE.match(str(text))
    if match is None:
        raise ValueError(f"'{text}' is not a size: give a number of bytes or one with k, M, G or T (e.g. 500M)")
    return int(float(match["number"]) * _UNITS[match["unit"].lower()])


def cache_entries(directory: Path | None = None) -> list[CacheEntry]:
    """The entries of the cache in ``directory`` (default: the cache), least recently used first."""
    directory = cache_directory() if directory is None else Path(directory)
    entries = []
    try:
        # Hidden files are not entries: a background compile's source (.vm-*), removed when it ends.
        paths = [p for p in directory.iterdir() if p.suffix in ENTRY_SUFFIXES and not p.name.startswith(".")]
    except OSError:  # no cache yet, or not a directory: nothing in it
        return []
    for path in paths:
        try:
            status = path.stat()
        except OSError:  # removed meanwhile by another process
            continue
        size = status.st_size + sum(_size(_companion(path, suffix)) for suffix in COMPANION_SUFFIXES)
        match = _KIND.match(path.stem)
        kind = match["kind"] if match else path.stem
        entries.append(CacheEntry(path, kind, size, max(status.st_atime, status.st_mtime)))
    return sorted(entries, key=lambda entry: (entry.last_used, entry.path.name))


def cache_summary(directory: Path | None = None) -> dict[str, tuple[int, int]]:
    """``{kind: (entries, bytes)}`` of the cache in ``directory``, the largest kinds first."""
    totals: dict[str, list[int]] = {}
    for entry in cache_entries(directory):
        total = totals.setdefault(entry.kind, [0, 0])
        total[0] += 1
        total[1] += entry.size
    return {kind: (n, size) for kind, (n, size) in sorted(totals.items(), key=lambda item: -item[1][1])}


def prune_cache(max_bytes: int, directory: Path | None = None) -> list[CacheEntry]:
    """Remove the least recently used entries until the cache in ``directory`` holds at most ``max_bytes``
    (entries whose compile is running stay; they still count); returns the entries removed."""
    if max_bytes < 0:
        raise ValueError(f"a cache size must not be negative, got {max_bytes} bytes")
    directory = cache_directory() if directory is None else Path(directory)
    _remove_stale_temporaries(directory)
    entries = cache_entries(directory)
    total = sum(entry.size for entry in entries)
    removed = []
    for entry in entries:
        if total <= max_bytes:
            break
        if _remove(entry):
            removed.append(entry)
            total -= entry.size
    return removed


def clear_cache(directory: Path | None = None) -> list[CacheEntry]:
    """Remove every entry of the cache in ``directory`` but those being compiled; returns the entries removed."""
    return prune_cache(0, directory)


def max_size() -> int:
    """The size in bytes the cache is kept within: ``$SERVOCON_CACHE_MAX_SIZE`` or :data:`DEFAULT_MAX_SIZE`;
    OptionError for a value that is no size."""
    text = os.environ.get(MAX_SIZE_VARIABLE, "").strip() or DEFAULT_MAX_SIZE
    try:
        return parse_size(text)
    except ValueError as exc:
        raise OptionError(f"{MAX_SIZE_VARIABLE}: {exc}; set it to a size such as 500M, or unset it") from None


def make_room(directory: Path | None = None) -> list[CacheEntry]:
    """Keep the cache within :func:`max_size` before a new entry is written (see :func:`prune_cache`)."""
    return prune_cache(max_size(), directory)


def _remove(entry: CacheEntry) -> bool:
    if compile_in_progress(entry.path):
        return False
    entry.path.unlink(missing_ok=True)
    for suffix in COMPANION_SUFFIXES:
        _companion(entry.path, suffix).unlink(missing_ok=True)  # a lock here is stale: its compile has ended
    return True


def _remove_stale_temporaries(directory: Path) -> None:
    remove_stale_libraries()
    now = time.time()
    try:
        temporaries = [path for pattern in TEMPORARY_PATTERNS for path in directory.glob(pattern)]
    except OSError:
        return
    for path in temporaries:
        try:
            if now - path.stat().st_mtime > STALE_TEMPORARY_SECONDS:
                path.unlink()
        except OSError:
            pass  # renamed into place or removed meanwhile


def _companion(path: Path, suffix: str) -> Path:
    return path.with_name(path.name + suffix)


def _size(path: Path) -> int:
    try:
        return os.stat(path).st_size
    except OSError:
        return 0


__all__ = [
    "CacheEntry",
    "cache_entries",
    "cache_summary",
    "clear_cache",
    "make_room",
    "max_size",
    "parse_size",
    "prune_cache",
]
