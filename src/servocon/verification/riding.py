"""The independent check's equation terms evaluated in the solve's own compiled pass over the motion.

A solve that will be checked evaluates the model along its motion once for its own post-processing
(:func:`servocon.results.postprocess.motion_terms`: outputs, accelerations, ``M, k, g, B``).  The check needs
the same ``M, k, g, B`` at the same rows, combined with the derivatives of the returned motion
(:func:`~servocon.verification.defects.defect_row`).  Evaluated in a pass of its own, that is a second call over
every row, which reads back the arrays the first one wrote; riding on the first, it is a few more operations
per row of a call that runs anyway.

The terms are the same model evaluation at the same returned ``q, v, u`` (not a product of the scheme: the check
stays independent), the derivatives are taken as the check takes them (on the grid's pieces,
:mod:`servocon.verification.grid`), and the check uses them only where the result's ``q, v`` and ``u`` are the
very arrays they were evaluated at (:func:`applies`).  The same numbers as the check's own pass, bit for bit: one
expression of the same values (tests/test_verification_pass.py).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from servocon.verification.defects import defect_maxima_of, defect_row, loop_jit
from servocon.verification.differences import derivative
from servocon.verification.grid import GridReference, grid_reference
from servocon.verification.scales import column_max

__all__ = ["RidingCheck", "applies", "riding_check"]


@dataclass(frozen=True)
class RidingCheck:
    """The check's row terms of one motion on the grid ``t``, to be evaluated by the solve's own pass: the grid's
    :class:`~servocon.verification.grid.GridReference` ``grid``, ``derivative`` (``[q', v']`` at the rows, as
    :func:`~servocon.verification.differences.derivative` takes it on the grid's pieces), ``sizes`` (``max |q_j|``
    and ``max |v_j|``), the ``jit`` the check's own functions run with, and, once evaluated, ``maxima`` (what
    :func:`~servocon.verification.defects.defect_maxima` reports)."""

    t: np.ndarray
    grid: GridReference
    derivative: np.ndarray
    sizes: np.ndarray
    jit: bool | str | None
    maxima: dict | None = None

    row = staticmethod(defect_row)  # the column the pass evaluates at each row (results.along._rows)

    def evaluated(self, values: np.ndarray) -> RidingCheck:
        """This check with the maxima of the pass's ``values`` (one row of :func:`defect_row` per point)."""
        return replace(self, maxima=defect_maxima_of(values, self.sizes))


def riding_check(problem, t, motion, magnitude, reference, jit) -> RidingCheck | None:
    """The :class:`RidingCheck` of the motion ``[q, v]`` (``motion``, subnormal numbers zero, as the pass takes
    it, and ``magnitude``, its ``|[q, v]|``) on the grid ``t`` with the prescribed motion ``reference`` there (y~
    and its derivatives), after a loop whose post-processing runs with ``jit``; None where the check would not
    take one (a grid of one point)."""
    if t.size < 2:
        return None
    # The check's functions run as the post-processing's did (defects.loop_jit: machine code compiled now or in
    # the background, else where cached); applies() confirms it against the result's provenance.
    jit = jit if jit in (True, "auto") else None
    grid = grid_reference(problem, t, reference, problem.analysis(), jit)
    return RidingCheck(t, grid, derivative(t, motion, grid.pieces, grid.uniform), column_max(magnitude), jit)


def applies(riding, problem, result, terms) -> bool:
    """Whether the check of ``result`` (of ``problem``) can take ``riding``, the row terms that ``terms`` carry:
    the pass ran at the result's own ``t``, ``q``, ``v`` and inputs, on the grid of the trajectory followed, and
    the check's functions would run as the pass's grid was prepared (:func:`~servocon.verification.defects.
    loop_jit`)."""
    if riding is None or riding.maxima is None or not terms.evaluated_at(result):
        return False
    same_grid = riding.t is result.t and riding.grid.trajectory is problem.trajectory
    return same_grid and riding.jit == loop_jit(result, terms)
