"""Fixed-step BDF over whole blocks of steps in one compiled call.

The step equations ``F(x, (alpha_0 x + sum_j alpha_j x_{n+1-j}) / dt, w) = 0``
are solved in the scaled unknowns ``xi = x / column_scale`` with the rows
scaled by ``row_scale``.  Newton is *simplified*: the inverse of the step
Jacobian is carried from step to step and reused while it converges within
``STALE_ITERATIONS`` iterations; when it does not, the Jacobian is evaluated at
the current iterate, inverted, and Newton goes on with it (the new inverse is
carried on).  Where the Jacobian changes too fast for reuse (index-3 systems
with a nonlinear model: a one-step-old inverse measured ``||J^-1 (J - J_old)||
~ 7e3`` on the crane), the next ``FRESH_AFTER_FAILURE`` steps evaluate it at
the predictor straight away (twice as many after each further failure in a
row, where fresh steps are cheap), and one or two iterations suffice there.
A fresh Jacobian is factorized by a sparse LU whose row order is fixed when
the loop is built (partial pivoting on the step Jacobian at the start),
unrolled into straight-line code (:class:`StaticLU`); if its iterations fail
(the fixed pivots went bad), the step is redone from the predictor with
CasADi's sparse QR.  Every branch is a short-circuit ``if_else``, so a
converged step costs only its residual evaluations and matrix-vector products.

A step has converged when the componentwise backward error of its residual
(Oettli & Prager: ``|G_i| / (|J| s)_i`` with ``s`` the magnitudes of the
unknowns) is at the Python loop's threshold, or the last increment is below its
relative tolerance (:mod:`servocon.solvers.newton`); each step returns the
backward error at its solution, so a failure is reported with its time, as in
the Python loop.

``CHUNK`` steps are unrolled into one function and ``mapaccum`` chains
``BLOCK / CHUNK`` chunks, so only one carried inverse per chunk is stored.
Where the system has ``exogenous_symbolic`` (rest-to-rest maneuvers), the block
evaluates ``w(t)`` itself and takes only the step times.  The
chain is compiled to machine code with the system C compiler (CasADi ``jit``);
without ``jit`` it runs in CasADi's virtual machine.  Inputs and outputs go
through ``Function.buffer`` into preallocated arrays (converting numpy arrays
to CasADi matrices cost ~1 us per step, more than the step).  Machine-code
blocks are cached in memory and on disk (``$SERVOCON_CACHE`` or
``~/.cache/servocon``), keyed by a hash of the serialized chunk (and ``w(t)``),
so a second run of the same problem starts without compiling.  Scales, row
order and parameter values are part of the chunk: another parameter set or
start compiles another block.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.linalg import lu_factor

from servocon.cache import cache_directory
from servocon.solvers.bdf import bdf_coefficients, bdf_step_function
from servocon.solvers.newton import NEWTON_BACKWARD_ERROR, NEWTON_RTOL, SCALE_FLOOR, state_scale
from servocon.solvers.system import ImplicitSystem

# Steps per compiled call: large enough that the call overhead vanishes
# (~1 us per call against ~0.3-2 us per step), small enough that the last,
# partly used block wastes little.
BLOCK = 1024
# Steps unrolled per chunk: the carried inverse Jacobian (n^2 numbers) is
# stored once per chunk, not once per step.
CHUNK = 32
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
# A step whose backward error after Newton exceeds this has failed: the Python
# loop takes over and reports it.
FAILURE_RESIDUAL = 1e-10

# The unrolled LU is used while a factorization, an inverse and two solves take at most this many
# multiply-adds (StaticLU.count); beyond, building the straight-line code (in Python, at every solve: it
# is part of the cache key) and compiling it cost more than it saves (serial-arm n = 10: 27,000, 0.7 s).
# Measured on the crane (n = 11, 52 nonzeros, 1,100): a fresh Newton step took 0.36 us against 1.03 us
# with the sparse QR, which refactorizes at every iteration.
LU_MAX_OPERATIONS = 5_000

_MEMORY: dict[str, ca.Function] = {}
_FACTORIZATIONS: dict[tuple, StaticLU | None] = {}


def compiler_available() -> bool:
    return shutil.which(os.environ.get("CC", "gcc")) is not None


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


def _elimination(sparsity: ca.Sparsity, pivots) -> tuple[list[tuple[int, int, tuple[int, ...]]], int] | None:
    """Gaussian elimination of ``A[pivots, :]`` on index sets: ``(k, i, columns)`` for each row ``i``
    that pivot row ``k`` eliminates, with the columns ``j > k`` it updates, and the nonzeros of ``L`` and
    ``U``; None for a structurally zero pivot.  Both the operation count and the SX factorization of
    :class:`StaticLU` replay it."""
    n = sparsity.size1()
    pattern = [set() for _ in range(n)]
    for r, c in zip(*sparsity.get_triplet(), strict=True):
        pattern[r].add(c)
    rows = [set(pattern[r]) for r in pivots]
    schedule = []
    for k in range(n):
        if k not in rows[k]:
            return None
        right = tuple(sorted(j for j in rows[k] if j > k))
        for i in range(k + 1, n):
            if k in rows[i]:
                rows[i].discard(k)
                rows[i].update(right)
                schedule.append((k, i, right))
    return schedule, len(schedule) + sum(len(row) for row in rows)


class StaticLU:
    """LU factorization of matrices of one sparsity pattern with a fixed row order, as SX expressions.

    ``factor(A) -> F`` (the nonzeros of ``L`` and ``U`` of ``A[pivots, :]``, one vector), ``solve(F, b)``
    and ``inverse(F)``.  Elimination follows the sparsity, so the code has the operations of a sparse
    LU and no index arithmetic.  The row order is chosen once (see :func:`static_pivots`); no pivot is
    checked at run time: callers test the result (backward error) and fall back to a pivoting solver.
    """

    def __init__(self, sparsity: ca.Sparsity, pivots):
        elimination = _elimination(sparsity, pivots)
        if elimination is None:
            raise ValueError("structurally zero pivot for this row order")
        schedule, _ = elimination
        n = sparsity.size1()
        A = ca.SX.sym("A", sparsity)
        rows_of = [dict() for _ in range(n)]
        for r, c in zip(*sparsity.get_triplet(), strict=True):
            rows_of[r][c] = A[r, c]
        rows = [rows_of[r] for r in pivots]  # row k of the permuted matrix: {column: value}
        lower = [dict() for _ in range(n)]
        for k, i, right in schedule:
            factor = rows[i].pop(k) / rows[k][k]
            lower[i][k] = factor
            for j in right:
                rows[i][j] = rows[i][j] - factor * rows[k][j] if j in rows[i] else -factor * rows[k][j]
        self.n = n
        self._lower = [sorted(row) for row in lower]
        self._upper = [sorted(row) for row in rows]
        values = [lower[i][k] for i in range(n) for k in self._lower[i]]
        values += [rows[i][j] for i in range(n) for j in self._upper[i]]
        self.size = len(values)
        self._pivots = list(pivots)
        self.factor = ca.Function("lu_factor", [A], ca.cse([ca.vertcat(*values)]))
        F, b = ca.SX.sym("F", self.size), ca.SX.sym("b", n)
        self.solve = ca.Function("lu_solve", [F, b], ca.cse([self._substitute(F, b)]))
        self.inverse = ca.Function(
            "lu_inverse", [F], ca.cse([ca.horzcat(*(self._substitute(F, ca.DM.eye(n)[:, j]) for j in range(n)))])
        )

    def _substitute(self, F, b):
        n, position = self.n, 0
        lower = []
        for i in range(n):
            lower.append({k: F[position + t] for t, k in enumerate(self._lower[i])})
            position += len(self._lower[i])
        upper = []
        for i in range(n):
            upper.append({j: F[position + t] for t, j in enumerate(self._upper[i])})
            position += len(self._upper[i])
        y = [b[r] for r in self._pivots]
        for i in range(n):
            for k, factor in lower[i].items():
                y[i] = y[i] - factor * y[k]
        x = [None] * n
        for i in range(n - 1, -1, -1):
            total = y[i]
            for j, u in upper[i].items():
                if j != i:
                    total = total - u * x[j]
            x[i] = total / upper[i][i]
        return ca.vertcat(*x)

    @property
    def operations(self) -> int:
        return self.factor.n_instructions() + self.solve.n_instructions()

    @staticmethod
    def count(sparsity: ca.Sparsity, pivots) -> int | None:
        """Multiply-adds of one factorization, an inverse and two solves, from the sparsity alone;
        None for a structurally zero pivot."""
        elimination = _elimination(sparsity, pivots)
        if elimination is None:
            return None
        schedule, solve = elimination  # a solve takes one multiply-add per nonzero of L and U
        factor = sum(1 + len(right) for _, _, right in schedule)
        return factor + (sparsity.size1() + 2) * solve

    @classmethod
    def maybe(cls, sparsity: ca.Sparsity, pivots) -> StaticLU | None:
        """The LU, or None where it does not pay (too many operations: see LU_MAX_OPERATIONS) or this
        row order has a structurally zero pivot.  Built once per pattern and row order (building the
        crane's took 36 ms, most of a warm solve's setup)."""
        if pivots is None:
            return None
        key = (sparsity.size1(), tuple(sparsity.colind()), tuple(sparsity.row()), tuple(pivots))
        if key not in _FACTORIZATIONS:
            operations = cls.count(sparsity, pivots)
            usable = operations is not None and operations <= LU_MAX_OPERATIONS
            _FACTORIZATIONS[key] = cls(sparsity, pivots) if usable else None
        return _FACTORIZATIONS[key]


def static_pivots(J: np.ndarray) -> tuple[int, ...]:
    """The row order of LU with partial pivoting of ``J`` (``J[order] = L U``)."""
    n = J.shape[0]
    _, swaps = lu_factor(J, check_finite=False)
    order = list(range(n))
    for i, j in enumerate(swaps):
        order[i], order[j] = order[j], order[i]
    return tuple(order)


@dataclass(frozen=True)
class StepScaling:
    """How the compiled loop scales its step equations and factorizes their Jacobian: row scales, column
    scales (``x = columns * xi``) and the row order of the static-pivot LU (:func:`step_scales`)."""

    rows: np.ndarray
    columns: np.ndarray
    pivots: tuple[int, ...] | None = None


@dataclass(frozen=True)
class _StepEquations:
    """Scaled step residual ``G(xi, p)`` and its Jacobian, ``p = (H, w, inv_dt)``."""

    G: ca.Function
    J: ca.Function
    n: int
    n_parameters: int
    column_scale: np.ndarray  # x = column_scale * xi

    @classmethod
    def build(cls, system: ImplicitSystem, order: int, depth: int, row_scale, column_scale) -> _StepEquations:
        # In SX, so that the Jacobian is one sparse expression (~2x the residual's operations at n = 20),
        # not reverse-mode sweeps through a called function (a 114,000-line C function at n = 20).
        n = system.n
        alpha = bdf_coefficients(order)
        H = ca.SX.sym("H", n * depth)
        w = ca.SX.sym("w", system.n_exogenous)
        inv_dt = ca.SX.sym("inv_dt")
        xi = ca.SX.sym("xi", n)
        x = ca.DM(column_scale) * xi
        history = [H[j * n : (j + 1) * n] for j in range(order)]
        xdot = inv_dt * (alpha[0] * x + sum(a * h for a, h in zip(alpha[1:], history, strict=True)))
        G = ca.DM(row_scale) * system.residual(x, xdot, w)
        p = ca.vertcat(H, w, inv_dt)
        return cls(
            G=ca.Function("G", [xi, p], [G]),
            J=ca.Function("J", [xi, p], [ca.jacobian(G, xi)]),
            n=n,
            n_parameters=p.numel(),
            column_scale=np.asarray(column_scale, dtype=float),
        )

    def predictor(self, H):
        """The scaled predictor: the polynomial through the last ``PREDICTOR_POINTS`` states of ``H``."""
        n = self.n
        weights = _extrapolation(PREDICTOR_POINTS)
        return sum(c * H[j * n : (j + 1) * n] for j, c in enumerate(weights)) / ca.DM(self.column_scale)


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

    def __init__(self, eq: _StepEquations):
        self.eq = eq
        n = eq.n
        self.xi, self.g, self.s = ca.MX.sym("xi", n), ca.MX.sym("g", n), ca.MX.sym("s", n)
        self.e = ca.MX.sym("e")
        self.denominators = ca.MX.sym("denominators", n)
        self.p = ca.MX.sym("p", eq.n_parameters)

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


def step_function(system: ImplicitSystem, eq: _StepEquations, depth: int, lu: StaticLU | None = None) -> ca.Function:
    """``(H, fresh, J_inv, J_abs, w, inv_dt) -> (H, fresh, x, backward error, Jacobian evaluations)``.

    ``H`` stacks ``x_n, x_{n-1}, ...`` (:func:`history_depth` states).  ``J_inv`` and ``J_abs`` are the
    inverse and the absolute value of a recent scaled step Jacobian; they are read only (they are
    replaced between chunks, see :func:`_chunk`), so no step copies ``n^2`` numbers.  ``fresh`` is
    ``(countdown, wait)``: ``countdown > 0`` makes the step evaluate the Jacobian at its predictor
    instead of trying ``J_inv`` first, and counts down; a step whose ``J_inv`` iterations fail sets it
    to the doubled ``wait`` (see ``FRESH_AFTER_FAILURE``).
    """
    n = system.n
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
    w = ca.MX.sym("w", system.n_exogenous)
    inv_dt = ca.MX.sym("inv_dt")
    fresh = ca.MX.sym("fresh", 2)
    countdown, wait = fresh[0], fresh[1]
    D = ca.DM(eq.column_scale)
    guess = eq.predictor(H)
    p = ca.vertcat(H, w, inv_dt)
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
    return ca.Function("bdf_step", [H, fresh, J_inv, J_abs, w, inv_dt], [H_next, fresh_next, x_new, error, jacobians])


def predictor_jacobian(eq: _StepEquations, depth: int, n_exogenous: int) -> ca.Function:
    """``(H, w, inv_dt) -> J``: the (sparse) scaled step Jacobian at the predictor of ``H``."""
    H = ca.MX.sym("H", eq.n * depth)
    w = ca.MX.sym("w", n_exogenous)
    inv_dt = ca.MX.sym("inv_dt")
    return ca.Function("predictor_jacobian", [H, w, inv_dt], [eq.J(eq.predictor(H), ca.vertcat(H, w, inv_dt))])


# Newton iterations of the stateless step (C export): its guess is the previous state, O(dt) off.
STATELESS_ITERATIONS = 8


def stateless_step_function(system: ImplicitSystem, row_scale: np.ndarray, column_scale: np.ndarray) -> ca.Function:
    """``(x_n, w, inv_dt) -> (x_next, backward error)``: one backward-Euler step from ``x_n`` alone
    (the Jacobian evaluated at ``x_n``), for controllers that feed back a measured state."""
    n = system.n
    eq = _StepEquations.build(system, 1, 1, row_scale, column_scale)
    x_n = ca.MX.sym("x_n", n)
    w = ca.MX.sym("w", system.n_exogenous)
    inv_dt = ca.MX.sym("inv_dt")
    D = ca.DM(column_scale)
    xi = x_n / D
    # Exact Newton: from a guess O(dt) off, a Jacobian fixed at the guess converges too slowly on
    # index-3 systems (the crane stalled at a backward error of 1e-8).
    newton = _Newton(eq).fresh("newton", STATELESS_ITERATIONS, exact=True)
    xi_new, error = newton(xi, _magnitudes(xi), ca.vertcat(x_n, w, inv_dt))
    return ca.Function("bdf_step", [x_n, w, inv_dt], [D * xi_new, error])


def step_scales(
    system: ImplicitSystem, order: int, history: np.ndarray, dt: float, w: np.ndarray, step_equations=None
) -> StepScaling:
    """Row scales (inverse row max-norms of the step Jacobian), column scales (state magnitudes) and the
    static LU row order (partial pivoting on the scaled Jacobian) at the first step, for
    :func:`compiled_block`; ``w``: the exogenous data of that step.  ``step_equations``:
    :func:`bdf_step_function` of ``system`` if already built (the Python BDF solver holds one)."""
    x = history[0]
    alpha0 = float(bdf_coefficients(order)[0])
    step_equations = step_equations or bdf_step_function(system)
    _, J = step_equations(x, alpha0 / dt, np.zeros_like(x), np.asarray(w, dtype=float))
    J = np.array(J)
    rows = np.max(np.abs(J), axis=1)
    rows[rows == 0] = 1.0
    # Powers of two: scaling is then exact in floating point.
    rows, columns = _power_of_two(1.0 / rows), _power_of_two(state_scale(*history))
    scaled = rows[:, None] * J * columns[None, :]
    pivots = static_pivots(scaled) if np.all(np.isfinite(scaled)) else None
    return StepScaling(rows, columns, pivots)


def _power_of_two(x: np.ndarray) -> np.ndarray:
    return np.exp2(np.round(np.log2(x)))


def _chunk(
    system: ImplicitSystem, eq: _StepEquations, jacobian: ca.Function, depth: int, lu: StaticLU | None
) -> ca.Function:
    """``CHUNK`` steps unrolled: ``(H, fresh, J_inv, J_abs, W, inv_dt) -> (H, fresh, J_inv, J_abs, X, E, K)``.

    The steps share ``J_inv`` and ``J_abs``; if any of them had to evaluate its Jacobian, they are
    replaced at the end of the chunk by those at the predictor of the next step (unless no step of the
    next chunk will use them)."""
    n = system.n
    step = step_function(system, eq, depth, lu)
    H, fresh, inv_dt = ca.MX.sym("H", n * depth), ca.MX.sym("fresh", 2), ca.MX.sym("inv_dt")
    J_inv, J_abs = ca.MX.sym("J_inv", n, n), ca.MX.sym("J_abs", n, n)
    W = ca.MX.sym("W", system.n_exogenous, CHUNK)
    H_j, fresh_j = H, fresh
    X, E, K = [], [], []
    for j in range(CHUNK):
        H_j, fresh_j, x, error, jacobians = step(H_j, fresh_j, J_inv, J_abs, W[:, j], inv_dt)
        X.append(x)
        E.append(error)
        K.append(jacobians)
    K = ca.horzcat(*K)
    H_, w_, inv_dt_ = ca.MX.sym("H", n * depth), ca.MX.sym("w", system.n_exogenous), ca.MX.sym("inv_dt")
    J_inv_, J_abs_ = ca.MX.sym("J_inv", n, n), ca.MX.sym("J_abs", n, n)
    inputs = [H_, w_, inv_dt_, J_inv_, J_abs_]
    keep = ca.Function("keep", inputs, [J_inv_, J_abs_])
    J = jacobian(H_, w_, inv_dt_)
    inverse = ca.inv(ca.densify(J)) if lu is None else lu.inverse(lu.factor(J))
    renew = ca.Function("renew", inputs, [ca.densify(inverse), ca.densify(ca.fabs(J))])
    # Renewed if a step of this chunk evaluated its Jacobian and the next chunk will try the inverse.
    needed = ca.logic_and(ca.sum2(K) > 0, fresh_j[0] < CHUNK)
    J_inv_next, J_abs_next = ca.Function.if_else("renew_if_used", renew, keep)(
        needed, H_j, W[:, CHUNK - 1], inv_dt, J_inv, J_abs
    )
    return ca.Function(
        "bdf_chunk",
        [H, fresh, J_inv, J_abs, W, inv_dt],
        [H_j, fresh_j, J_inv_next, J_abs_next, ca.horzcat(*X), ca.horzcat(*E), K],
    )


# Machine code for this processor: -march=native vectorizes the dense matrix-vector products (measured
# 15-20 % less time per step than -O2 on the paper's models, the same compile time at n = 20).  The
# disk cache key holds the processor, so a cache shared between machines never runs foreign code.
FLAGS = ["-O3", "-march=native"]


def _processor() -> str:
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith(("model name", "flags")):
                    return line
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _key(chunk: ca.Function, exogenous: ca.Function | None, jit: bool) -> str:
    text = chunk.serialize() + (exogenous.serialize() if exogenous is not None else "")
    text += f"|{BLOCK}|{CHUNK}|{jit}|{FLAGS}|{_processor() if jit else ''}"
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _jit_options(scratch: str) -> dict:
    return {
        "jit": True,
        "compiler": "shell",
        "jit_options": {
            "compiler": os.environ.get("CC", "gcc"),
            "flags": FLAGS,
            "verbose": False,
            "directory": scratch + os.sep,
        },
        "jit_name": "bdf_block",
        "jit_serialize": "embed",
        "jit_temp_suffix": True,
        "jit_cleanup": False,  # the scratch directory is removed by the caller
    }


@dataclass(frozen=True)
class CompiledLoop:
    """A compiled block of ``BLOCK`` steps, the Jacobian function that starts it, and whether the block is
    machine code.

    ``block``: ``(H0, fresh, J_inv, J_abs, W, inv_dt) -> (H, fresh, J_inv, J_abs, X, E, K)`` (``X``,
    ``E``, ``K``: states, backward errors and Jacobian evaluations of each step).  With ``exogenous``
    (the system's ``exogenous_symbolic``), ``W`` is the ``1 x BLOCK`` row of step times and the block
    evaluates ``exogenous`` at them; otherwise ``W`` holds the ``n_w x BLOCK`` exogenous data.
    ``jacobian``: :func:`predictor_jacobian` of the same step equations.
    """

    block: ca.Function
    jacobian: ca.Function
    machine_code: bool
    exogenous: ca.Function | None


def compiled_block(system: ImplicitSystem, order: int, scaling: StepScaling, jit: bool | None = True) -> CompiledLoop:
    """The compiled loop of BDF-``order`` on ``system``.  ``jit=None``: machine code if it is already
    cached, else the virtual machine."""
    n, depth = system.n, history_depth(order)
    eq = _StepEquations.build(system, order, depth, scaling.rows, scaling.columns)
    jacobian = predictor_jacobian(eq, depth, system.n_exogenous)
    chunk = _chunk(system, eq, jacobian, depth, StaticLU.maybe(eq.J.sparsity_out(0), scaling.pivots))
    # The prescribed motion evaluated in the block: numpy's evaluation cost 0.1-0.2 us per step, a
    # quarter of a step on the paper's models.
    exogenous = system.exogenous_symbolic
    if jit is None:
        machine = _key(chunk, exogenous, True)
        jit = machine in _MEMORY or (cache_directory() / f"bdf-{machine}.casadi").exists()
    jit = bool(jit) and compiler_available()
    key = _key(chunk, exogenous, jit)
    inside = exogenous is not None
    if key in _MEMORY:
        return CompiledLoop(_MEMORY[key], jacobian, jit, exogenous)
    path = cache_directory() / f"bdf-{key}.casadi"
    if jit and path.exists():
        try:
            block = ca.Function.load(str(path))
            _MEMORY[key] = block
            return CompiledLoop(block, jacobian, jit, exogenous)
        except RuntimeError:
            path.unlink(missing_ok=True)  # a stale or partial file: rebuild it
    chunks = BLOCK // CHUNK
    chain = chunk.mapaccum("bdf_chain", chunks, [0, 1, 2, 3], [0, 1, 2, 3])
    H, fresh, inv_dt = ca.MX.sym("H", n * depth), ca.MX.sym("fresh", 2), ca.MX.sym("inv_dt")
    J_inv, J_abs = ca.MX.sym("J_inv", n, n), ca.MX.sym("J_abs", n, n)
    if inside:
        W = ca.MX.sym("T", 1, BLOCK)
        values = exogenous.map(BLOCK)(W)
    else:
        W = values = ca.MX.sym("W", system.n_exogenous, BLOCK)
    Hs, freshs, J_invs, J_abss, X, E, K = chain(H, fresh, J_inv, J_abs, values, ca.repmat(inv_dt, 1, chunks))
    outputs = [Hs[:, -1], freshs[:, -1], J_invs[:, -n:], J_abss[:, -n:], X, E, K]
    inputs = [H, fresh, J_inv, J_abs, W, inv_dt]
    scratch = tempfile.mkdtemp(prefix="servocon-jit-") if jit else None
    try:
        # CasADi writes the generated C and the object files to the working directory
        # unless told otherwise: keep them in a scratch directory that is removed.
        block = ca.Function("bdf_block", inputs, outputs, _jit_options(scratch) if jit else {})
        if jit:
            # Serialize with the machine code embedded, then load that copy: it no longer
            # needs the scratch files, and the disk cache holds the same bytes.
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as handle:
                temporary = Path(handle.name)
            try:
                block.save(str(temporary))
                os.replace(temporary, path)  # atomic: a reader never sees half a file
            finally:
                temporary.unlink(missing_ok=True)
            block = ca.Function.load(str(path))
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    _MEMORY[key] = block
    return CompiledLoop(block, jacobian, jit, exogenous)


@dataclass
class BlockRun:
    """States, backward errors and Jacobian evaluations of the steps run by :func:`run_blocks`."""

    x: np.ndarray
    errors: np.ndarray
    jacobians: np.ndarray


def run_blocks(
    loop: CompiledLoop,
    history: np.ndarray,
    times: np.ndarray,
    dt: float,
    exogenous,
    progress=None,
) -> BlockRun:
    """The steps to ``times`` (spaced by ``dt``) from ``history`` (``depth x n``: ``x_n, x_{n-1}, ...``),
    stopping after the block with the first failed step; ``exogenous(t)`` is the system's.

    The first step starts from the inverse (by LAPACK: CasADi's QR refuses the badly conditioned step
    Jacobians of small ``dt`` as singular) of the Jacobian at its predictor.  The last block is filled up
    with steps beyond ``times[-1]`` on the continued grid (the prescribed motion goes on there; held values
    would be inconsistent and fail), and discarded.  The block's inputs and outputs are numpy arrays bound
    once to a CasADi function buffer (column-major, as CasADi stores dense matrices), so a block costs no
    conversions.
    """
    depth, n = history.shape
    steps = len(times)
    W = np.zeros((loop.block.size1_in(4), BLOCK), order="F")
    w0 = exogenous(times[:1])[0] if loop.exogenous is None else np.array(loop.exogenous(times[0])).ravel()
    J = np.array(loop.jacobian(history.ravel(), w0, 1.0 / dt))  # dense
    try:
        J_inv = np.linalg.inv(J)
    except np.linalg.LinAlgError:
        return BlockRun(np.empty((steps, n)), np.full(steps, np.inf), np.zeros(steps))  # singular: failed
    arguments = [
        history.ravel().copy(),
        np.array([0.0, FRESH_AFTER_FAILURE]),  # (countdown, wait): see step_function
        np.asfortranarray(J_inv),
        np.asfortranarray(np.abs(J)),
        W,
        np.array([1.0 / dt]),
    ]
    results = [
        np.zeros(n * depth),
        np.zeros(2),
        np.zeros((n, n), order="F"),
        np.zeros((n, n), order="F"),
        np.zeros((n, BLOCK), order="F"),
        np.zeros(BLOCK),
        np.zeros(BLOCK),
    ]
    buffer, evaluate = loop.block.buffer()
    for i, array in enumerate(arguments):
        buffer.set_arg(i, memoryview(array.reshape(-1, order="F")))
    for i, array in enumerate(results):
        buffer.set_res(i, memoryview(array.reshape(-1, order="F")))
    X = np.empty((steps, n))
    errors = np.full(steps, np.inf)
    jacobians = np.zeros(steps)
    for start in range(0, steps, BLOCK):
        stop = min(start + BLOCK, steps)
        grid = times[start] + dt * np.arange(BLOCK)
        grid[: stop - start] = times[start:stop]
        W[:] = grid if loop.exogenous is not None else exogenous(grid).T
        evaluate()
        if buffer.ret() != 0:
            break  # the virtual machine raised (e.g. a singular Jacobian): these steps failed
        X[start:stop] = results[4][:, : stop - start].T
        errors[start:stop] = results[5][: stop - start]
        jacobians[start:stop] = results[6][: stop - start]
        if not np.all(errors[start:stop] <= FAILURE_RESIDUAL):
            break
        for carried, result in zip(arguments[:4], results[:4], strict=True):
            carried[...] = result
        if progress is not None:
            progress(stop)
    return BlockRun(X, errors, jacobians)
