"""The analysis kept on disk: :func:`analyze` (what ``problem.analyze()`` calls) is
:func:`servocon.analysis.structure.analyze`, whose result a new process reads back instead of computing it
again (the continuation along the motion and the derivative-array test were most of what a warm ``servocon
solve`` added to the import of servocon).

An entry (:mod:`servocon.symbolic.cache`: JSON, written atomically) is keyed on everything the analysis depends
on: the model (every field: its equations, parameters with their defaults and bounds, nominal configuration),
the outputs and their names, the problem's parameter values, the maneuver (its kind and all of its data), the
options of the analysis, servocon's source files and version, the versions of CasADi, sympy, numpy and scipy,
and the processor (whose floating-point library rounds the rank tests).  A problem whose inputs the key cannot
capture exactly (a maneuver of the user's own class, see :mod:`servocon.symbolic.fingerprint`) is analysed
without the cache.  An entry holds every field of the :class:`~servocon.analysis.structure.Analysis` and the
examination along the motion it made (:class:`~servocon.analysis.along.AlongMotion`, which the route choice
asks for), and is stored only if it reads back equal to what was computed.  Reading it emits the analysis'
warnings, as computing it does; errors (a realization that fails) are never stored, so they are raised again.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import types
import typing
import warnings

import numpy as np

from servocon.analysis import structure
from servocon.analysis.along import AlongMotion, examination_key, structure_of
from servocon.exceptions import ServoconWarning
from servocon.symbolic.cache import MISSING, entry_key, package_digest, read_entry, write_entry
from servocon.symbolic.fingerprint import Unencodable, fingerprint
from servocon.symbolic.jit import processor

KIND = "analysis"
_DECODE_ERRORS = (ValueError, TypeError, KeyError, IndexError)
_SIGNATURE = inspect.signature(structure.analyze)  # its options, with their defaults, are part of the key


# Its signature is that of structure.analyze (``__wrapped__``: the options that problem.analyze() checks).
@functools.wraps(structure.analyze, assigned=("__name__", "__qualname__"))
def analyze(problem, *arguments, **options) -> structure.Analysis:
    """:func:`servocon.analysis.structure.analyze` ``(problem, *arguments, **options)``, read back from the disk
    cache where an entry of the same inputs exists, else computed and stored (see the module docstring)."""
    bound = _SIGNATURE.bind(problem, *arguments, **options)
    bound.apply_defaults()
    key = _key(problem, {name: value for name, value in bound.arguments.items() if name != "problem"})
    if key is not None:
        stored = _read(key)
        if stored is not None:
            analysis, along = stored
            if along is not None:  # the examination the route choice asks the problem's data cache for
                problem.data_cache.get(_along_key(analysis), lambda: along)
            for note in analysis.warnings:
                warnings.warn(note, ServoconWarning, stacklevel=2)
            return analysis
    analysis = structure.analyze(problem, *arguments, **options)
    if key is not None:
        along_key = _along_key(analysis)
        _write(key, analysis, problem.data_cache.get(along_key, _absent) if along_key in problem.data_cache else None)
    return analysis


def _absent():
    raise AssertionError("asked only for a key the data cache holds")


def _along_key(analysis: structure.Analysis) -> tuple:
    """The key under which :func:`servocon.analysis.along.examine` keeps its examination for this structure
    (that of the solved system: with passive constraints its rank is ``p + n_c``, not ``p``)."""
    return examination_key(*structure_of(analysis))


def _key(problem, options: dict) -> str | None:
    """The entry's name, or None where an input cannot be fingerprinted exactly (then nothing is cached)."""
    import scipy

    inputs = (
        problem.model,
        problem.output_function,
        list(problem.output_names),
        problem.name,
        dict(problem.parameters),
        problem.trajectory,
        problem.default_t_end,
        problem.default_formulation,
        sorted(options.items()),
    )
    try:
        digest = fingerprint(inputs)
    except Unencodable:
        return None
    versions = f"numpy {np.__version__}|scipy {scipy.__version__}"
    return entry_key(KIND, [digest, package_digest(), versions, processor()], structure.analyze)


def _read(key: str) -> tuple[structure.Analysis, AlongMotion | None] | None:
    data = read_entry(KIND, key)
    if data is MISSING:
        return None
    try:
        return _decode(data)
    except _DECODE_ERRORS:
        return None  # partial, corrupt or of another layout: computed again (and written again)


def _decode(data) -> tuple[structure.Analysis, AlongMotion | None]:
    if not isinstance(data, dict) or set(data) != {"analysis", "along"}:
        raise ValueError("an analysis entry holds the analysis and its examination along the motion")
    analysis = _typed(data["analysis"], structure.Analysis)
    return analysis, None if data["along"] is None else _typed(data["along"], AlongMotion)


def _write(key: str, analysis: structure.Analysis, along: AlongMotion | None) -> None:
    """Store the entry if it reads back equal to what was computed (else it is computed each time: a NaN, a
    value of a type that JSON does not keep)."""
    try:
        data = {"analysis": _plain(analysis), "along": None if along is None else _plain(along)}
        analysis_back, along_back = _decode(data)
    except _DECODE_ERRORS:
        return
    if analysis_back == analysis and _same_along(along_back, along):
        write_entry(KIND, key, data)


def _same_along(a: AlongMotion | None, b: AlongMotion | None) -> bool:
    """Equal examinations, their ``samples`` compared too (their dataclass equality leaves them out)."""
    if a is None or b is None:
        return a is b
    if (a.samples is None) != (b.samples is None):
        return False
    return a == b and (
        a.samples is None or (a.samples.shape == b.samples.shape and np.array_equal(a.samples, b.samples))
    )


def _plain(value):
    """JSON data of a field's value (complex numbers as ``[re, im]``, arrays and tuples as lists); TypeError for
    what JSON would not keep exactly."""
    if value is None or type(value) in (bool, int, str):
        return value
    if type(value) is float:
        return value
    if isinstance(value, complex):
        return [value.real, value.imag]
    if dataclasses.is_dataclass(value):
        return {item.name: _plain(getattr(value, item.name)) for item in dataclasses.fields(value)}
    if isinstance(value, np.ndarray) and value.dtype == float:
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if isinstance(value, dict) and all(type(k) is str for k in value):
        return {k: _plain(item) for k, item in value.items()}
    raise TypeError(f"an analysis entry cannot keep a {type(value).__name__}")


def _typed(data, hint):  # noqa: PLR0911 - one branch per kind of annotation
    """``data`` read as a value of the annotation ``hint`` (the field types of the dataclasses above), checked:
    ValueError or TypeError for data of another shape."""
    origin, arguments = typing.get_origin(hint), typing.get_args(hint)
    if hint is type(None):
        if data is not None:
            raise ValueError("expected null")
        return None
    if origin in (typing.Union, types.UnionType):
        if data is None and type(None) in arguments:
            return None
        return _typed(data, next(a for a in arguments if a is not type(None)))
    if hint in (bool, int, str):
        if type(data) is not hint:
            raise TypeError(f"expected {hint.__name__}")
        return data
    if hint is float:
        if type(data) not in (int, float):
            raise TypeError("expected a number")
        return float(data)
    if hint is complex:
        real, imaginary = (_typed(x, float) for x in _list(data, 2))
        return complex(real, imaginary)
    if hint is np.ndarray:
        array = np.array(_list(data), dtype=float)
        if array.dtype != float or array.ndim != 2:
            raise ValueError("expected a table of numbers")
        return array
    if origin is list:
        return [_typed(x, arguments[0]) for x in _list(data)]
    if origin is tuple:
        if len(arguments) == 2 and arguments[1] is Ellipsis:
            return tuple(_typed(x, arguments[0]) for x in _list(data))
        return tuple(_typed(x, a) for x, a in zip(_list(data, len(arguments)), arguments, strict=True))
    if hint is dict or origin is dict:
        key_type, value_type = arguments or (str, str)
        if not isinstance(data, dict) or key_type is not str:
            raise TypeError("expected a mapping by name")
        return {k: _typed(v, value_type) for k, v in data.items()}
    if dataclasses.is_dataclass(hint):
        names = [item.name for item in dataclasses.fields(hint)]
        if not isinstance(data, dict) or sorted(data) != sorted(names):
            raise ValueError(f"expected the fields of {hint.__name__}")
        hints = typing.get_type_hints(hint)
        return hint(**{name: _typed(data[name], hints[name]) for name in names})
    raise TypeError(f"an analysis entry has no reader for {hint!r}")


def _list(data, length: int | None = None) -> list:
    if not isinstance(data, list) or (length is not None and len(data) != length):
        raise ValueError("expected a list" + (f" of {length}" if length is not None else ""))
    return data
