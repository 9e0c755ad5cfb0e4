"""Measured or planned outputs given as samples in time (:class:`Samples`), fitted by a spline of the degree the
solve needs.

High-index inverse dynamics differentiates the outputs ``index - 1`` times (the crane's inputs depend on
``y~''''``), so noise in samples is amplified by the fit's derivative.  Noisy samples are fitted by the penalised
smoothing spline of :mod:`servocon.model.smoothing`, which is linear in the data (coefficients ``c = S y``): the
noise of ``y~^(r)`` at time ``t`` has the standard deviation ``sigma ||d_r(t)^T S||``, with ``d_r(t)`` the
``r``-th derivatives of the basis at ``t``.  :meth:`Samples.noise_amplification` reports its largest value
relative to the peak of ``|y~^(r)|``, and a solve warns where it makes the inputs meaningless.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline

from servocon.exceptions import ServoconWarning, TrajectoryError
from servocon.model.piecewise import (
    PiecewiseTrajectory,
    check_smoothness,
    check_times,
    check_values,
    taylor_coefficients,
)
from servocon.model.smoothing import SmoothingFit

# The noise argument that asks for the noise to be estimated from the data (generalised cross-validation).
ESTIMATE = "estimate"

# A solve warns above this standard deviation of the noise in the highest derivative it uses, relative to that
# derivative's peak: a run's largest error is about three standard deviations (the fit's noise decorrelates over
# a few knot intervals, so a run holds dozens of nearly independent stretches), which then reaches 10 %.
NOISE_WARNING = 0.03


class Samples(PiecewiseTrajectory):
    """Outputs sampled at times ``t``, fitted by a spline of odd degree ``2k + 1`` (``k = smoothness``).

    Without ``noise`` the samples are taken as exact and the spline interpolates them (scipy's
    ``make_interp_spline``).  With ``noise`` (the standard deviation of the measurement noise, one number or one
    per output, or ``"estimate"``) it is the smoothing spline of degree ``2k + 1`` that minimises
    ``sum (y_i - y~(t_i))**2 + lam * integral (y~^(k+1))**2`` (see :mod:`servocon.model.smoothing`).  Its end
    conditions touch only the derivatives above ``k``, so the derivative the inputs depend on is not forced to
    zero at the ends.  ``lam`` is chosen per output by Mallows' ``C_p`` with the given noise, or by generalised
    cross-validation with ``"estimate"`` (then :attr:`noise` holds the estimate).  :attr:`fit_residual` is the RMS
    residual of the fit; :meth:`noise_amplification`
    estimates how the noise grows in a derivative, and a solve warns (:class:`~servocon.ServoconWarning`) with
    that number where the noise's standard deviation in ``y~^(index - 1)`` exceeds 3 % of its peak (the largest
    error over a run is about three times it).  The ends need not be at rest:
    a solve starts from the fit's own state there; outside the samples the output holds its end values.

    Parameters
    ----------
    t : array_like, shape (N,)
        Strictly increasing, finite sample times [s].
    y : array_like, shape (N, m) or (N,)
        The samples, one column per output in the problem's output order.
    smoothness : int or "auto", optional
        ``k``; "auto" (the default) lets each solve choose it (:mod:`servocon.routes.smoothness`), on a copy
        made by :meth:`with_smoothness`; the object itself evaluates as ``k = 4``.
    noise : float, array_like or "estimate", optional
        Standard deviation of the noise in the samples (per output, or one for all), in the outputs' units;
        ``"estimate"`` estimates it from the data (GCV).  None (the default): exact samples, interpolated.

    Raises
    ------
    TrajectoryError
        Times not strictly increasing or not finite, samples of the wrong shape or not finite, too few samples
        for the degree, or a noise that is not a non-negative finite number per output.
    """

    ends_at_rest = False

    def __init__(self, t, y, smoothness="auto", noise=None):
        times = check_times(t, "t")
        values = check_values(y, times.size, "y")
        k, self.auto_smoothness = check_smoothness(smoothness)
        degree = 2 * k + 1
        if times.size < degree + 1:
            raise TrajectoryError(
                f"{times.size} samples are too few for a spline of degree {degree} (smoothness {k}): give at "
                f"least {degree + 1} samples or a lower smoothness."
            )
        self.sample_times, self.samples = times, values
        self.noise_argument = _noise(noise, values.shape[1])
        self.fit = None
        noisy = self.noise_argument is not None and (isinstance(noise, str) or np.any(self.noise_argument > 0))
        if noisy:
            known = None if isinstance(self.noise_argument, str) else self.noise_argument
            self.fit = SmoothingFit(times, values, k, known)
            spline = self.fit.spline
        else:
            spline = make_interp_spline(times, values, k=degree)
        self.noise = None if self.fit is None else self.fit.noise
        self.spline = spline
        self.fit_residual = np.sqrt(np.mean((spline(times) - values) ** 2, axis=0))
        self._set_pieces(*_pieces(spline, times), k)

    @classmethod
    def from_csv(cls, path, outputs=None, smoothness="auto", noise=None) -> Samples:
        """Samples from a CSV file with a column ``t`` and one column per output.

        Parameters
        ----------
        path : str or Path
            The file (read with pandas).
        outputs : sequence of str, optional
            The output columns, in the problem's output order; default: every column but ``t``, in file order.
        smoothness, noise
            As for :class:`Samples`.

        Returns
        -------
        Samples

        Raises
        ------
        TrajectoryError
            The file cannot be read, has no column ``t``, lacks an output column, or its values are not numbers.
        """
        import pandas as pd

        path = Path(path)
        try:
            table = pd.read_csv(path)
        except (OSError, ValueError) as exc:
            raise TrajectoryError(f"Cannot read samples from {path}: {exc}") from exc
        table.columns = [str(c).strip() for c in table.columns]
        if "t" not in table.columns:
            raise TrajectoryError(f"{path} has no column 't' (its columns: {list(table.columns)}).")
        names = [c for c in table.columns if c != "t"] if outputs is None else [str(n) for n in outputs]
        missing = [n for n in names if n not in table.columns]
        if missing or not names:
            raise TrajectoryError(
                f"{path} lacks the output columns {missing or 'of any output'} (its columns: {list(table.columns)})."
            )
        try:
            t, y = table["t"].to_numpy(dtype=float), table[names].to_numpy(dtype=float)
        except ValueError as exc:
            raise TrajectoryError(f"{path}: the columns t, {', '.join(names)} must hold numbers ({exc}).") from exc
        samples = cls(t, y, smoothness, noise)
        samples.output_columns = names
        return samples

    output_columns: list | None = None

    def with_smoothness(self, smoothness: int) -> Samples:
        """The same samples fitted with another smoothness ``k`` (degree ``2k + 1``)."""
        copy = Samples(self.sample_times, self.samples, smoothness, self.noise_argument)
        copy.output_columns = self.output_columns
        return copy

    def noise_amplification(self, order: int) -> np.ndarray:
        """The largest standard deviation of the noise in ``y~^(order)`` over the samples, relative to the peak
        of ``|y~^(order)|``, per output (see the module docstring); zeros without ``noise``."""
        if self.fit is None:
            return np.zeros(self.n_outputs)
        times = self.sample_times
        grid = np.linspace(times[0], times[-1], 4 * times.size)
        gain = self.fit.noise_gain(grid, order)
        peak = np.max(np.abs(self.spline(grid, nu=order)), axis=0)
        return self.noise * gain / np.where(peak > 0, peak, np.inf)

    def check_derivative_order(self, order: int, name: str = "the problem") -> None:
        amplification = self.noise_amplification(order)
        worst = int(np.argmax(amplification))
        if amplification[worst] > NOISE_WARNING:
            warnings.warn(
                f"The samples' noise ({self.noise[worst]:.3g} in output {worst + 1}) is amplified to "
                f"{amplification[worst]:.3g} of the peak of y~^({order}), the derivative the inputs of {name} "
                f"depend on (a standard deviation; the largest error over a run is about three times it): the "
                f"inputs carry that noise. Give more accurate or denser samples, or a larger noise= (a smoother "
                f"fit).",
                ServoconWarning,
                stacklevel=5,
            )

    def __repr__(self) -> str:
        noise = self.noise_argument if isinstance(self.noise_argument, str) else self.noise
        noise = noise.tolist() if isinstance(noise, np.ndarray) else noise
        return (
            f"Samples({self.sample_times.size} samples of {self.n_outputs} outputs from {self.t_start:g} to "
            f"{self.t_end:g} s, smoothness={self.smoothness}, noise={noise})"
        )


def _noise(noise, m: int):
    """None for exact samples, "estimate", or the noise as a non-negative finite float per output."""
    if noise is None or (isinstance(noise, str) and noise == ESTIMATE):
        return noise
    if isinstance(noise, str):
        raise TrajectoryError(f"noise must be a number per output or 'estimate', got {noise!r}.")
    try:
        sigma = np.broadcast_to(np.asarray(noise, dtype=float), (m,)).copy()
    except ValueError as exc:
        raise TrajectoryError(f"noise must be one number or one per output ({m}), got {noise!r}.") from exc
    if not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
        raise TrajectoryError(f"noise must be non-negative finite numbers, got {noise!r}.")
    return sigma


def _pieces(spline: BSpline, times: np.ndarray):
    """The breakpoints of the spline within the samples and its Taylor coefficients on each interval."""
    breaks = np.unique(
        np.concatenate([[times[0]], spline.t[(spline.t > times[0]) & (spline.t < times[-1])], [times[-1]]])
    )
    return breaks, taylor_coefficients(spline, breaks)
