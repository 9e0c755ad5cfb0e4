"""The compile step: symbolic model and outputs -> CasADi functions.

Everything numeric in servocon goes through these functions; no sympy call
happens after this step.  Parameters are an input ``p`` of every function, so
changing a parameter value never recompiles.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np
import sympy as sp

from servocon.model.mechanical import MechanicalModel
from servocon.symbolic.memory import MemoryCache
from servocon.symbolic.to_casadi import to_casadi

ALONG_CACHE = 8  # mapped evaluators kept per problem (one per number of rows)


@dataclass(frozen=True)
class CompiledProblem:
    """CasADi functions of one model with its outputs.

    ``dynamics(q, v, p) -> (M, k, g, B)`` of eq. (1) and
    ``outputs(q, v, p) -> (Phi, H, h)`` of eqs. (2)-(4), with the SX symbols
    they were built from (call the functions on them, or on any SX or MX, to
    build larger graphs).  ``inverse_dynamics(q, v, a, p) -> M a + k - g``, where the model has one (a
    kinematic tree: :mod:`servocon.models.urdf.recursive`), is the same equation of motion from per-link
    functions, and ``mass_times(q, x) -> M x``; the formulations use them in place of the matrices, so that a
    compiled step grows linearly with the number of links.  ``functions`` keeps what other modules build from
    these functions (the plant's
    right-hand side, the conditions, the tracking laws): they ask it, and the compiled problem stays as built.
    """

    q: ca.SX
    v: ca.SX
    p: ca.SX
    dynamics: ca.Function
    outputs: ca.Function
    inverse_dynamics: ca.Function | None = None
    mass_times: ca.Function | None = None  # (q, x) -> M x, with inverse_dynamics
    functions: MemoryCache = field(default_factory=MemoryCache, init=False, repr=False, compare=False)

    @cached_property
    def derivative_array(self):
        """The derivative array of DAE (11), built once and shared by analysis, initial values and solvers
        (its levels are compiled lazily and kept; parameters are an input, so it serves every parameter set)."""
        from servocon.problem.array_functions import DerivativeArray

        return DerivativeArray(self)

    @cached_property
    def static_equations(self) -> tuple[ca.Function, ca.Function]:
        """``(x, y, p) -> F`` and ``-> dF/dx`` of the static equilibrium ``Phi(q) = y``,
        ``g(q, 0) - k(q, 0) + B(q) u = 0`` with ``x = (q, u)`` (built once, for every ``y`` and ``p``)."""
        f, m = self.q.numel(), self.dynamics.size2_out(3)
        u, y = ca.SX.sym("u", m), ca.SX.sym("y", m)
        _, k, g, B = self.dynamics(self.q, ca.DM.zeros(f), self.p)
        Phi, _, _ = self.outputs(self.q, ca.DM.zeros(f), self.p)
        F = ca.vertcat(Phi - y, g - k + ca.mtimes(B, u))
        x = ca.vertcat(self.q, u)
        return ca.Function("static", [x, y, self.p], [F]), ca.Function(
            "static_jacobian", [x, y, self.p], [ca.jacobian(F, x)]
        )

    @cached_property
    def _along(self) -> dict:
        return {}

    def along(self, Q: np.ndarray, V: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, ...]:
        """``Phi, H, h, M, k, g, B`` at every row of ``Q, V`` (shape ``(N, f)``), each as an array ``(N, rows,
        cols)``, in one compiled call; ``p`` holds the parameter values of all rows, or of each (``(N, n_p)``).

        The mapped function is built once per ``N`` and evaluated through a buffer: building a map and
        converting its sparse outputs cost ~50 ms per result at f = 20, more than the integration itself.
        """
        from servocon.solvers.buffered import BufferedFunction

        N = Q.shape[0]
        if N not in self._along:
            if len(self._along) >= ALONG_CACHE:
                self._along.pop(next(iter(self._along)))
            outputs = [*self.outputs(self.q, self.v, self.p), *self.dynamics(self.q, self.v, self.p)]
            pointwise = ca.Function("along", [self.q, self.v, self.p], outputs)
            self._along[N] = (BufferedFunction(pointwise.map(N)), [o.shape for o in outputs])
        function, shapes = self._along[N]
        n_p = self.p.numel()
        values = np.asarray(p, float).reshape(-1, n_p) if n_p else np.zeros((1, 0))  # (reshape(-1, 0) is undefined)
        P = np.broadcast_to(values, (N, n_p))  # one or per row
        values = function(Q.ravel(), V.ravel(), P.ravel())
        # A mapped (r, c) output is r x (c N), column-major: row-major (N, c, r) on the same memory.
        return tuple(
            value.ravel(order="F").reshape(N, c, r).transpose(0, 2, 1).copy()
            for value, (r, c) in zip(values, shapes, strict=True)
        )

    @classmethod
    def build(cls, model: MechanicalModel, Phi: sp.Matrix, H: sp.Matrix | None, h: sp.Matrix | None) -> CompiledProblem:
        """The functions of ``model`` with outputs ``Phi`` and their ``H``, ``h``; where ``H`` and ``h`` are None
        (outputs too large for sympy's differentiation) CasADi derives them from ``Phi``."""
        f = model.n_coordinates
        q = ca.SX.sym("q", f)
        v = ca.SX.sym("v", f)
        p = ca.SX.sym("p", len(model.parameters))
        symbols = {s: q[i] for i, s in enumerate(model.coordinates)}
        symbols.update({s: v[i] for i, s in enumerate(model.velocities)})
        symbols.update({s: p[i] for i, s in enumerate(model.parameters)})
        M = to_casadi(model.mass_matrix, symbols)
        k = to_casadi(model.dynamic_forces, symbols)
        g = to_casadi(model.applied_forces, symbols)
        B = to_casadi(model.input_matrix, symbols)
        Phi_x = to_casadi(Phi, symbols)
        if H is None:
            H_x = ca.jacobian(Phi_x, q)
            h_x = ca.jtimes(ca.mtimes(H_x, v), q, v)  # (H v)_q v, eq. (4)
        else:
            H_x, h_x = to_casadi(H, symbols), to_casadi(h, symbols)
        dynamics = ca.Function("dynamics", [q, v, p], [M, k, g, B], ["q", "v", "p"], ["M", "k", "g", "B"])
        outputs = ca.Function("outputs", [q, v, p], [Phi_x, H_x, h_x], ["q", "v", "p"], ["Phi", "H", "h"])
        return cls(q, v, p, dynamics, outputs)
