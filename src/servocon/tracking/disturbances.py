"""Input disturbances of the plant: a step, and band-limited noise from a seed.

A disturbance is a generalized force added to the inputs, ``B(q) (u + d(t))``: what a wrong friction model, a
gust or a cogging torque does to the plant.  Each is a function of time only, reproducible from its seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from servocon.checks import real
from servocon.exceptions import OptionError

# Band-limited noise is white noise at this many samples per period of its bandwidth, low-pass filtered
# (4th-order Butterworth, forward and backward: no phase lag) and interpolated by a cubic spline: smooth, so
# an adaptive integrator meets no jumps.
SAMPLES_PER_PERIOD = 20
FILTER_ORDER = 4


def _check_input_name(name) -> None:
    if name is not None and not isinstance(name, str):
        raise OptionError(f"A disturbance's input is an input name (or None for a model with one input), got {name!r}.")


def _input_index(problem, name) -> int:
    names = problem.model.input_names
    if name is None and len(names) == 1:
        return 0
    if name not in names:
        raise OptionError(f"Unknown input '{name}' for a disturbance; the model's inputs are {', '.join(names)}.")
    return names.index(name)


@dataclass(frozen=True)
class Step:
    """A step of ``magnitude`` (the input's unit) on ``input`` from ``time`` [s] on."""

    magnitude: float
    time: float = 0.0
    input: str | None = None

    def __post_init__(self):
        real("Step magnitude", self.magnitude)
        real("Step time", self.time)
        _check_input_name(self.input)

    def signal(self, problem, t0: float, t_end: float, rng: np.random.Generator):
        j, m = _input_index(problem, self.input), problem.n_inputs

        def d(t):
            t = np.atleast_1d(t)
            out = np.zeros((t.size, m))
            out[t >= self.time, j] = self.magnitude
            return out

        return d, [self.time] if t0 < self.time < t_end else []


@dataclass(frozen=True)
class BandLimitedNoise:
    """Gaussian noise of root-mean-square ``rms`` (the input's unit) and bandwidth ``bandwidth`` [Hz] on
    ``input``, drawn from the plant's seed."""

    rms: float
    bandwidth: float = 5.0
    input: str | None = None

    def __post_init__(self):
        if real("BandLimitedNoise rms", self.rms) < 0:
            raise OptionError(f"BandLimitedNoise rms = {self.rms!r}: give a non-negative size in the input's unit.")
        try:
            real("BandLimitedNoise bandwidth", self.bandwidth, positive=True)
        except OptionError:
            raise OptionError(f"BandLimitedNoise bandwidth = {self.bandwidth!r} Hz: give a positive rate.") from None
        _check_input_name(self.input)

    def signal(self, problem, t0: float, t_end: float, rng: np.random.Generator):
        from scipy.signal import butter, sosfiltfilt  # slow to import: only where band-limited noise is asked for

        j, m = _input_index(problem, self.input), problem.n_inputs
        rate = SAMPLES_PER_PERIOD * self.bandwidth
        t = np.arange(t0, t_end + 2.0 / rate, 1.0 / rate)
        white = rng.standard_normal(t.size + 64)  # padding: the filter's ends settle outside [t0, t_end]
        sos = butter(FILTER_ORDER, self.bandwidth, fs=rate, output="sos")
        band = sosfiltfilt(sos, white)[32 : 32 + t.size]
        band *= self.rms / max(np.sqrt(np.mean(band**2)), np.finfo(float).tiny)
        spline = CubicSpline(t, band)

        def d(times):
            times = np.atleast_1d(times)
            out = np.zeros((times.size, m))
            out[:, j] = spline(times)
            return out

        return d, []


def combined(disturbances, problem, t0: float, t_end: float, rng) -> tuple:
    """``d(t)`` (shape ``(N, m)``) of all ``disturbances`` and the times where it jumps."""
    signals, jumps = [], []
    for item in disturbances:
        if not hasattr(item, "signal"):
            raise OptionError(
                f"A disturbance must be servocon.tracking.Step or BandLimitedNoise, got {type(item).__name__}."
            )
        d, times = item.signal(problem, t0, t_end, rng)
        signals.append(d)
        jumps += times
    m = problem.n_inputs

    def d(t):
        t = np.atleast_1d(t)
        total = np.zeros((t.size, m))
        for s in signals:
            total += s(t)
        return total

    return d, sorted(set(jumps))
