"""The compile step: symbolic model and outputs -> CasADi functions.

Everything numeric in servocon goes through these functions; no sympy call
happens after this step.  Parameters are an input ``p`` of every function, so
changing a parameter value never recompiles.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import sympy as sp

from servocon.model import MechanicalModel
from servocon.symbolic import to_casadi


@dataclass(frozen=True)
class CompiledProblem:
    """CasADi functions of one model with its outputs.

    ``dynamics(q, v, p) -> (M, k, g, B)`` of eq. (1) and
    ``outputs(q, v, p) -> (Phi, H, h)`` of eqs. (2)-(4), with the SX symbols
    they were built from (call the functions on them, or on any SX or MX, to
    build larger graphs).
    """

    q: ca.SX
    v: ca.SX
    p: ca.SX
    dynamics: ca.Function
    outputs: ca.Function

    @cached_property
    def derivative_array(self):
        """The derivative array of DAE (11), built once and shared by analysis, initial values and solvers
        (its levels are compiled lazily and kept; parameters are an input, so it serves every parameter set)."""
        from servocon.derivative_array import DerivativeArray

        return DerivativeArray(self)

    @classmethod
    def build(cls, model: MechanicalModel, Phi: sp.Matrix, H: sp.Matrix, h: sp.Matrix) -> CompiledProblem:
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
        Phi_x, H_x, h_x = (to_casadi(e, symbols) for e in (Phi, H, h))
        dynamics = ca.Function("dynamics", [q, v, p], [M, k, g, B], ["q", "v", "p"], ["M", "k", "g", "B"])
        outputs = ca.Function("outputs", [q, v, p], [Phi_x, H_x, h_x], ["q", "v", "p"], ["Phi", "H", "h"])
        return cls(q, v, p, dynamics, outputs)
