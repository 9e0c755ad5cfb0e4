"""The row-wise terms of the equation check of :mod:`servocon.verification.checks` in one compiled pass.

At every point of a Result, from the model's ``M, k, g, B`` there, the returned ``q, v, u`` and its neighbours,
one pointwise CasADi function gives

- the derivatives ``q', v'`` of the returned motion: the central 7-point stencil over the row's neighbours
  where it lies within the row's smooth piece, else the value :func:`~servocon.verification.differences.
  edge_derivatives` gave (see :class:`~servocon.verification.differences.Stencils`);
- ``|M v' + k - g - B u|`` (the defect of eq. (1)) and ``|M| |v'| + |k| + |g| + |B u|`` (the size of its terms),
- ``|q' - v|``, ``|diag M|``, ``|M| max|q|`` and ``|M| max|v|`` (the floors and noise of the scales),

side by side in one row; it is mapped over all rows (:class:`servocon.results.along.Rows`, machine code where
the solve's own loop ran as machine code) and the check needs only the column maxima of that one array.  The
neighbours are seven views of one padded copy of ``[q, v]``, shifted by a row each: no stencil temporaries.
In numpy the same terms are ~25 batched products, sums and reductions, each dominated by its per-array overhead.

The function depends only on the sizes ``(f, m)``, not on the model: it is built and compiled once per size.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from servocon.results.along import Rows
from servocon.verification.differences import HALF, Stencils, central_weights, edge_derivatives
from servocon.verification.scales import column_max

DEFECT_TERMS = 6  # blocks of f columns in a row of the pass (see defect_maxima)

_PASSES: dict[tuple[int, int], Rows] = {}


def _pass(f: int, m: int) -> Rows:
    """The pointwise function of the check's equation terms for ``f`` coordinates and ``m`` inputs, mapped."""
    if (f, m) not in _PASSES:
        M_rows, k, g, B_rows = (ca.SX.sym(name, size) for name, size in (("M", f * f), ("k", f), ("g", f),
                                                                           ("B", f * m)))  # fmt: skip
        # [q, v] at the rows i - 3 .. i + 3, the stencil's choice and step, the derivative given elsewhere.
        near = [ca.SX.sym(f"x{o}", 2 * f) for o in range(-HALF, HALF + 1)]
        interior, step, given = ca.SX.sym("interior"), ca.SX.sym("step"), ca.SX.sym("given", 2 * f)
        u = ca.SX.sym("u", m)
        sizes = ca.SX.sym("sizes", 2 * f)  # max |q_j| and max |v_j| over the run
        # The sum in the order of the stencil, then divided by the step (finite_difference's order: the same
        # numbers); the weight of the row itself is zero.
        total = near[0] * central_weights()[0]
        for x, w in zip(near[1:], central_weights()[1:], strict=True):
            total = total + x * w
        derivative = ca.if_else(interior, total / step, given)
        dq, dv, v = derivative[:f], derivative[f:], near[HALF][f:]
        # The callers' (N, f, f) row-major matrices: each row of the flat array is M^T column-major.
        M, B = ca.reshape(M_rows, f, f).T, ca.reshape(B_rows, m, f).T
        magnitude, actuation = ca.fabs(M), ca.mtimes(B, u)
        # The additions in the order of the numpy expressions they replace (the same rounding where the
        # products round alike).
        defect = ca.mtimes(M, dv) + k - g - actuation
        terms = ca.mtimes(magnitude, ca.fabs(dv)) + ca.fabs(k) + ca.fabs(g) + ca.fabs(actuation)
        row = ca.vertcat(
            ca.fabs(defect),
            terms,
            ca.fabs(dq - v),
            ca.fabs(ca.diag(M)),
            ca.mtimes(magnitude, sizes[:f]),
            ca.mtimes(magnitude, sizes[f:]),
        )
        arguments = [*near, interior, step, given, M_rows, k, g, B_rows, u, sizes]
        _PASSES[(f, m)] = Rows(ca.Function("check_defects", arguments, [row]))
    return _PASSES[(f, m)]


def defect_maxima(terms, t, Q, V, U, grid: Stencils, jit: bool | str | None = None) -> dict[str, np.ndarray]:
    """Per coordinate, the maxima over all rows of the pass's columns: ``defect`` (``|M v' + k - g - B u|``),
    ``terms`` (``|M| |v'| + |k| + |g| + |B u|``), ``kinematic`` (``|q' - v|``), ``diagonal`` (``|M_jj|``),
    ``rest`` (``|M| max|q|``) and ``noise`` (``|M| max|v|``), with ``position`` and ``velocity``, the largest
    ``|q_j|`` and ``|v_j|``, where ``q', v'`` are the derivatives of the motion ``(t, Q, V)`` on the pieces
    of ``grid``.  ``terms``: ``(M, k, g, B)`` at the rows, ``(N, f, f)``, ``(N, f, 1)``, ``(N, f, 1)``,
    ``(N, f, m)``; ``jit`` as for :class:`~servocon.results.along.Rows`."""
    M, k, g, B = terms
    N, f = Q.shape
    position, velocity = column_max(np.abs(Q)), column_max(np.abs(V))
    padded = np.zeros((N + 2 * HALF, 2 * f))  # [q, v] with HALF rows of zeros at each end (no stencil reads them)
    motion = padded[HALF : N + HALF]
    motion[:, :f], motion[:, f:] = Q, V
    given = edge_derivatives(t, motion, grid)
    near = [padded[o : o + N] for o in range(2 * HALF + 1)]
    rows = [*near, grid.interior, grid.step, given] + [x.reshape(N, -1) for x in (M, k, g, B)] + [U]
    (values,) = _pass(f, U.shape[1])(*rows, p=np.concatenate([position, velocity]), jit=jit)
    maxima = column_max(values[:, :, 0]).reshape(DEFECT_TERMS, f)
    names = ("defect", "terms", "kinematic", "diagonal", "rest", "noise")
    return {**dict(zip(names, maxima, strict=True)), "position": position, "velocity": velocity}


def loop_jit(result, terms=None) -> bool | str | None:
    """How the check's compiled functions run after ``result``'s solve: as the solve's own post-processing ran
    (``terms.jit`` of :class:`~servocon.results.postprocess.ModelTerms`: machine code compiled now after a
    ``compiled="jit"`` loop, in the background after a machine-code loop that ``compiled="auto"`` chose); without
    them, in the background after a machine-code loop; else machine code only where cached (None)."""
    mode = getattr(terms, "jit", None)
    if mode in (True, "auto"):
        return mode
    if mode is False or result.provenance.get("loop") != "machine code":
        return None
    return True if str(result.provenance.get("loop_reason", "")).startswith("compiled='jit'") else "auto"
