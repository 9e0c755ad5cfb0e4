"""The compiled loop of a system whose data are bound (:class:`~servocon.solvers.system.ImplicitSystem`): no
model parameters, ``w`` given as data.  For C export and for tests of the loop itself; the solve routes run
blocks of formulation templates (:mod:`servocon.routes.compiled_bdf`)."""

from __future__ import annotations

import numpy as np

from servocon.solvers.bdf import bdf_coefficients, bdf_step_function
from servocon.solvers.compiled import CompiledLoop, StepScaling, compiled_block, step_scales
from servocon.solvers.compiled_step import StepEquations, history_depth


def system_scales(system, order: int, history: np.ndarray, dt: float, w: np.ndarray) -> StepScaling:
    """:func:`step_scales` of an :class:`~servocon.solvers.system.ImplicitSystem` with its data bound, at the
    step after ``history`` (``w``: the exogenous data there)."""
    alpha0 = float(bdf_coefficients(order)[0])
    x = np.asarray(history[0], dtype=float)
    _, J = bdf_step_function(system)(x, alpha0 / dt, np.zeros_like(x), np.asarray(w, dtype=float))
    return step_scales(np.array(J), history)


def system_block(system, order: int, pivots, jit: bool | None = True) -> CompiledLoop:
    """The compiled loop of an :class:`~servocon.solvers.system.ImplicitSystem` with its data bound (no model
    parameters; ``w`` given as data): run it with ``data = (row scales, column scales)``."""
    eq = StepEquations.build(
        lambda x, xdot, w, _: system.residual(x, xdot, w), system.n, system.n_exogenous, 0, order, history_depth(order)
    )
    return compiled_block(eq, pivots, None, 0, jit=jit)
