"""Measured or planned outputs given as samples in time (:class:`Samples`), fitted by a spline of the degree the
solve needs.

High-index inverse dynamics differentiates the outputs ``index - 1`` times (the crane's inputs depend on
``y~''''``), so noise in samples is amplified by the fit's derivative.  For a fit that is linear in the data
(fixed knots, least squares) the noise of ``y~^(r)`` at time ``t`` has the standard deviation
``sigma sqrt(d_r(t)^T (B^T B)^-1 d_r(t))`` with ``B`` the spline's design matrix at the sample times and ``d_r(t)``
the ``r``-th derivatives of the basis at ``t``: :meth:`Samples.noise_amplification` reports its largest value
relative to the peak of ``|y~^(r)|``, and a solve warns where it makes the inputs meaningless.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline, make_lsq_spline, make_splrep

from servocon.exceptions import ServoconWarning, TrajectoryError
from servocon.model.piecewise import (
    PiecewiseTrajectory,
    check_smoothness,
    check_times,
    check_values,
    taylor_coefficients,
)

# FITPACK chooses the knots of a smoothing spline up to degree 5; the fit of higher degree is the least-squares
# spline on those knots.
FITPACK_DEGREE = 5
# Above this relative noise in the highest derivative a solve uses, its inputs are dominated by the noise.
MEANINGLESS_NOISE = 0.1
# Compiled templates select each interval's coefficients by masks (one multiply-add per interval and
# coefficient): beyond this many intervals the template would be larger than the step it serves, and compiled
# loops take y~ from numpy instead.
MAX_TEMPLATE_INTERVALS = 64


class Samples(PiecewiseTrajectory):
    """Outputs sampled at times ``t``, fitted by a spline of odd degree ``2k + 1`` (``k = smoothness``).

    Without ``noise`` the samples are taken as exact and the spline interpolates them (scipy's
    ``make_interp_spline``).  With ``noise`` (the standard deviation of the measurement noise, one number or one
    per output) it is a smoothing spline: FITPACK (``make_splrep``) places the knots so that the mean squared
    residual is ``noise**2``, and the spline of degree ``2k + 1`` on those knots is the least-squares fit
    (``make_lsq_spline``).  :attr:`fit_residual` is the RMS residual of the fit; :meth:`noise_amplification`
    estimates how the noise grows in a derivative, and a solve warns (:class:`~servocon.ServoconWarning`) with
    that number where the noise in ``y~^(index - 1)`` exceeds 10 % of its peak.  The ends need not be at rest:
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
    noise : float or array_like, optional
        Standard deviation of the noise in the samples (per output, or one for all), in the outputs' units.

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
        self.noise = None if noise is None else _noise(noise, values.shape[1])
        if self.noise is None or not np.any(self.noise > 0):
            spline = make_interp_spline(times, values, k=degree)
        else:
            spline = make_lsq_spline(times, values, self._knots(times, values, degree), k=degree)
        self.spline = spline
        self.fit_residual = np.sqrt(np.mean((spline(times) - values) ** 2, axis=0))
        self._set_pieces(*_pieces(spline, times), k)

    def _knots(self, times, values, degree) -> np.ndarray:
        """FITPACK's knots of the smoothing fit of each output (residual ``N noise^2``), merged, with the ends
        repeated for ``degree``."""
        interior = set()
        for column, sigma in zip(values.T, self.noise, strict=True):
            if sigma > 0:
                fit = make_splrep(times, column, k=FITPACK_DEGREE, s=times.size * sigma**2)
                interior.update(fit.t[FITPACK_DEGREE + 1 : -FITPACK_DEGREE - 1].tolist())
        inner = np.array(sorted(interior))
        return np.concatenate([[times[0]] * (degree + 1), inner, [times[-1]] * (degree + 1)])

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
        copy = Samples(self.sample_times, self.samples, smoothness, self.noise)
        copy.output_columns = self.output_columns
        return copy

    def noise_amplification(self, order: int) -> np.ndarray:
        """The largest standard deviation of the noise in ``y~^(order)`` over the samples, relative to the peak
        of ``|y~^(order)|``, per output (see the module docstring); zeros without ``noise``."""
        if self.noise is None:
            return np.zeros(self.n_outputs)
        spline, times = self.spline, self.sample_times
        basis = BSpline.design_matrix(times, spline.t, spline.k).toarray()
        grid = np.linspace(times[0], times[-1], 4 * times.size)
        derivative = _basis_derivatives(spline, grid, order)
        # Rows of D (B^T B)^-1 D^T's diagonal, by least squares on B (no normal equations formed).
        pseudo = np.linalg.pinv(basis)
        gain = np.sqrt(np.sum((derivative @ pseudo) ** 2, axis=1)).max()
        peak = np.max(np.abs(spline(grid, nu=order)), axis=0)
        return self.noise * gain / np.where(peak > 0, peak, np.inf)

    def check_derivative_order(self, order: int, name: str = "the problem") -> None:
        amplification = self.noise_amplification(order)
        worst = int(np.argmax(amplification))
        if amplification[worst] > MEANINGLESS_NOISE:
            warnings.warn(
                f"The samples' noise ({self.noise[worst]:.3g} in output {worst + 1}) is amplified to "
                f"{amplification[worst]:.3g} of the peak of y~^({order}), the derivative the inputs of {name} "
                f"depend on: the inputs are dominated by noise. Give more accurate samples or a larger noise= "
                f"(a smoother fit), or filter the data before.",
                ServoconWarning,
                stacklevel=5,
            )

    def symbolic_template(self, order: int):
        if len(self.breaks) - 1 > MAX_TEMPLATE_INTERVALS:
            return None
        return super().symbolic_template(order)

    def symbolic(self, t, order: int, data=None):
        if len(self.breaks) - 1 > MAX_TEMPLATE_INTERVALS:
            return None
        return super().symbolic(t, order, data)

    def __repr__(self) -> str:
        noise = None if self.noise is None else self.noise.tolist()
        return (
            f"Samples({self.sample_times.size} samples of {self.n_outputs} outputs from {self.t_start:g} to "
            f"{self.t_end:g} s, smoothness={self.smoothness}, noise={noise})"
        )


def _noise(noise, m: int) -> np.ndarray:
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


def _basis_derivatives(spline: BSpline, grid: np.ndarray, order: int) -> np.ndarray:
    """The ``order``-th derivatives of the spline's basis functions at ``grid``, shape ``(len(grid), n_basis)``."""
    n = len(spline.t) - spline.k - 1
    identity = BSpline(spline.t, np.eye(n), spline.k)
    return identity(grid, nu=order)
