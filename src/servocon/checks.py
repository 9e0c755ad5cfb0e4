"""Checks of the values handed to servocon's public calls, made before any work is done.

Types (real finite numbers, booleans, names from a set), ranges and unknown keyword names.  A bad value
raises :class:`~servocon.exceptions.OptionError` (or the error the caller names), saying what was given and
what is allowed.  The checks of one call's options live with that call: the solve's time grid and memory in
:mod:`servocon.routes.options`, Newton's in :mod:`servocon.solvers.newton`, the simulation's in
:mod:`servocon.verification.simulate`.
"""

from __future__ import annotations

import functools
import inspect
import math
import numbers

import numpy as np

from servocon.exceptions import ModelError, OptionError


def _kind(value) -> str:
    return type(value).__name__


def is_real(value) -> bool:
    """True for real numbers (int, float, numpy scalars), False for bools, strings, complex and arrays."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def real(name: str, value, *, positive: bool = False, error=OptionError) -> float:
    """``value`` as a float, after checking it is a real, finite (and if asked positive) number."""
    if not is_real(value):
        raise error(f"{name} must be a real number, got {value!r} ({_kind(value)}).")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise error(f"{name} must be a finite number, got {value!r}.")
    if positive and not number > 0:
        raise error(f"{name} must be a positive number, got {value!r}.")
    return number


def flag(name: str, value, allow_none: bool = False):
    """``value`` if it is True or False (or None where allowed)."""
    if value is None and allow_none:
        return None
    if not isinstance(value, (bool, np.bool_)):
        allowed = "True, False or None" if allow_none else "True or False"
        raise OptionError(f"{name} must be {allowed}, got {value!r} ({_kind(value)}).")
    return bool(value)


def choice(name: str, value, choices, allow_none: bool = True):
    """``value`` if it is one of the strings ``choices`` (or None where allowed)."""
    if value is None and allow_none:
        return None
    if not isinstance(value, str) or value not in choices:
        raise OptionError(f"Unknown {name} {value!r}. {name.capitalize()}s: {', '.join(choices)}.")
    return value


def integer(name: str, value, low: int, high: int, error=OptionError) -> int:
    """``value`` as an int in ``[low, high]``; whole floats (``4.0``, as from the command line) are accepted."""
    if not _whole(value) or not low <= int(value) <= high:
        raise error(f"{name} must be a whole number from {low} to {high}, got {value!r}.")
    return int(value)


def _whole(value) -> bool:
    """A real number without fractional part (ints beyond the float range are out of every bound anyway)."""
    try:
        return is_real(value) and math.isfinite(float(value)) and float(value).is_integer()
    except OverflowError:
        return False


def real_vector(name: str, value, size: int | None, error=ModelError, flat: bool = False) -> np.ndarray:
    """``value`` as a float vector of real, finite entries (``size`` of them, unless None).  With ``flat``, a
    nested value (a column, a pair of lists) is refused instead of read in row order."""
    what = f"{size} real numbers" if size is not None else "real numbers"
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be {what}, got {value!r}: {exc}") from exc
    if array.dtype == object and all(is_real(x) for x in array.ravel()):
        try:
            array = array.astype(float)
        except OverflowError as exc:
            raise error(f"{name} must be finite, got {value!r} (beyond the double range).") from exc
    if array.dtype.kind not in "iuf":
        raise error(f"{name} must be {what}, got {value!r} (entries of type {array.dtype}).")
    if flat and array.ndim > 1:
        raise error(f"{name} must be a flat sequence of {what}, got {value!r} (shape {array.shape}).")
    array = array.astype(float).ravel()
    if size is not None and array.shape != (size,):
        raise error(f"{name} has {size} values; got {array.size}.")
    if not np.all(np.isfinite(array)):
        raise error(f"{name} must be finite, got {array.tolist()}.")
    return array


SHAPES_KEPT = 64  # call shapes (positional count, keyword names) a checked function remembers as binding


def keyword_options(function):
    """Refuse unknown keywords (and surplus positional arguments) of ``function`` with an OptionError that
    lists the valid names, instead of Python's TypeError."""
    signature = inspect.signature(function)
    # Whether arguments bind depends only on how many are positional and which names the keywords have: a call
    # shaped as one that bound is not bound again (binding a signature of ~30 parameters costs ~50 us).
    shapes_bound: set[tuple[int, frozenset]] = set()

    @functools.wraps(function)
    def checked(*args, **kwargs):
        shape = (len(args), frozenset(kwargs))
        if shape not in shapes_bound:
            try:
                signature.bind(*args, **kwargs)
            except TypeError as exc:
                raise OptionError(f"{function.__name__}(): {exc}. {valid_names(signature)}") from None
            if len(shapes_bound) < SHAPES_KEPT:
                shapes_bound.add(shape)
        return function(*args, **kwargs)

    return checked


def check_keywords(what: str, options: dict, function, skip: int = 1) -> None:
    """Refuse the names in ``options`` that are not keywords of ``function`` (its first ``skip`` parameters,
    such as the problem, are not options)."""
    parameters = list(inspect.signature(function).parameters)[skip:]
    unknown = sorted(set(options) - set(parameters))
    if unknown:
        raise OptionError(
            f"{what}() got unknown option(s) {', '.join(unknown)}. Valid options: {', '.join(parameters)}."
        )


def valid_names(signature: inspect.Signature) -> str:
    names = [p.name for p in signature.parameters.values() if p.kind is not p.VAR_KEYWORD]
    return f"Valid arguments: {', '.join(names)}."


def check_initial_state(problem, initial_state) -> None:
    """``initial_state``: a pair ``(q0, v0)`` of f real, finite numbers each."""
    f = problem.n_coordinates
    pair = _items(initial_state)
    if pair is None or len(pair) != 2 or isinstance(initial_state, str):
        raise OptionError(f"initial_state must be a pair (q0, v0) of {f} numbers each, got {initial_state!r}.")
    real_vector("initial_state q0", pair[0], f, OptionError)
    real_vector("initial_state v0", pair[1], f, OptionError)


def _items(value) -> list | None:
    """The elements of a list-like value, or None."""
    try:
        return list(value)
    except TypeError:
        return None
