"""The output jet at the measured state: what the higher-order feedback (33) needs.

The law (33) acts on ``y, y', ..., y^(r-1)``, but a sensor gives ``q`` and ``v`` only.  The derivative array
of DAE (11) at level ``r`` (:mod:`servocon.problem.array_functions`) ties the state jet ``z = (x, x', ..., x^(r+1))``,
``x = (q, v, u)``, to the output jet ``Y = (y, ..., y^(r))`` by ``F_r(z, Y) = 0``.  At each sample the
estimator solves

    F_r(z, Y) = 0,    q = q_measured,    v = v_measured,
    y^(r) = y~^(r) + sum_j a_j (y~^(j) - y^(j))                       (33)

for ``(z, Y)``.  Where the state fixes the jet (the two-mass system: ``m r = 2 f``) the solution is unique and
the law is a static state feedback.  Where it does not (the crane: the cable force and its rate are not
states) the rest of the jet is the controller's own state: the solution nearest (in scaled variables) to the
prediction from the last sample, a Taylor step of the jet, is taken; this is the dynamic extension of flatness
based control, with ``u`` and its derivatives integrated by the controller.  Gauss-Newton with minimum-norm
steps; exact Jacobians by CasADi.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from servocon.exceptions import ConvergenceError
from servocon.solvers.buffered import BufferedFunction
from servocon.symbolic.jit import machine_code

# Gauss-Newton stops when the scaled residual is below this (the equations are rows of a derivative array,
# scaled to unit row norm: 1e-10 is ~1e6 roundings).
JET_TOLERANCE = 1e-10
MAX_ITERATIONS = 12
# Relative cost of moving the controller's output jet y, ..., y^(r-1) against the rest (jet_scales).
STATE_WEIGHT = 1e-6


def _jet_function(compiled, level: int) -> ca.Function:
    """``(w, q_measured, v_measured, reference jet, gains, p) -> (E, dE/dw)`` with ``w = (z, Y)``; built once
    per compiled model and level."""

    def build():
        F, z, Y, p = compiled.derivative_array.expression(level)
        f, m = compiled.q.numel(), compiled.dynamics.size2_out(3)
        qm, vm = ca.SX.sym("q_measured", f), ca.SX.sym("v_measured", f)
        R, a = ca.SX.sym("reference", (level + 1) * m), ca.SX.sym("gains", level)
        top = Y[level * m :] - R[level * m :]
        for j in range(level):
            top -= a[j] * (R[j * m : (j + 1) * m] - Y[j * m : (j + 1) * m])
        E = ca.vertcat(F, z[:f] - qm, z[f : 2 * f] - vm, top)
        w = ca.vertcat(z, Y)
        # Dense outputs in machine code (compiled once per model and level, then cached on disk): about ten
        # times faster than CasADi's virtual machine, and this runs several times per sample.
        dense = ca.Function("output_jet", [w, qm, vm, R, a, p], [E, ca.densify(ca.jacobian(E, w))])
        return machine_code(dense, True)

    return compiled.functions.get(("tracking jet", level), build)


def taylor_matrix(blocks: int, size: int, h: float) -> np.ndarray:
    """The map of a jet ``(x, x', ..., x^(blocks-1))`` (blocks of ``size``) to the same jet ``h`` later, by
    Taylor polynomials truncated at the highest derivative."""
    T = np.zeros((blocks, blocks))
    for i in range(blocks):
        for j in range(i, blocks):
            T[i, j] = h ** (j - i) / math.factorial(j - i)
    return np.kron(T, np.eye(size))


def minimum_norm_step(J: np.ndarray, residual: np.ndarray, accurate: bool = False) -> np.ndarray:
    """The least-norm ``d`` with ``J d = -residual`` for a ``J`` of full row rank (least squares where the rows
    are more than the unknowns); ``accurate``: by an SVD-based lstsq instead of the normal equations."""
    rows, cols = J.shape
    if rows > cols or accurate:
        return np.linalg.lstsq(J, -residual, rcond=None)[0]
    # J J^T squares the condition number, but its rows are scaled to unit norm and the iteration evaluates the
    # residual exactly: an inaccurate step costs an iteration, never accuracy.  A fifth of the cost of a QR.
    try:
        return J.T @ np.linalg.solve(J @ J.T, -residual)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(J, -residual, rcond=None)[0]


class OutputJet:
    """The jet estimator of one problem (the controller's model), error dynamics order ``level`` and gains."""

    def __init__(self, problem, level: int, gains: np.ndarray, w0: np.ndarray, scales: np.ndarray):
        self.problem, self.level = problem, level
        self.f, self.m = problem.n_coordinates, problem.n_inputs
        self.n = 2 * self.f + self.m
        self.function = BufferedFunction(_jet_function(problem.compiled, level))
        self.gains = np.asarray(gains, dtype=float)
        self.w = np.array(w0, dtype=float)
        self.scales = scales
        self.iterations = 0
        self._taylor: dict[float, np.ndarray] = {}

    @property
    def n_state_jet(self) -> int:
        return (self.level + 2) * self.n

    def block(self, i: int) -> np.ndarray:
        """``x^(i) = (q^(i), v^(i), u^(i))`` of the current estimate."""
        return self.w[i * self.n : (i + 1) * self.n]

    def outputs(self) -> np.ndarray:
        """``(y, y', ..., y^(level))`` of the current estimate, shape ``(level + 1, m)``."""
        return self.w[self.n_state_jet :].reshape(self.level + 1, self.m)

    def predict(self, h: float) -> None:
        """Advance the estimate ``h`` seconds by its Taylor polynomials (the controller's own dynamics)."""
        if h not in self._taylor:
            self._taylor[h] = np.block(
                [
                    [taylor_matrix(self.level + 2, self.n, h), np.zeros((self.n_state_jet, (self.level + 1) * self.m))],
                    [np.zeros(((self.level + 1) * self.m, self.n_state_jet)), taylor_matrix(self.level + 1, self.m, h)],
                ]
            )
        self.w = self._taylor[h] @ self.w
        # The top derivative x^(r+1) is partly free (the array does not fix it); carried from sample to sample
        # its free part would drift and slow the correction.  Predicted as zero, it is re-solved each time.
        self.w[(self.level + 1) * self.n : self.n_state_jet] = 0.0

    def correct(self, t: float, q: np.ndarray, v: np.ndarray, reference: np.ndarray) -> None:
        """Put the estimate on the measured state and the law (33) at ``t`` (``reference``: ``y~^(0..level)``
        stacked), by minimum-norm Gauss-Newton steps from the prediction."""
        p = self.problem.parameter_vector
        w, scales = self.w, self.scales
        row_scale, last, accurate = None, np.inf, False
        for iteration in range(MAX_ITERATIONS + 1):
            E, J = self.function(w, q, v, reference, self.gains, p)
            if row_scale is None:
                norms = np.linalg.norm(J * scales[None, :], axis=1)
                row_scale = 1.0 / np.maximum(norms, np.finfo(float).tiny)
            residual = row_scale * E[:, 0]
            size = np.abs(residual).max()  # NaN where any entry is NaN, inf where any is inf
            if not math.isfinite(size):
                break
            if size <= JET_TOLERANCE:
                self.w = w
                self.iterations += iteration
                return
            if iteration == MAX_ITERATIONS:
                break
            # Normal equations square the condition number: where they stop converging (an ill-conditioned
            # jet, far from the prediction), the steps are taken by the SVD from then on.
            accurate = accurate or size > 0.5 * last
            last = size
            w = w + scales * minimum_norm_step(row_scale[:, None] * J * scales[None, :], residual, accurate)
        raise ConvergenceError(
            f"The output jet at the measured state did not converge at t = {t:.6g} s (scaled residual "
            f"{np.max(np.abs(residual)):.3g} after {iteration} Gauss-Newton steps): the measured state is "
            "far from what the model can reach, or the loop has diverged. Use slower poles or a smaller offset."
        )


def jet_scales(problem, feedforward, level: int, rate: float) -> np.ndarray:
    """Typical magnitudes of ``(z, Y)``: of ``q``, ``v``, ``u`` and ``y`` along the feedforward, times
    ``rate^i`` for the ``i``-th derivative; the minimum-norm steps measure change in these units.  The output
    jet below the law's order is the controller's state: :data:`STATE_WEIGHT` makes it expensive to move, so a
    correction keeps what the measurement does not fix (the cable force of the crane and its rate) and
    satisfies the law (33) by the top derivative ``y^(r)`` and the inputs, as the dynamic extension does."""
    tiny = 1e-6

    def base(a):
        a = np.abs(np.asarray(a))
        return np.maximum(a.max(axis=0), tiny * max(a.max(), 1.0))

    x = np.concatenate([base(feedforward.q), base(feedforward.v), base(feedforward.solved_inputs)])
    y = base(feedforward.y_ref)
    weights = [STATE_WEIGHT] * level + [1.0]
    return np.concatenate(
        [*(x * rate**i for i in range(level + 2)), *(y * rate**i * weights[i] for i in range(level + 1))]
    )
