"""What :meth:`~servocon.routes.base.Plan.run_many` keeps of each run: a :class:`RunSummary`, made from a Result
by :func:`summarize` (or step by step by the batched loop, :mod:`servocon.routes.many`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from servocon.results.result import Result


@dataclass
class RunSummary:
    """What :meth:`~servocon.routes.base.Plan.run_many` keeps of a run: the largest ``|u|`` of each input, the
    final tracking error ``max |y - y~|`` at ``t_end``, the verification's verdict (None where not verified), the wall
    time, the data of the run and, for a failed run, the error (then the other fields are empty).

    What an actuator-limit check needs (:func:`servocon.fastest`), each over the run's time points ``t0 + i
    dt`` with the time where it occurs: ``input_ranges`` ``{input: (min, t_min, max, t_max)}``; ``peak_rates``
    ``{input: (max |du/dt|, t)}`` (the rate between consecutive points, at the later one, as
    :func:`~servocon.model.limits.check_limits` takes it); ``peak_velocities`` ``{coordinate: (max |q'|, t)}``;
    ``condition_minima`` ``{condition: (min, t)}`` of the model's conditions."""

    parameters: dict
    peak_inputs: dict = field(default_factory=dict)
    input_ranges: dict = field(default_factory=dict)
    peak_rates: dict = field(default_factory=dict)
    peak_velocities: dict = field(default_factory=dict)
    condition_minima: dict = field(default_factory=dict)
    final_error: float = float("nan")
    verified: bool | None = None
    wall_time: float = 0.0
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def summarize(result: Result, parameters, wall_time: float) -> RunSummary:
    """The :class:`RunSummary` of a Result."""
    t, U = result.t, result.u
    peaks = np.max(np.abs(U), axis=0)
    lows, highs = _largest(-U, t), _largest(U, t)
    rates = np.abs(np.diff(U, axis=0)) / np.diff(t)[:, None]
    verification = result.verification
    return RunSummary(
        parameters=dict(parameters or {}),
        peak_inputs={name: float(peak) for name, peak in zip(result.input_names, peaks, strict=True)},
        input_ranges={
            name: (-low[0], low[1], *high) for name, low, high in zip(result.input_names, lows, highs, strict=True)
        },
        peak_rates=dict(zip(result.input_names, _largest(rates, t[1:]), strict=True)),
        peak_velocities=dict(zip(result.coordinate_names, _largest(np.abs(result.v), t), strict=True)),
        condition_minima={n: (r["minimum"], r["at"]) for n, r in result.provenance.get("conditions", {}).items()},
        final_error=float(np.max(np.abs(result.position_residual[-1]))),
        verified=None if verification is None else bool(verification.ok),
        wall_time=wall_time,
    )


def _largest(values: np.ndarray, t: np.ndarray) -> list[tuple[float, float]]:
    """``(max, t at the max)`` of each column of ``values`` (rows: the times ``t``); ``(-inf, nan)`` for none."""
    if values.shape[0] == 0:
        return [(-np.inf, np.nan)] * values.shape[1]
    rows = np.argmax(values, axis=0)
    return [(float(values[i, j]), float(t[i])) for j, i in enumerate(rows)]


class RunningLargest:
    """The running largest value of each quantity of each run of a batch (``value``, ``k x S``) and when
    (``time``), block by block (:mod:`servocon.routes.many`)."""

    def __init__(self, values: np.ndarray, t0: np.ndarray):
        self.value = np.array(values, dtype=float)
        self.time = np.broadcast_to(t0, self.value.shape).copy()

    def update(self, values: np.ndarray, times: np.ndarray, used: np.ndarray, whole: bool, sign: float = 1.0) -> None:
        """Take in ``sign * values`` (``values``: ``k x S x B``; ``sign``: 1 or -1) at ``times`` (``S x B``), of which
        the steps ``used`` (``S x B``; ``whole``: all of them).  For ``sign = -1`` the smallest of ``values`` is
        found (the first, as ``argmax`` of ``-values`` finds it) and negated: the same numbers without the negated
        copy of a block's outputs."""
        if not whole:
            values = np.where(used[None], values, -sign * np.inf)
        at = np.argmax(values, axis=2) if sign > 0 else np.argmin(values, axis=2)  # (k, S)
        best = sign * np.take_along_axis(values, at[:, :, None], axis=2)[:, :, 0]
        larger = best > self.value
        self.value = np.where(larger, best, self.value)
        self.time = np.where(larger, np.take_along_axis(times, at.T, axis=1).T, self.time)

    def named(self, names, j: int) -> dict:
        """``{name: (value, time)}`` of run ``j``."""
        return {name: (float(self.value[k, j]), float(self.time[k, j])) for k, name in enumerate(names)}
