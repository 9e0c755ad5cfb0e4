"""Actuator limits: the range of each input, the rate at which it may change, and joint-velocity limits.

A drive delivers a bounded force or torque (``lo <= u <= hi``), changes it at a bounded rate
(``|du/dt| <= r``), and a joint turns at a bounded speed (``|q'| <= r``).  A model declares them
(:meth:`~servocon.model.mechanical.MechanicalModel.with_limits`, the ``limits=`` and ``rate_limits=``
arguments of its constructors and of :func:`servocon.load`, a model file's ``limits:`` section, a URDF's
``<limit effort= velocity=>``); every computed motion is checked against them after the solve
(:func:`check_limits`).  Unlike a condition of the model (:mod:`servocon.model.conditions`), a limit never
changes the motion's physics: an exceeded limit is a :class:`PhysicalValidityWarning` naming the quantity, when
it is first exceeded and by how much, and :meth:`servocon.Result.check_limits` turns it into an error.

The rate of an input is taken between consecutive time points of the result, ``(u[i+1] - u[i]) / (t[i+1] -
t[i])``: the exact rate of the piecewise-linear input a drive is commanded with on that grid.
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Mapping

import numpy as np

from servocon.exceptions import ModelError, PhysicalValidityWarning

KINDS = ("input", "input rate", "joint velocity")


def _number(model: str, what: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ModelError(f"Model '{model}': {what} must be a number, got {value!r}.")
    if not math.isfinite(float(value)):
        raise ModelError(
            f"Model '{model}': {what} must be a finite number, got {value!r}. A drive's limit is a real number; "
            f"leave out a quantity that has no limit."
        )
    return float(value)


def _known(model: str, names, given: Mapping, what: str, kind: str) -> None:
    unknown = sorted(str(k) for k in given if str(k) not in names)
    if unknown:
        valid = ", ".join(names) or "(none)"
        raise ModelError(
            f"Model '{model}' has no {kind} {', '.join(unknown)}: {what} are given by {kind} name. Valid "
            f"names: {valid}."
        )


def checked_limits(model: str, inputs, coordinates, limits=None, rate_limits=None, velocity_limits=None):
    """``(limits, rate_limits, velocity_limits)`` as checked dicts: ``{input: (lo, hi)}`` with finite ``lo <=
    hi``, ``{input: r}`` and ``{coordinate: r}`` with finite ``r > 0``.  Unknown names, ``lo > hi``, non-finite or
    non-numeric values raise :class:`ModelError` naming the quantity and the fix."""
    inputs, coordinates = [str(u) for u in inputs], [str(q) for q in coordinates]
    checked: list[dict] = [{}, {}, {}]
    for given, names, kind, what in (
        (limits, inputs, "input", "limits"),
        (rate_limits, inputs, "input", "rate_limits"),
        (velocity_limits, coordinates, "coordinate", "velocity_limits"),
    ):
        if given is None:
            continue
        if not isinstance(given, Mapping):
            raise ModelError(f"Model '{model}': {what} must map names to values, got {type(given).__name__}.")
        _known(model, names, given, what, kind)
        for key, value in given.items():
            name = str(key)
            if what == "limits":
                if isinstance(value, str | bytes) or not hasattr(value, "__len__") or len(value) != 2:
                    raise ModelError(
                        f"Model '{model}': the limit of input '{name}' must be a pair (lo, hi), got {value!r}."
                    )
                lo, hi = (
                    _number(model, f"the {side} limit of input '{name}'", v)
                    for side, v in zip(("lower", "upper"), value, strict=True)
                )
                if lo > hi:
                    raise ModelError(
                        f"Model '{model}': the limits of input '{name}' have lo = {lo:g} > hi = {hi:g}. Give them "
                        f"as (lo, hi) with lo <= hi, e.g. ({hi:g}, {lo:g})."
                    )
                checked[0][name] = (lo, hi)
            else:
                r = _number(model, f"the {what[:-1].replace('_', ' ')} of {kind} '{name}'", value)
                if not r > 0:
                    raise ModelError(
                        f"Model '{model}': the {what[:-1].replace('_', ' ')} of {kind} '{name}' must be positive "
                        f"(a bound on the absolute value), got {r:g}."
                    )
                checked[1 if what == "rate_limits" else 2][name] = r
    return tuple(checked)


def limit_bands(model) -> list[tuple[str, str, int, float, float]]:
    """The model's limits as ``(quantity, kind, column, lo, hi)``: the column of ``u`` (inputs and their rates)
    or of ``v`` (joint velocities), the bounds on the value or on its rate."""
    inputs, coordinates = model.input_names, model.coordinate_names
    bands = [(name, "input", inputs.index(name), lo, hi) for name, (lo, hi) in model.limits.items()]
    bands += [(f"rate of {n}", "input rate", inputs.index(n), -r, r) for n, r in model.rate_limits.items()]
    bands += [
        (f"velocity of {n}", "joint velocity", coordinates.index(n), -r, r) for n, r in model.velocity_limits.items()
    ]
    return bands


def check_limits(problem, t, V, U) -> dict:
    """The model's limits along the motion ``(t, V, U)``: warns :class:`PhysicalValidityWarning` for each
    exceeded one (which quantity, when first, by how much) and returns ``{quantity: record}`` for the result's
    provenance, each record with ``kind``, ``lo``, ``hi``, ``margin`` (the smallest distance to the nearer
    bound, negative where exceeded), ``at`` (when), ``value`` (the quantity there), ``min`` and ``max`` (its
    range), ``first`` (the first time outside, or None) and ``excess`` (the largest amount outside, 0 where
    within)."""
    model = problem.model
    bands = limit_bands(model) if getattr(model, "limits", None) is not None else []
    summary = {}
    t = np.asarray(t, dtype=float)
    for quantity, kind, column, lo, hi in bands:
        if kind == "input rate":
            values, times = np.diff(U[:, column]) / np.diff(t), t[1:]
        else:
            values, times = (U if kind == "input" else V)[:, column], t
        if values.size == 0:
            continue
        slack = np.minimum(hi - values, values - lo)
        worst = int(np.argmin(slack))
        outside = np.flatnonzero(~(slack >= 0))
        record = {"kind": kind, "lo": lo, "hi": hi, "margin": float(slack[worst]), "at": float(times[worst])}
        record |= {"value": float(values[worst]), "min": float(np.min(values)), "max": float(np.max(values))}
        record |= {"first": float(times[outside[0]]) if outside.size else None, "excess": max(0.0, -record["margin"])}
        summary[quantity] = record
        if outside.size:
            warnings.warn(
                _message(problem, quantity, record, values[outside[0]], times.size, outside.size),
                PhysicalValidityWarning,
                stacklevel=5,
            )
    return summary


def summary_limits(model, summary) -> dict:
    """The records of :func:`check_limits` (``kind``, ``lo``, ``hi``, ``margin``, ``at``, ``min``, ``max``) from a
    run's :class:`~servocon.routes.summary.RunSummary`, which keeps each input's range and each rate's and joint
    velocity's peak magnitude (then ``min, max = -peak, peak``), with their times; no warning."""
    records = {}
    for quantity, kind, _, lo, hi in limit_bands(model):
        name = quantity.split(" of ", 1)[-1]
        if kind == "input":
            low, t_low, high, t_high = summary.input_ranges[name]
        else:
            peak, t_peak = (summary.peak_rates if kind == "input rate" else summary.peak_velocities)[name]
            low, t_low, high, t_high = -peak, t_peak, peak, t_peak
        margin, at = (hi - high, t_high) if hi - high <= low - lo else (low - lo, t_low)
        records[quantity] = {"kind": kind, "lo": lo, "hi": hi, "margin": margin, "at": at, "min": low, "max": high}
    return records


def unit(model, quantity: str, kind: str) -> str:
    """The unit of a limited quantity, from the model's units (empty where unknown)."""
    name = quantity.split(" of ", 1)[-1]
    base = dict(getattr(model, "units", {}) or {}).get(name, "")
    return f"{base}/s" if base and kind != "input" else base


def _message(problem, quantity: str, record: dict, value: float, points: int, outside: int) -> str:
    u = unit(problem.model, quantity, record["kind"])
    u = f" {u}" if u else ""
    return (
        f"The motion of '{problem.name}' exceeds the limit {record['lo']:g} <= {quantity} <= {record['hi']:g}{u} "
        f"first at t = {record['first']:.6g} s ({quantity} = {value:.6g}{u} there; {outside} of {points} time "
        f"points outside), by at most {record['excess']:.4g}{u} at t = {record['at']:.6g} s. A longer or gentler "
        f"maneuver (servocon.fastest finds the shortest one within the limits) or a stronger drive."
    )


def violations(limits: Mapping) -> list[str]:
    """Sentences naming each exceeded limit of a result's ``provenance["limits"]``: which, when first, by how much."""
    return [
        f"{quantity} outside [{r['lo']:g}, {r['hi']:g}] first at t = {r['first']:.6g} s, by at most "
        f"{r['excess']:.4g} at t = {r['at']:.6g} s"
        for quantity, r in limits.items()
        if r["first"] is not None
    ]


def with_limits(problem, limits=None, rate_limits=None, velocity_limits=None):
    """``problem`` whose model declares these limits besides its own (see
    :meth:`~servocon.model.mechanical.MechanicalModel.with_limits`); it shares the compiled functions and plans
    (limits change no equation).  ``problem`` itself where none is given."""
    if limits is None and rate_limits is None and velocity_limits is None:
        return problem
    return problem._replace(model=problem.model.with_limits(limits, rate_limits, velocity_limits))
