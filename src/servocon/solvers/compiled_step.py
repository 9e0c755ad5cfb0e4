"""One step of the compiled BDF loop: the scaled step equations and simplified Newton with early exit.

The step equations ``F(x, (alpha_0 x + sum_j alpha_j x_{n+1-j}) / dt, w, parameters) = 0`` are solved in the
scaled unknowns ``xi = x / column_scale`` with the rows scaled by ``row_scale``; parameters and scales are
inputs of the step (see :class:`StepEquations`).  Newton is *simplified*: the inverse of the step Jacobian is
carried from step to step and reused while it converges within ``STALE_ITERATIONS`` iterations; when it does
not, the Jacobian is evaluated at the predictor, factorized (by :class:`~servocon.solvers.static_lu.StaticLU`
where it pays, with CasADi's sparse QR as the fallback) and Newton goes on with it.  Every branch is a
short-circuit ``if_else``, so a converged step costs only its residual evaluations and matrix-vector products.

A step has converged when the componentwise backward error of its residual (Oettli & Prager: ``|G_i| / (|J|
s)_i`` with ``s`` the magnitudes of the unknowns) is at the Python loop's threshold, or the last increment is
below its relative tolerance (:mod:`servocon.solvers.newton`); each step returns the backward error at its
solution, so a failure is reported with its time, as in the Python loop.  How the steps are chained into
compiled blocks is :mod:`servocon.solvers.compiled`.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from servocon.solvers.bdf import bdf_coefficients
from servocon.solvers.newton import NEWTON_BACKWARD_ERROR, NEWTON_RTOL, SCALE_FLOOR
from servocon.solvers.static_lu import StaticLU
from servocon.solvers.system import ImplicitSystem

# The predictor extrapolates the last PREDICTOR_POINTS states (quadratic:
# O(dt^3) accurate), so one or two Newton iterations reach rounding level.
PREDICTOR_POINTS = 3
# Simplified-Newton iterations with the carried inverse before the Jacobian is
# refreshed, and iterations with a fresh one before the step is declared failed.
STALE_ITERATIONS = 3
FRESH_ITERATIONS = 4
# Increment test of the iterations with a reused inverse: they converge linearly (rate theta ~ 0.01-0.1),
# so the error left after an increment d is ~theta |d|, not ~|d|^2 as with the exact Jacobian; at the
# exact-Newton test's 1e-10 that left 1e-11 errors, the size of BDF6's at dt = 2.5 ms.
STALE_RTOL = 1e-2 * NEWTON_RTOL
# After the carried inverse failed, this many steps refresh it at the predictor
# directly (not wasting STALE_ITERATIONS residual evaluations each), then reuse
# is tried again; where the static LU makes fresh steps cheap, each further failure
# in a row doubles the wait, up to FRESH_AFTER_FAILURE_MAX steps (the crane, whose
# reuse always fails, then tries it every 256 steps), and a success resets it.
FRESH_AFTER_FAILURE = 8
FRESH_AFTER_FAILURE_MAX = 256


def history_depth(order: int) -> int:
    """States carried from step to step: the ``order`` of BDF-k, at least the predictor's points."""
    return max(order, PREDICTOR_POINTS)


def _extrapolation(points: int) -> list[float]:
    """Weights of ``x_n, x_{n-1}, ...`` in the polynomial through ``points`` equidistant states, at ``t_{n+1}``."""
    weights = []
    for j in range(points):
        w = 1.0
        for i in range(points):
            if i != j:
                w *= (1 + i) / (i - j)
        weights.append(w)
    return weights


@dataclass(frozen=True)
class StepEquations:
    """Scaled step residual ``G(xi, p)`` of BDF-``order`` and its Jacobian, ``p = (H, w, inv_dt, data)``.

    ``data = (parameters, row scales, column scales)`` are inputs, not constants: one compiled loop serves
    every parameter set and every start (``x = column_scale * xi``, rows multiplied by ``row_scale``).
    """

    G: ca.Function
    J: ca.Function
    n: int
    n_exogenous: int
    n_model_parameters: int
    depth: int

    @classmethod
    def build(cls, residual, n: int, n_exogenous: int, n_model_parameters: int, order: int, depth: int):
        """``residual(x, xdot, w, parameters)`` gives ``F`` on SX (the formulation's template)."""
        # In SX, so that the Jacobian is one sparse expression (~2x the residual's operations at n = 20),
        # not reverse-mode sweeps through a called function (a 114,000-line C function at n = 20).
        alpha = bdf_coefficients(order)
        H = ca.SX.sym("H", n * depth)
        w = ca.SX.sym("w", n_exogenous)
        inv_dt = ca.SX.sym("inv_dt")
        data = ca.SX.sym("data", n_model_parameters + 2 * n)
        parameters, rows, columns = cls._split(data, n_model_parameters, n)
        xi = ca.SX.sym("xi", n)
        x = columns * xi
        history = [H[j * n : (j + 1) * n] for j in range(order)]
        xdot = inv_dt * (alpha[0] * x + sum(a * h for a, h in zip(alpha[1:], history, strict=True)))
        G = rows * residual(x, xdot, w, parameters)
        p = ca.vertcat(H, w, inv_dt, data)
        return cls(
            G=ca.Function("G", [xi, p], [G]),
            J=ca.Function("J", [xi, p], [ca.jacobian(G, xi)]),
            n=n,
            n_exogenous=n_exogenous,
            n_model_parameters=n_model_parameters,
            depth=depth,
        )

    @staticmethod
    def _split(data, n_model_parameters: int, n: int):
        k = n_model_parameters
        return data[:k], data[k : k + n], data[k + n : k + 2 * n]

    @property
    def n_data(self) -> int:
        return self.n_model_parameters + 2 * self.n

    def column_scale(self, data):
        return self._split(data, self.n_model_parameters, self.n)[2]

    def step_parameters(self, H, w, inv_dt, data):
        return ca.vertcat(H, w, inv_dt, data)

    def predictor(self, H, data):
        """The scaled predictor: the polynomial through the last ``PREDICTOR_POINTS`` states of ``H``."""
        n = self.n
        weights = _extrapolation(PREDICTOR_POINTS)
        return sum(c * H[j * n : (j + 1) * n] for j, c in enumerate(weights)) / self.column_scale(data)


def _max_norm(v):
    """The max-norm, and inf where ``v`` holds a NaN or inf: CasADi's ``norm_inf`` is a chain of ``fmax``,
    which skips NaN, so a NaN iterate would pass the convergence tests (``norm_1`` propagates it)."""
    return ca.if_else(ca.norm_1(v) < np.inf, ca.norm_inf(v), np.inf)


def _backward_error(g, denominators):
    return _max_norm(g / denominators)


def _denominators(J_abs, s):
    """``(|J| s)_i``, the size of the terms of each step equation (floored: never zero)."""
    return ca.fmax(ca.mtimes(J_abs, s), np.finfo(float).tiny)


def _magnitudes(xi):
    """Magnitudes of the scaled unknowns for the backward error (as :func:`state_scale`)."""
    return ca.fabs(xi) + SCALE_FLOOR * ca.fmax(ca.norm_inf(xi), 1.0)


class _Newton:
    """Newton iterations on the step equations with early exit.

    Each level is a short-circuit ``if_else``, so a converged step runs no further iteration.  A chain
    maps ``(xi, g, e, s, denominators, p, matrix) -> (xi, backward error, flag)``: ``g = G(xi)``, ``e``
    its backward error (only passed on; inf at the start), ``s`` the magnitudes of the unknowns,
    ``denominators = |J| s``; ``flag`` is 0 when it converged, else that of ``on_failure``.
    """

    def __init__(self, eq: StepEquations):
        self.eq = eq
        n = eq.n
        self.xi, self.g, self.s = ca.MX.sym("xi", n), ca.MX.sym("g", n), ca.MX.sym("s", n)
        self.e = ca.MX.sym("e")
        self.denominators = ca.MX.sym("denominators", n)
        self.p = ca.MX.sym("p", eq.G.size1_in(1))

    def _inputs(self, matrix: ca.MX) -> list[ca.MX]:
        return [self.xi, self.g, self.e, self.s, self.denominators, self.p, matrix]

    def give_up(self, name: str, matrix: ca.MX) -> ca.Function:
        """The end of a chain that did not converge: its iterate, backward error and flag 1."""
        return ca.Function(f"{name}_failed", self._inputs(matrix), [self.xi, self.e, ca.MX(1)])

    def chain(
        self, name: str, iterations: int, matrix: ca.MX, correction, on_failure: ca.Function, rtol: float
    ) -> ca.Function:
        """``correction(xi, g, matrix, p)`` is the Newton increment (``-J^-1 g``); ``rtol`` that of the
        increment test."""
        xi, g, s, den, p = self.xi, self.g, self.s, self.denominators, self.p
        inputs = self._inputs(matrix)
        done = ca.Function(f"{name}_done", inputs, [xi, self.e, ca.MX(0)])
        level = on_failure
        for k in range(iterations, 0, -1):
            d = correction(xi, g, matrix, p)
            xi_new = xi + d
            g_new = self.eq.G(xi_new, p)
            error = _backward_error(g_new, den)  # inf for a NaN or inf iterate: it never passes
            small = ca.logic_or(error <= NEWTON_BACKWARD_ERROR, ca.norm_inf(d / s) <= rtol)
            converged = ca.logic_and(error < np.inf, small)
            branch = ca.Function.if_else(f"{name}_test{k}", done, level)
            level = ca.Function(f"{name}{k}", inputs, branch(converged, xi_new, g_new, error, s, den, p, matrix))
        return level

    def fresh(self, name: str, iterations: int, exact: bool = False, lu: StaticLU | None = None) -> ca.Function:
        """``(xi, s, p) -> (xi, backward error)``: Newton with the Jacobian evaluated at ``xi`` (and, if
        ``exact``, again at every iterate).  With ``lu``, the Jacobian is factorized once by it and the
        iterations reuse the factors; if they fail, the step is redone from ``xi`` with the sparse QR.
        Otherwise each iteration is one sparse QR solve: for the one or two iterations it takes, cheaper
        than an inverse."""
        xi, s, p = self.xi, self.s, self.p
        J_value = self.eq.J(xi, p)
        if lu is not None:
            matrix = ca.MX.sym("LU", lu.size)
            value = lu.factor(J_value)

            def correction(xi, g, F, p):
                return -lu.solve(F, g)
        else:
            matrix, value = ca.MX.sym("J", self.eq.J.sparsity_out(0)), J_value
            if exact:

                def correction(xi, g, J, p):
                    return -ca.solve(self.eq.J(xi, p), g)
            else:

                def correction(xi, g, J, p):
                    return -ca.solve(J, g)

        # Without ``exact`` the iterations keep the Jacobian of their start: they converge linearly, so
        # they stop at the increment test of the reused inverse (see STALE_RTOL).
        rtol = NEWTON_RTOL if exact else STALE_RTOL
        chain = self.chain(name, iterations, matrix, correction, self.give_up(name, matrix), rtol)
        den = _denominators(ca.fabs(J_value), s)
        xi_new, error, failed = chain(xi, self.eq.G(xi, p), np.inf, s, den, p, value)
        if lu is not None:
            xi_c, error_c = ca.MX.sym("xi", self.eq.n), ca.MX.sym("error")
            inputs = [xi_c, error_c, xi, s, p]
            keep = ca.Function(f"{name}_kept", inputs, [xi_c, error_c])
            redo = ca.Function(f"{name}_by_qr", inputs, self.fresh(f"{name}_qr", iterations)(xi, s, p))
            xi_new, error = ca.Function.if_else(f"{name}_or_qr", redo, keep)(failed, xi_new, error, xi, s, p)
        return ca.Function(name, [xi, s, p], [xi_new, error])


def step_function(eq: StepEquations, lu: StaticLU | None = None) -> ca.Function:
    """``(H, fresh, J_inv, J_abs, w, inv_dt, data) -> (H, fresh, x, backward error, Jacobian evaluations)``.

    ``H`` stacks ``x_n, x_{n-1}, ...`` (:func:`history_depth` states).  ``J_inv`` and ``J_abs`` are the
    inverse and the absolute value of a recent scaled step Jacobian; they are read only (they are
    replaced between chunks, see :func:`_chunk`), so no step copies ``n^2`` numbers.  ``fresh`` is
    ``(countdown, wait)``: ``countdown > 0`` makes the step evaluate the Jacobian at its predictor
    instead of trying ``J_inv`` first, and counts down; a step whose ``J_inv`` iterations fail sets it
    to the doubled ``wait`` (see ``FRESH_AFTER_FAILURE``).
    """
    n, depth = eq.n, eq.depth
    newton = _Newton(eq)
    refresh = newton.fresh("refresh", FRESH_ITERATIONS, lu=lu)

    # Simplified Newton with the given inverse; if it fails, fresh Newton from the predictor (not from
    # where the failed iterations went).
    xi, s, p = newton.xi, newton.s, newton.p
    J_inv, J_abs = ca.MX.sym("J_inv", n, n), ca.MX.sym("J_abs", n, n)
    reuse_failed = newton.give_up("reuse", J_inv)
    chain = newton.chain(
        "reuse", STALE_ITERATIONS, J_inv, lambda xi, g, J, p: -ca.mtimes(J, g), reuse_failed, STALE_RTOL
    )
    inputs = [xi, s, p, J_inv, J_abs]
    at_predictor = ca.Function("at_predictor", inputs, [*refresh(xi, s, p), ca.MX(1)])
    xi_r, error_r, failed = chain(xi, eq.G(xi, p), np.inf, s, _denominators(J_abs, s), p, J_inv)
    xi_c, error_c = ca.MX.sym("xi", n), ca.MX.sym("error")
    converged = ca.Function("reuse_converged", [xi_c, error_c, *inputs], [xi_c, error_c, ca.MX(0)])
    retry = ca.Function("reuse_retry", [xi_c, error_c, *inputs], at_predictor(*inputs))
    reuse = ca.Function(
        "reuse", inputs, ca.Function.if_else("reuse_or_retry", retry, converged)(failed, xi_r, error_r, *inputs)
    )
    solve_step = ca.Function.if_else("solve_step", at_predictor, reuse)

    H = ca.MX.sym("H", n * depth)
    w = ca.MX.sym("w", eq.n_exogenous)
    inv_dt = ca.MX.sym("inv_dt")
    data = ca.MX.sym("data", eq.n_data)
    fresh = ca.MX.sym("fresh", 2)
    countdown, wait = fresh[0], fresh[1]
    D = eq.column_scale(data)
    guess = eq.predictor(H, data)
    p = eq.step_parameters(H, w, inv_dt, data)
    xi_new, error, jacobians = solve_step(countdown > 0, guess, _magnitudes(guess), p, J_inv, J_abs)
    # Counting down: one step less.  Reuse tried: failed -> wait twice as long, succeeded -> reset.  Only
    # where fresh steps are cheap (the unrolled LU): with the sparse QR (serial-arm n = 20) the longer
    # waits doubled the fresh Jacobians (2.6 -> 4.9 % of the steps) and cost 8 % of the time.
    longer = ca.fmin(2 * wait, FRESH_AFTER_FAILURE_MAX if lu is not None else FRESH_AFTER_FAILURE)
    wait_next = ca.if_else(countdown > 0, wait, ca.if_else(jacobians > 0, longer, FRESH_AFTER_FAILURE))
    countdown_next = ca.if_else(countdown > 0, countdown - 1, jacobians * wait_next)
    fresh_next = ca.vertcat(countdown_next, wait_next)
    x_new = D * xi_new
    H_next = ca.vertcat(x_new, H[: n * (depth - 1)])
    outputs = [H_next, fresh_next, x_new, error, jacobians]
    return ca.Function("bdf_step", [H, fresh, J_inv, J_abs, w, inv_dt, data], outputs)


def predictor_jacobian(eq: StepEquations) -> ca.Function:
    """``(H, w, inv_dt, data) -> J``: the (sparse) scaled step Jacobian at the predictor of ``H``."""
    H = ca.MX.sym("H", eq.n * eq.depth)
    w = ca.MX.sym("w", eq.n_exogenous)
    inv_dt = ca.MX.sym("inv_dt")
    data = ca.MX.sym("data", eq.n_data)
    J = eq.J(eq.predictor(H, data), eq.step_parameters(H, w, inv_dt, data))
    return ca.Function("predictor_jacobian", [H, w, inv_dt, data], [J])


# Newton iterations of the stateless step (C export): its guess is the previous state, O(dt) off.
STATELESS_ITERATIONS = 8


def stateless_step_function(system: ImplicitSystem, row_scale: np.ndarray, column_scale: np.ndarray) -> ca.Function:
    """``(x_n, w, inv_dt) -> (x_next, backward error)``: one backward-Euler step from ``x_n`` alone
    (the Jacobian evaluated at ``x_n``), for controllers that feed back a measured state."""
    n = system.n
    eq = StepEquations.build(lambda x, xdot, w, _: system.residual(x, xdot, w), n, system.n_exogenous, 0, 1, 1)
    x_n = ca.MX.sym("x_n", n)
    w = ca.MX.sym("w", system.n_exogenous)
    inv_dt = ca.MX.sym("inv_dt")
    data = ca.DM(np.concatenate([row_scale, column_scale]))
    D = ca.DM(column_scale)
    xi = x_n / D
    # Exact Newton: from a guess O(dt) off, a Jacobian fixed at the guess converges too slowly on
    # index-3 systems (the crane stalled at a backward error of 1e-8).
    newton = _Newton(eq).fresh("newton", STATELESS_ITERATIONS, exact=True)
    xi_new, error = newton(xi, _magnitudes(xi), eq.step_parameters(x_n, w, inv_dt, data))
    return ca.Function("bdf_step", [x_n, w, inv_dt], [D * xi_new, error])
