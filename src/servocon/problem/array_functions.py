"""The derivative array of the servo-constraint DAE (11).

DAE (11) in the unknowns ``x = (q, v, u)`` (``n = 2f + m``) is
``F0(x, x', y~) = [q' - v;  M(q) v' + k - g - B(q) u;  Phi(q) - y~] = 0``.
Its derivative array of level ``j`` stacks ``F0`` and its first ``j`` total
time derivatives; it is a function of ``z = (x, x', ..., x^(j+1))`` and of
``y~, y~', ..., y~^(j)``.  Total time derivatives are formed by AD
(``dF/dt = dF/dz z' + dF/dY Y'``), so the array is exact at every level.

Campbell & Gear (1995) define the differentiation index as the least ``j``
for which the level-``j`` array determines ``x'`` uniquely; the same array
tells which components of ``x`` it fixes (the hidden constraints) and so the
number of free states.
"""

from __future__ import annotations

import casadi as ca


class DerivativeArray:
    """Levels of the derivative array of DAE (11), built lazily with AD.

    ``residual(j)`` and ``jacobian(j)`` are CasADi functions of
    ``(z, Y, p)`` where ``z`` stacks ``x^(0..j+1)`` and ``Y`` stacks
    ``y~^(0..j)``; the jacobian is ``dF/dz``.
    """

    def __init__(self, compiled):
        """``compiled``: a :class:`servocon.problem.compiled.CompiledProblem` (its ``q``, ``p``, ``dynamics`` and
        ``outputs``); not imported here, because the CompiledProblem builds its derivative array from this module."""
        self.f = compiled.q.numel()
        self.m = compiled.dynamics.size2_out(3)  # columns of B
        self.n = 2 * self.f + self.m
        self._compiled = compiled
        self._x: list[ca.SX] = []
        self._y: list[ca.SX] = []
        self._blocks: list[ca.SX] = []
        self._functions: dict[int, tuple[ca.Function, ca.Function]] = {}
        self._p = compiled.p

    def _x_sym(self, i: int) -> ca.SX:
        while len(self._x) <= i:
            self._x.append(ca.SX.sym(f"x{len(self._x)}", self.n))
        return self._x[i]

    def _y_sym(self, i: int) -> ca.SX:
        while len(self._y) <= i:
            self._y.append(ca.SX.sym(f"y{len(self._y)}", self.m))
        return self._y[i]

    def _block(self, j: int) -> ca.SX:
        """``d^j F0 / dt^j``."""
        f = self.f
        if not self._blocks:
            x, xd = self._x_sym(0), self._x_sym(1)
            q, v, u = x[:f], x[f : 2 * f], x[2 * f :]
            M, k, g, B = self._compiled.dynamics(q, v, self._p)
            Phi, _, _ = self._compiled.outputs(q, v, self._p)
            tree = getattr(self._compiled, "inverse_dynamics", None)
            # A kinematic tree's M v' + k - g by its recursion (inlined): its time derivatives, formed by AD at every
            # level, stay as small as the recursion (linear in the links; the matrices' grow like their square).
            forces = ca.mtimes(M, xd[f : 2 * f]) + k - g if tree is None else tree(q, v, xd[f : 2 * f], self._p)
            F0 = ca.vertcat(xd[:f] - v, forces - ca.mtimes(B, u), Phi - self._y_sym(0))
            self._blocks.append(F0)
        while len(self._blocks) <= j:
            i = len(self._blocks) - 1  # differentiate block i, a function of x^(0..i+1), y^(0..i)
            z = ca.vertcat(*[self._x_sym(r) for r in range(i + 2)])
            z_dot = ca.vertcat(*[self._x_sym(r + 1) for r in range(i + 2)])
            Y = ca.vertcat(*[self._y_sym(r) for r in range(i + 1)])
            Y_dot = ca.vertcat(*[self._y_sym(r + 1) for r in range(i + 1)])
            block = self._blocks[i]
            self._blocks.append(ca.jtimes(block, z, z_dot) + ca.jtimes(block, Y, Y_dot))
        return self._blocks[j]

    def expression(self, j: int) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        """``(F, z, Y, p)``: the SX of level ``j`` and the symbols it depends on."""
        F = ca.vertcat(*[self._block(i) for i in range(j + 1)])
        z = ca.vertcat(*[self._x_sym(r) for r in range(j + 2)])
        Y = ca.vertcat(*[self._y_sym(r) for r in range(j + 1)])
        return F, z, Y, self._p

    def functions(self, j: int) -> tuple[ca.Function, ca.Function]:
        """(residual, jacobian) of level ``j`` as functions of ``(z, Y, p)``."""
        if j not in self._functions:
            F, z, Y, _ = self.expression(j)
            residual = ca.Function(f"F{j}", [z, Y, self._p], [F])
            jacobian = ca.Function(f"J{j}", [z, Y, self._p], [ca.jacobian(F, z)])
            self._functions[j] = (residual, jacobian)
        return self._functions[j]
