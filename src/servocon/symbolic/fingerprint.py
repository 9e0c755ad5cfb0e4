"""Fingerprints: a hash of a value's whole content, for the keys of on-disk cache entries
(:mod:`servocon.symbolic.cache`) whose inputs are objects rather than texts (a model, a problem's maneuver).

A fingerprint is a SHA-256 over a canonical, typed encoding of the value: numbers by their exact ``repr`` (a
float's shortest round-trip text), arrays by dtype, shape and bytes, mappings in a sorted order, sympy expressions
as a Merkle hash over their graph (each shared subexpression hashed once, so a robot's expression graph costs its
number of nodes, not the size of its tree), dataclasses by their fields, and servocon's own objects (and scipy's
interpolants) by their attributes.  A value that it cannot encode exactly (a callable, a CasADi object, an
object of a user's class whose behaviour lies in code it cannot see) raises :class:`Unencodable`: the caller then
computes without the cache, since a key that missed an input could read an entry computed for other inputs.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import types
from collections.abc import Mapping
from functools import cached_property

import numpy as np
import sympy as sp
from sympy.core.function import AppliedUndef

# Modules whose objects are encoded by their attributes: servocon's own (their code is part of the cache keys,
# see servocon.symbolic.cache.package_digest) and scipy's interpolants (a spline is its knots and coefficients).
_BY_ATTRIBUTES = ("servocon.", "scipy.interpolate.")
# Libraries whose functions are encoded by name (the callers key their entries on these libraries' versions).
_LIBRARIES = ("numpy", "scipy")
_FUNCTIONS = (types.FunctionType, types.BuiltinFunctionType, np.ufunc)


class Unencodable(TypeError):
    """A value whose content a fingerprint cannot capture exactly."""


def fingerprint(value) -> str:
    """The hex SHA-256 of ``value``'s canonical encoding; raises :class:`Unencodable` (see the module docstring)."""
    digest = hashlib.sha256()
    try:
        _Encoder(digest).feed(value)
    except RecursionError as exc:  # a cycle through attributes, or a graph deeper than Python's stack
        raise Unencodable("a value nested too deeply to encode") from exc
    return digest.hexdigest()


class _Encoder:
    def __init__(self, digest):
        self.digest = digest
        self.sympy_memo: dict[int, tuple[bytes, sp.Basic]] = {}  # id -> (hash, node): the node keeps its id unique

    def write(self, tag: str, text: str = "") -> None:
        self.digest.update(f"{tag}\x01{len(text)}\x01{text}\x02".encode())

    def feed(self, value) -> None:  # noqa: PLR0911, PLR0912 - one branch per kind of value
        if value is None:
            self.write("none")
        elif isinstance(value, (bool, np.bool_)):
            self.write("bool", repr(bool(value)))
        elif isinstance(value, enum.Enum):
            self.write("enum", f"{type(value).__module__}.{type(value).__qualname__}.{value.name}")
        elif isinstance(value, (int, np.integer)):
            self.write("int", repr(int(value)))
        elif isinstance(value, (float, np.floating)):
            self.write("float", float.__repr__(float(value)))
        elif isinstance(value, (complex, np.complexfloating)):
            value = complex(value)
            self.write("complex", f"{float.__repr__(value.real)},{float.__repr__(value.imag)}")
        elif isinstance(value, str):
            self.write("str", value)
        elif isinstance(value, bytes):
            self.write("bytes", value.hex())
        elif isinstance(value, np.ndarray):
            self._array(value)
        elif isinstance(value, sp.MatrixBase):
            self.write("matrix", f"{value.shape[0]}x{value.shape[1]}")
            for entry in value:
                self.digest.update(self._sympy(sp.sympify(entry)))
        elif isinstance(value, sp.Basic):
            self.write("sympy")
            self.digest.update(self._sympy(value))
        elif isinstance(value, Mapping):
            self._mapping(value)
        elif isinstance(value, (list, tuple)):
            self.write(type(value).__name__, str(len(value)))
            for item in value:
                self.feed(item)
        elif isinstance(value, (set, frozenset)):
            self.write("set", str(len(value)))
            for item in sorted(fingerprint(item) for item in value):
                self.write("item", item)
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            self._type(value)
            for item in dataclasses.fields(value):
                self.write("field", item.name)
                self.feed(getattr(value, item.name))
        elif isinstance(value, _FUNCTIONS) and str(getattr(value, "__module__", "")).startswith(_LIBRARIES):
            # A library's function (a spline's array namespace): named, its code fixed by the library's version.
            self.write("function", f"{value.__module__}.{value.__qualname__}")
        elif type(value).__module__.startswith(_BY_ATTRIBUTES) and hasattr(value, "__dict__"):
            self._type(value)
            self._mapping(_attributes(value))
        else:
            raise Unencodable(f"cannot fingerprint a {type(value).__module__}.{type(value).__qualname__}")

    def _type(self, value) -> None:
        self.write("object", f"{type(value).__module__}.{type(value).__qualname__}")

    def _array(self, value: np.ndarray) -> None:
        if value.dtype.hasobject:
            self.write("object array", repr(value.shape))
            for item in value.ravel():
                self.feed(item)
            return
        self.write("array", f"{value.dtype.str}{value.shape}")
        self.digest.update(np.ascontiguousarray(value).tobytes())

    def _mapping(self, value: Mapping) -> None:
        self.write("mapping", str(len(value)))
        for key, item in sorted(((fingerprint(key), item) for key, item in value.items()), key=lambda pair: pair[0]):
            self.write("key", key)
            self.feed(item)

    def _sympy(self, node: sp.Basic) -> bytes:
        kept = self.sympy_memo.get(id(node))
        if kept is not None:
            return kept[0]
        digest = hashlib.sha256()
        if node.args:
            # The head: the class, and for an undefined function f(x) the function itself (its name, assumptions).
            head = sp.srepr(node.func) if isinstance(node, AppliedUndef) else type(node).__qualname__
            digest.update(f"{type(node).__module__}.{head}\x01{len(node.args)}\x02".encode())
            for argument in node.args:
                if not isinstance(argument, sp.Basic):
                    raise Unencodable(f"a sympy {type(node).__name__} with a {type(argument).__name__} argument")
                digest.update(self._sympy(argument))
        else:  # an atom: its srepr is exact (a Float keeps its digits, a Symbol its assumptions)
            digest.update(f"atom\x01{sp.srepr(node)}\x02".encode())
        value = digest.digest()
        self.sympy_memo[id(node)] = (value, node)
        return value


def _attributes(value) -> dict:
    """``value``'s instance attributes without the values of its cached properties (derived from the others, and
    present only after first use)."""
    derived = {
        name for klass in type(value).__mro__ for name, v in vars(klass).items() if isinstance(v, cached_property)
    }
    return {name: item for name, item in vars(value).items() if name not in derived}
