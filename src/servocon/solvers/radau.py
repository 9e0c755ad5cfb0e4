"""Radau IIA, 3 stages, order 5, for ``F(x, x', w) = 0``.

Stage derivatives ``K_i`` solve ``F(x_n + dt sum_j a_ij K_j, K_i, w(t_n + c_i dt)) = 0``;
the method is stiffly accurate, so ``x_{n+1}`` is the last stage value and
satisfies the algebraic equations.  Orders (Hairer & Wanner, *Solving ODEs
II*, VII.4, Table 4.1): 5 for ODEs and index 1; for index-2 systems the
algebraic components have order 3; for index-3 systems position order 3,
velocity order 2, algebraic order 1.

Adaptive steps use step doubling (Hairer, Norsett & Wanner I, II.4): one
step of ``dt`` against two of ``dt/2``; the error ``(x_2 - x_1)/(2^5 - 1)``
is measured on the differential components only, because the algebraic
components of higher-index systems converge with reduced order and must not
drive the step size (Hairer & Wanner II, VII.3; Petzold 1982).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from servocon.solvers.base import Solver, StepFailure
from servocon.solvers.buffered import BufferedFunction
from servocon.solvers.newton import newton_solve, state_scale

SQ6 = np.sqrt(6.0)
C = np.array([(4 - SQ6) / 10, (4 + SQ6) / 10, 1.0])
A = np.array(
    [
        [(88 - 7 * SQ6) / 360, (296 - 169 * SQ6) / 1800, (-2 + 3 * SQ6) / 225],
        [(296 + 169 * SQ6) / 1800, (88 + 7 * SQ6) / 360, (-2 - 3 * SQ6) / 225],
        [(16 - SQ6) / 36, (16 + SQ6) / 36, 1 / 9],
    ]
)


def radau_step_function(system) -> ca.Function:
    """``(K, x_n, dt, w_1, w_2, w_3) -> (G, dG/dK)`` for the stacked stage equations."""
    n, nw = system.n, system.n_exogenous
    K = ca.SX.sym("K", 3 * n)
    xn = ca.SX.sym("xn", n)
    dt = ca.SX.sym("dt")
    ws = [ca.SX.sym(f"w{i}", nw) for i in range(3)]
    Ks = [K[i * n : (i + 1) * n] for i in range(3)]
    G = []
    for i in range(3):
        X = xn + dt * sum(float(A[i, j]) * Ks[j] for j in range(3))
        G.append(system.residual(X, Ks[i], ws[i]))
    G = ca.vertcat(*G)
    return ca.Function("radau_step", [K, xn, dt, *ws], [G, ca.jacobian(G, K)])


class RadauIIA(Solver):
    """Radau IIA (3 stages, order 5), fixed or adaptive step."""

    order = 5
    name = "radau"
    supports_adaptive = True

    def __init__(self, system, t0, x0, t_end, dt, **kwargs):
        super().__init__(system, t0, x0, t_end, dt, **kwargs)
        self._function = BufferedFunction(radau_step_function(system))
        self._K = np.zeros(3 * system.n)

    def _single(self, t, x, dt, K_guess):
        w = self.exogenous_at(t + C * dt)

        def fun(K):
            G, J = self._function(K, x, dt, w[0], w[1], w[2])
            return G[:, 0], J

        # Rounding in the stage values x_n + dt A K is relative to x_n, i.e. of
        # size |x_n| / dt in K.
        scale = np.tile(state_scale(x), 3) / dt
        converged, iterations, K, residual, worst = newton_solve(fun, K_guess, scale, self.newton)
        self._count_newton(iterations)
        if not converged:
            raise StepFailure(iterations, residual, worst % self.system.n)
        n = self.system.n
        x_new = x + dt * sum(A[2, j] * K[j * n : (j + 1) * n] for j in range(3))
        return x_new, K

    def _step(self, dt):
        t, x = self.t, self.x
        n = self.system.n
        guess = np.tile(self._K[2 * n :], 3) if self.steps else self._K
        if not self.adaptive:
            x_new, self._K = self._single(t, x, dt, guess)
            return x_new, None
        x_full, _ = self._single(t, x, dt, guess)
        x_half, K_half = self._single(t, x, dt / 2, guess)
        x_two, K_two = self._single(t + dt / 2, x_half, dt / 2, np.tile(K_half[2 * n :], 3))
        self._K = K_two
        d = self._differential
        scale = self.atol + self.rtol * np.maximum(np.abs(x[d]), np.abs(x_two[d]))
        error = float(np.sqrt(np.mean(((x_two[d] - x_full[d]) / (2**5 - 1) / scale) ** 2)))
        return x_two, error
