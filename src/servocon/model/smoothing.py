"""The penalised smoothing spline that :class:`~servocon.model.samples.Samples` fits to noisy samples.

Among all functions, ``sum_i (y_i - f(t_i))**2 + lam * integral (f^(k+1))**2`` is minimised by a spline of degree
``2k + 1``: the smoothing counterpart of the minimum-derivative spline of :class:`~servocon.Waypoints`.  Its
natural end conditions make ``f^(k+1) ... f^(2k)`` vanish at the ends of the samples and leave the derivatives up
to ``k`` free.  A route that needs ``y~^(r)`` uses ``k >= r``, so the fit does not force ``y~^(r)`` to zero at the
ends.  A cubic smoothing spline (``k = 1``) does: its second derivative is zero at the ends and its fourth is zero
everywhere.  Here the penalty is taken on B-splines with uniform knots (a P-spline with the exact derivative
penalty).  Once the knots resolve the signal, the penalty and not the knot count sets the smoothness.

The weight ``lam`` of each output is chosen from the data: by Mallows' ``C_p`` (the unbiased estimate of the
fit's mean squared error) when the noise is known, and by generalised cross-validation when it is not.  The fit
is linear in the data, ``c = S y``, so the noise of any derivative of the fit follows exactly from ``S``.  The
algebra is one QR factorisation of the stacked basis and penalty and one SVD (Demmler-Reinsch), after which every
``lam`` costs a matrix-vector product.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BSpline
from scipy.linalg import solve_triangular
from scipy.optimize import minimize_scalar

# A knot every this many samples (bounded below and above, see INTERVALS_MIN and INTERVALS_MAX).  Ruppert (2002)
# shows that a penalised spline's fit stops depending on the knots once there are a few dozen of them.
SAMPLES_PER_INTERVAL = 10
INTERVALS_MIN = 40
# The dense QR grows like N * n**2: beyond this many intervals a fit of a long record would take seconds.
INTERVALS_MAX = 500
# log10 of lam relative to the basis' own scale: the coarse grid spans interpolation to a polynomial fit, and the
# best grid point is refined by a bounded scalar search of this half-width.
LOG_LAM_GRID = np.linspace(-14.0, 14.0, 57)
LOG_LAM_REFINE = 0.5


class SmoothingFit:
    """A penalised spline of degree ``2k + 1`` per output, its weights chosen by ``C_p`` or GCV.

    Attributes
    ----------
    spline : BSpline
        The fit, all outputs on one knot vector.
    smoother : list of ndarray, shape (n_basis, N)
        Per output, the matrix mapping the samples to the spline's coefficients.
    noise : ndarray
        Per output, the given standard deviation or (where it was not given) its estimate
        ``sqrt(rss / (N - trace H))``.
    log_weight, dof : ndarray
        Per output, ``log10`` of the chosen relative weight and the fit's effective degrees of freedom
        ``trace H``.
    """

    def __init__(self, times: np.ndarray, values: np.ndarray, k: int, noise: np.ndarray | None):
        degree, order = 2 * k + 1, k + 1
        intervals = int(np.clip(times.size // SAMPLES_PER_INTERVAL, INTERVALS_MIN, INTERVALS_MAX))
        breaks = np.linspace(times[0], times[-1], min(intervals, times.size - 1) + 1)
        knots = np.concatenate([[times[0]] * degree, breaks, [times[-1]] * degree])
        basis = BSpline.design_matrix(times, knots, degree).toarray()
        penalty = _penalty_rows(knots, breaks, degree, order)
        # Relative weights: lam = 1 weighs the penalty as much as the data (their Frobenius norms).
        penalty *= np.linalg.norm(basis) / np.linalg.norm(penalty)
        # [B; R] = Q R0 and Q_top = U diag(s) W^T: B^T B + lam R^T R = R0^T W diag(s^2 + lam (1 - s^2)) W^T R0.
        q, r0 = np.linalg.qr(np.vstack([basis, penalty]))
        u, s, wt = np.linalg.svd(q[: times.size], full_matrices=False)
        self._parts = (u, s, wt, r0)
        projected = u.T @ values
        coefficients, smoothers, sigmas, weights, dofs = [], [], [], [], []
        for j in range(values.shape[1]):
            known = None if noise is None else float(noise[j])
            log_lam = _best_weight(values[:, j], projected[:, j], s, u, known)
            gain = s / (s**2 + 10.0**log_lam * (1.0 - s**2))
            smoother = solve_triangular(r0, wt.T @ (gain[:, None] * u.T))
            coefficients.append(smoother @ values[:, j])
            dof = float(np.sum(s * gain))
            rss = float(np.sum((values[:, j] - basis @ coefficients[-1]) ** 2))
            sigmas.append(known if known is not None else np.sqrt(rss / max(times.size - dof, 1.0)))
            smoothers.append(smoother)
            weights.append(log_lam)
            dofs.append(dof)
        self.spline = BSpline(knots, np.column_stack(coefficients), degree)
        self.smoother, self.noise = smoothers, np.array(sigmas)
        self.log_weight, self.dof = np.array(weights), np.array(dofs)

    def noise_gain(self, grid: np.ndarray, order: int) -> np.ndarray:
        """Per output, the largest over ``grid`` of ``||d_order(t)^T S||``: the standard deviation of the noise in
        the fit's ``order``-th derivative per unit noise in the samples."""
        spline = self.spline
        n = len(spline.t) - spline.k - 1
        derivative = BSpline(spline.t, np.eye(n), spline.k)(grid, nu=order)
        return np.array([np.sqrt(np.sum((derivative @ s) ** 2, axis=1)).max() for s in self.smoother])


def _penalty_rows(knots, breaks, degree: int, order: int) -> np.ndarray:
    """``R`` with ``R^T R = integral B^(order) B^(order)^T dt`` exactly: Gauss-Legendre with enough points for the
    product of two polynomials of degree ``degree - order`` on each interval."""
    nodes, weights = np.polynomial.legendre.leggauss(degree - order + 1)
    a, b = breaks[:-1, None], breaks[1:, None]
    points = (a + (b - a) * (nodes + 1) / 2).ravel()
    scale = np.sqrt(((b - a) * weights / 2).ravel())
    n = len(knots) - degree - 1
    return scale[:, None] * BSpline(knots, np.eye(n), degree)(points, nu=order)


def _best_weight(values, projected, s, u, noise: float | None) -> float:
    """log10 of the relative weight that minimises ``C_p`` (known noise) or GCV (unknown noise)."""
    n = values.size
    outside = float(values @ values - projected @ projected)  # the part of y no spline on these knots reaches

    def criterion(log_lam: float) -> float:
        shrink = s**2 / (s**2 + 10.0**log_lam * (1.0 - s**2))
        rss = outside + float(np.sum(((1.0 - shrink) * projected) ** 2))
        dof = float(np.sum(shrink))
        if noise is not None:
            return rss + 2.0 * noise**2 * dof
        return n * rss / max(n - dof, 1e-12) ** 2

    values_on_grid = [criterion(x) for x in LOG_LAM_GRID]
    start = float(LOG_LAM_GRID[int(np.argmin(values_on_grid))])
    found = minimize_scalar(criterion, bounds=(start - LOG_LAM_REFINE, start + LOG_LAM_REFINE), method="bounded")
    return float(found.x) if found.fun <= min(values_on_grid) else start
