"""Fixed-step backward differentiation formulas of orders 1-6 for ``F(x, x', w) = 0``.

``x'_{n+1} = (1/dt) sum_j alpha_j x_{n+1-j}`` with the coefficients of
``sum_{i=1}^k (1/i) nabla^i`` (Hairer & Wanner, *Solving ODEs II*, III.1;
Brenan, Campbell & Petzold 1996, ch. 3).  Order 1 is backward Euler, which
applied to DAEs (15) and (18) is exactly the paper's schemes (19) and (20).
The first ``k - 1`` steps of BDF-k are taken with Radau IIA (order 5), so
the start does not lower the order, unless the states before ``t0`` are known
(``past``: a start from rest).

Convergence for DAEs: constant-step BDF-k (k <= 6) converges with order k
for index-1 systems and for index-2 and index-3 Hessenberg systems after the
first steps (Brenan, Campbell & Petzold, Thm. 3.2.1 and Sect. 3.2.3).
"""

from __future__ import annotations

from fractions import Fraction
from math import comb

import casadi as ca
import numpy as np

from servocon.exceptions import OptionError
from servocon.solvers.base import Solver, StepFailure
from servocon.solvers.buffered import BufferedFunction
from servocon.solvers.newton import newton_solve, state_scale
from servocon.solvers.radau import RadauIIA


def bdf_coefficients(order: int) -> np.ndarray:
    """``alpha_0 .. alpha_k`` with ``dt x'_{n+1} ~ sum_j alpha_j x_{n+1-j}``."""
    alpha = [Fraction(0)] * (order + 1)
    for i in range(1, order + 1):
        for j in range(i + 1):
            alpha[j] += Fraction((-1) ** j * comb(i, j), i)
    return np.array([float(a) for a in alpha])


def bdf_step_function(system) -> ca.Function:
    """``(x, a0, b, w) -> (G, dG/dx)`` with ``G = F(x, a0 x + b, w)``."""
    n, nw = system.n, system.n_exogenous
    x = ca.SX.sym("x", n)
    b = ca.SX.sym("b", n)
    a0 = ca.SX.sym("a0")
    w = ca.SX.sym("w", nw)
    G = system.residual(x, a0 * x + b, w)
    return ca.Function("bdf_step", [x, a0, b, w], [G, ca.jacobian(G, x)])


class BDF(Solver):
    """Fixed-step BDF of order 1-6."""

    def __init__(self, system, t0, x0, t_end, dt, order: int = 1, past=None, **kwargs):
        if order not in range(1, 7):
            raise OptionError(f"BDF order must be 1 to 6 (BDF >= 7 is not zero-stable), got {order}.")
        self.order = order
        self.name = "euler" if order == 1 else f"bdf{order}"
        super().__init__(system, t0, x0, t_end, dt, **kwargs)
        self.alpha = bdf_coefficients(order)
        # (x, a0, b, w) -> (G, dG/dx), also used to scale the compiled loop
        self.step_equations = BufferedFunction(bdf_step_function(system))
        # States before t0, newest first (``x_{-1}, x_{-2}, ...``): where known (a start from rest), BDF-k
        # takes no starting steps.
        self.past = [np.asarray(x, dtype=float) for x in (past or [])]
        self._starter = None
        if order > 1 and len(self.past) < order - 1:
            self._starter = RadauIIA(system, t0, x0, t_end, dt, newton=self.newton)

    def _step(self, dt):
        k = self.order
        recent = self.states[-1 : -k - 1 : -1] + self.past  # x_n, x_{n-1}, ...
        if len(recent) < k:
            # Starting steps with Radau IIA on the same grid.
            starter = self._starter
            starter.times, starter.states = list(self.times), list(self.states)
            x_new, _ = starter._step(dt)
            self._count_newton(starter.newton_iterations)
            starter.newton_iterations = 0
            return x_new, None
        past = recent[:k]  # x_n, x_{n-1}, ..., x_{n+1-k}
        b = sum(a * xp for a, xp in zip(self.alpha[1:], past, strict=True)) / dt
        a0 = self.alpha[0] / dt
        w = self.exogenous_at(self.t + dt)
        # Predictor: linear extrapolation through the last two points.
        guess = 2 * recent[0] - recent[1] if len(recent) > 1 else recent[0]

        def fun(x):
            G, J = self.step_equations(x, a0, b, w)
            return G[:, 0], J

        converged, iterations, x, residual, worst = newton_solve(fun, guess, state_scale(past[0], guess), self.newton)
        self._count_newton(iterations)
        if not converged:
            raise StepFailure(iterations, residual, worst)
        return x, None
