"""Prescribed output histories ``y~(t)`` and their exact derivatives.

High-index servo-constraint problems amplify rounding noise in ``y~`` and its
derivatives, so trajectories are evaluated in the numerically stable
Bernstein basis on normalised time ``s = (t - t0) / tau``, never as expanded
monomials, whose coefficients grow like ``C(2k, k)``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from functools import cache, cached_property
from math import comb, factorial

import numpy as np

from servocon.exceptions import TrajectoryError


class Trajectory(ABC):
    """A prescribed output history ``y~(t)`` of ``n_outputs`` components.

    Subclasses implement :meth:`derivatives`.  ``smoothness`` is the number of
    continuous derivatives (``None`` for infinitely smooth); servocon checks it
    against the flatness order of the problem.
    """

    n_outputs: int
    smoothness: int | None = None
    # True: each solve picks the smoothness its method needs on the problem (servocon.routes.smoothness), on a copy.
    auto_smoothness: bool = False
    t_start: float = 0.0
    t_end: float = 0.0

    @abstractmethod
    def derivatives(self, t, order: int) -> np.ndarray:
        """``y~`` and its derivatives up to ``order`` at times ``t``.

        Returns an array of shape ``(order + 1, len(t), n_outputs)``; entry
        ``[j, i]`` is the ``j``-th derivative at ``t[i]``.
        """

    def symbolic(self, t, order: int):
        """``[y~, y~', ..., y~^(order)]`` as CasADi expressions of the symbol ``t`` (columns of
        ``n_outputs``), for compiled code; None where the trajectory has no closed form (the default:
        servocon then evaluates :meth:`derivatives` in numpy)."""
        return None

    @property
    def structure(self) -> tuple:
        """What compiled code depends on: the kind, size and smoothness; the numbers are :meth:`data`."""
        return (type(self).__name__, self.n_outputs, self.smoothness)

    def rests_at(self, t: float, order: int) -> bool:
        """``y~`` is constant at ``t`` up to the ``order``-th derivative (as before a rest-to-rest maneuver)."""
        d = self.derivatives(np.array([float(t)]), max(int(order), 1))
        return bool(np.all(d[1:] == 0.0))

    @property
    def kinks(self) -> tuple[float, ...]:
        """The times where ``y~^(smoothness + 1)`` jumps (and with it the inputs' highest continuous derivative):
        a fixed-step method loses its order there, and verification takes no difference stencil across them.
        The start and the end of the motion by default (a rest-to-rest maneuver's kinks)."""
        return (self.t_start, self.t_end)

    def bind(self, output_names, parameters) -> Trajectory:
        """This trajectory for a problem with these output names and parameter values (``{name: value}``):
        itself by default; an :class:`~servocon.model.expression.Expression` places outputs given by name and
        takes the parameters it names.  Called by the problem it is given to, and again for new parameter
        values.  Raises TrajectoryError where the problem has no such output or parameter."""
        return self

    def check_derivative_order(self, order: int, name: str = "the problem") -> None:
        """Warn where ``y~^(order)``, the highest derivative a solve of problem ``name`` uses, is not meaningful
        (:class:`~servocon.model.samples.Samples` with noise); nothing by default."""
        return None

    @property
    def run_end(self) -> float:
        """The default end of a solve: half the motion's duration after its end, long enough to show what the
        internal dynamics does after a rest."""
        return self.t_end + 0.5 * (self.t_end - self.t_start)

    def data(self) -> np.ndarray:
        """The numbers that :meth:`symbolic_template` takes (none by default)."""
        return np.zeros(0)

    def symbolic_template(self, order: int):
        """``(t, data) -> [y~; y~'; ...; y~^(order)]`` as a CasADi function of the time and of :meth:`data`,
        the same for every trajectory of this :attr:`structure`, or None without a closed form."""
        return None

    def symbolic_function(self, order: int):
        """``t -> [y~; y~'; ...; y~^(order)]`` (stacked) as a CasADi function, built once per order, or
        None where :meth:`symbolic` has no closed form.  Calling it on a symbol gives the expressions of
        :meth:`symbolic` without building them again in Python."""
        import casadi as ca

        cache = self._symbolic_functions
        if order not in cache:
            t = ca.SX.sym("t")
            values = self.symbolic(t, order)
            cache[order] = None if values is None else ca.Function("y_ref", [t], [ca.vertcat(*values)])
        return cache[order]

    @cached_property
    def _symbolic_functions(self) -> dict:
        """:meth:`symbolic_function` by order."""
        return {}

    @cached_property
    def passed_checks(self) -> dict:
        """Checks of this maneuver that passed, by the key their checker gives them (a trajectory never changes:
        a check that passed on it passes again, e.g. :func:`servocon.model.conditions.check_prescribed_conditions`
        for one model's conditions and outputs)."""
        return {}

    def __call__(self, t) -> np.ndarray:
        """``y~(t)``: shape ``(len(t), n_outputs)``, or ``(n_outputs,)`` for a scalar ``t``."""
        scalar = np.ndim(t) == 0
        values = self.derivatives(np.atleast_1d(t), 0)[0]
        return values[0] if scalar else values


def _powers(s: np.ndarray, N: int) -> np.ndarray:
    """``[s^i; (1 - s)^i]`` for ``i = 0..N``, shape ``(2, N + 1, len(s))``, by repeated products
    (``np.cumprod`` along this axis was 3x slower)."""
    powers = np.ones((2, N + 1, s.size))
    base = np.stack([s, 1.0 - s])
    for i in range(N):
        np.multiply(powers[:, i], base, out=powers[:, i + 1])
    return powers


@cache
def _profile_weights(smoothness: int) -> list[np.ndarray]:
    """:attr:`RestToRest.profile_weights`, once per smoothness (many maneuvers share them)."""
    N = 2 * smoothness + 1
    b = (np.arange(N + 1) > smoothness).astype(float)
    weights = []
    for j in range(N + 1):
        d = N - j
        binomials = np.array([comb(d, i) for i in range(d + 1)], dtype=float)
        weight = np.diff(b, n=j) * binomials * (factorial(N) // factorial(d))
        weight.setflags(write=False)  # shared by every trajectory of this smoothness
        weights.append(weight)
    return weights


def _product(factors):
    """The product of CasADi expressions by repeated multiplication (no ``pow`` in compiled code)."""
    result = factors[0]
    for factor in factors[1:]:
        result = result * factor
    return result


def _support(weights: np.ndarray) -> tuple[int, int]:
    nonzero = np.flatnonzero(weights)
    return int(nonzero[0]), int(nonzero[-1])


def _profile(weights: np.ndarray, powers: np.ndarray) -> np.ndarray:
    """``sum_i w_i s^i (1 - s)^(d - i)`` (``d = len(w) - 1``) as ``s^lo (1 - s)^(d - hi)`` times the sum
    over the nonzero weights ``lo..hi`` of the rest: the common factor carries no rounding into the
    cancellation (S'' = 72 s^3 (1 - s)^3 (35 (1 - s) - 35 s) at k = 4, zero at s = 1/2), which is then
    ~10x smaller than with the full terms."""
    lo, hi = _support(weights)
    d, width = len(weights) - 1, hi - lo
    inner = weights[lo : hi + 1] @ (powers[0, : width + 1] * powers[1, width::-1])
    return powers[0, lo] * powers[1, d - hi] * inner


class RestToRest(Trajectory):
    """Rest-to-rest motion from ``start`` to ``end`` in ``duration`` seconds.

    ``y~(t) = start + (end - start) S(s)``, ``s = (t - t0) / duration``, with
    the polynomial ``S`` of degree ``2k + 1`` whose first ``k`` derivatives
    vanish at ``s = 0`` and ``s = 1`` (``k = smoothness``).  ``k = 4`` is the
    9th-order polynomial of eq. (26):
    ``S = 126 s^5 - 420 s^6 + 540 s^7 - 315 s^8 + 70 s^9``.
    In Bernstein form ``S(s) = sum_{j > k} C(2k+1, j) s^j (1 - s)^(2k+1-j)``:
    every term is positive, so ``S`` is evaluated without cancellation.
    Before ``t0`` the output rests at ``start``, after ``t0 + duration`` at
    ``end``; the trajectory has ``k`` continuous derivatives.

    ``smoothness="auto"`` (the default) lets each solve choose the smallest
    ``k`` with which its method keeps its order on the problem (see
    :mod:`servocon.routes.smoothness`; at least ``index - 1``, so that the inputs
    are continuous), on a copy made by :meth:`with_smoothness`: the
    trajectory itself is never changed and evaluates as ``k = 4``.
    """

    def __init__(self, start, end, duration: float, t0: float = 0.0, smoothness: int | str = "auto"):
        start = np.atleast_1d(np.asarray(start, dtype=float))
        end = np.atleast_1d(np.asarray(end, dtype=float))
        if start.shape != end.shape or start.ndim != 1:
            raise TrajectoryError(
                f"start and end must be vectors of equal length, got shapes {start.shape} and {end.shape}."
            )
        if not np.all(np.isfinite(start)) or not np.all(np.isfinite(end)):
            raise TrajectoryError("start and end must be finite numbers.")
        if not (np.isfinite(duration) and duration > 0):
            raise TrajectoryError(f"duration must be a positive number of seconds, got {duration!r}.")
        self.auto_smoothness = smoothness == "auto"
        if self.auto_smoothness:
            smoothness = 4
        if isinstance(smoothness, str) or int(smoothness) != smoothness or smoothness < 1:
            raise TrajectoryError(f"smoothness must be a positive integer or 'auto', got {smoothness!r}.")
        self.start = start
        self.end = end
        self.duration = float(duration)
        self.t_start = float(t0)
        self.t_end = float(t0) + self.duration
        self.smoothness = int(smoothness)
        self.n_outputs = start.size

    def with_smoothness(self, smoothness: int) -> RestToRest:
        """The same maneuver with another smoothness."""
        return RestToRest(self.start, self.end, self.duration, self.t_start, smoothness)

    @property
    def profile_weights(self) -> list[np.ndarray]:
        """``w[j]``: the weights of ``S^(j)(s) = sum_i w[j][i] s^i (1 - s)^(d - i)``, ``d = 2k + 1 - j``.

        ``w[j][i] = (2k+1)! / d! C(d, i) (Delta^j b)_i`` with the exact integer forward differences of the
        Bernstein coefficients ``b`` of ``S`` (``b_i = 1`` for ``i > k``, else 0).
        """
        return _profile_weights(self.smoothness)

    def derivatives(self, t, order: int) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if int(order) != order or order < 0:
            raise TrajectoryError(f"order must be a non-negative integer, got {order!r}.")
        out = np.empty((order + 1, t.size, self.n_outputs))
        # The Bernstein sums directly, with the powers of s and 1 - s by repeated products: scipy's BPoly
        # costs as much per time point as a compiled step (its piecewise machinery).
        # s is clamped to [0, 1]: the first k derivatives of S vanish at both ends, so the rests need no
        # masks below order k + 1.  The value itself is evaluated from the nearer end: S is symmetric,
        # S(s) = 1 - S(1 - s), and y = end - (end - start) S(1 - s) is a sum of small positive terms,
        # rounding-level accurate and monotone up to y = end.  The derivatives are not mirrored: the two
        # halves would round differently and leave a jump of ~1e-15 at s = 1/2, where y~'' crosses zero,
        # which stalled IDAS at rtol 1e-12.
        N = 2 * self.smoothness + 1
        s = np.clip((t - self.t_start) / self.duration, 0.0, 1.0)
        mirrored = s > 0.5
        change = self.end - self.start
        profile = _profile(self.profile_weights[0], _powers(np.minimum(s, 1.0 - s), N))
        out[0] = np.where(mirrored, -profile, profile)[:, None] * change
        out[0] += np.where(mirrored[:, None], self.end, self.start)
        if order == 0:
            return out
        powers = _powers(s, N)
        rest = (t <= self.t_start) | (t >= self.t_end)
        for j in range(1, order + 1):
            if j > N:
                out[j] = 0.0
                continue
            profile = _profile(self.profile_weights[j], powers)
            if j > self.smoothness:  # S^(j) does not vanish at the ends: zero at rest
                profile[rest] = 0.0
            np.multiply((profile / self.duration**j)[:, None], change, out=out[j])
        return out

    @property
    def structure(self) -> tuple:
        return ("RestToRest", self.n_outputs, self.smoothness)

    def rests_at(self, t: float, order: int) -> bool:
        # Before and after the maneuver every derivative is zero by construction (see derivatives).
        return bool(t <= self.t_start or t >= self.t_end) or super().rests_at(t, order)

    def data(self) -> np.ndarray:
        """``[start, end, t0, duration]``: what a compiled block takes of this maneuver."""
        return np.concatenate([self.start, self.end, [self.t_start, self.duration]])

    def symbolic_template(self, order: int):
        import casadi as ca

        cache = self._symbolic_templates
        if order not in cache:
            t, data = ca.SX.sym("t"), ca.SX.sym("trajectory", 2 * self.n_outputs + 2)
            cache[order] = ca.Function("y_ref", [t, data], [ca.vertcat(*self.symbolic(t, order, data))])
        return cache[order]

    @cached_property
    def _symbolic_templates(self) -> dict:
        """:meth:`symbolic_template` by order."""
        return {}

    def symbolic(self, t, order: int, data=None):
        """The sums of :meth:`derivatives` (the same clamping, mirroring of the value and rest masks) at
        the CasADi symbol ``t``; powers by repeated products, never ``pow``.  ``data``: :meth:`data` as a
        CasADi symbol (default: this maneuver's numbers)."""
        import casadi as ca

        m, N = self.n_outputs, 2 * self.smoothness + 1
        if data is None:
            start, end, t0, duration = ca.DM(self.start), ca.DM(self.end), self.t_start, self.duration
        else:
            start, end, t0, duration = data[:m], data[m : 2 * m], data[2 * m], data[2 * m + 1]
        s = ca.fmin(ca.fmax((t - t0) / duration, 0.0), 1.0)
        mirrored = s > 0.5
        change = end - start
        inside = ca.logic_and(t > t0, t < t0 + duration)

        def profile(j, x):  # as _profile
            weights = self.profile_weights[j]
            lo, hi = _support(weights)
            s_powers, r_powers = [1.0], [1.0]
            for _ in range(N - j):
                s_powers.append(s_powers[-1] * x)
                r_powers.append(r_powers[-1] * (1.0 - x))
            width = hi - lo
            inner = sum(weights[lo + i] * s_powers[i] * r_powers[width - i] for i in range(width + 1))
            return s_powers[lo] * r_powers[N - j - hi] * inner

        near = profile(0, ca.fmin(s, 1.0 - s))
        values = [ca.if_else(mirrored, end - change * near, start + change * near)]
        for j in range(1, order + 1):
            if j > N:
                values.append(ca.DM.zeros(m))
                continue
            value = profile(j, s) / (duration**j if data is None else _product([duration] * j))
            if j > self.smoothness:
                value = ca.if_else(inside, value, 0.0)
            values.append(change * value)
        return values

    def __repr__(self) -> str:
        return (
            f"RestToRest(start={self.start.tolist()}, end={self.end.tolist()}, duration={self.duration}, "
            f"t0={self.t_start}, smoothness={self.smoothness})"
        )


def trajectory_expression(trajectory, t, order: int) -> list:
    """``y~, y~', ..., y~^(order)`` at the symbolic time ``t`` (:meth:`Trajectory.symbolic`)."""
    function = trajectory.symbolic_function(order)
    if function is None:
        raise TrajectoryError(
            f"{type(trajectory).__name__} has no closed form for compiled code; C export and the CVODES route "
            f"support rest-to-rest trajectories (servocon.RestToRest)."
        )
    stacked, m = function(t), trajectory.n_outputs
    return [stacked[j * m : (j + 1) * m] for j in range(order + 1)]
