"""In-memory caches held by their owner and asked by others (the on-disk cache is :mod:`servocon.symbolic.cache`).

A compiled problem's CasADi functions serve many derived evaluators (the plant's right-hand side, the
conditions, the terms along a motion, the tracking laws).  Each is built once on first use and kept with the
compiled problem that it was built from, so that it is shared by every problem that shares the compiled
functions and goes when they go.  The modules that build them ask the owner's :class:`MemoryCache`; none
writes into the owner itself.  A problem and a plan hold one each in the same way.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import Any


class MemoryCache:
    """Values built once per key on first request, kept by their owner.

    A key is a tuple whose first item names the kind of value (``("plant", substeps)``); the number of entries
    of one kind may be bounded (the oldest goes first), for values that are built per size of a batch.
    """

    def __init__(self) -> None:
        self._kinds: dict[Hashable, dict[Hashable, Any]] = {}

    def get(self, key: tuple, build: Callable[[], Any], keep: int | None = None) -> Any:
        """The value kept under ``key``, built by ``build()`` on the first request.

        Parameters
        ----------
        key : tuple
            The kind of value (its first item) and what the value depends on (the rest).
        build : callable
            Called without arguments where no value is kept under ``key``; what it returns is kept.
        keep : int, optional
            At most this many values of the key's kind are kept: the oldest goes before a new one is built.

        Returns
        -------
        object
            The value kept under ``key``.
        """
        entries = self._kinds.setdefault(key[0], {})
        rest = key[1:]
        if rest in entries:
            return entries[rest]
        value = build()
        if keep is not None:
            while len(entries) >= keep:
                entries.pop(next(iter(entries)))
        entries[rest] = value
        return value

    def __contains__(self, key: tuple) -> bool:
        return key[1:] in self._kinds.get(key[0], {})

    def __len__(self) -> int:
        return sum(len(entries) for entries in self._kinds.values())


__all__ = ["MemoryCache"]
