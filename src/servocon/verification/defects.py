"""The row-wise terms of the equation check of :mod:`servocon.verification.checks` in one compiled pass.

At every point of a Result, from the model's ``M, k, g, B`` there, the returned ``v, u`` and the derivatives
``q', v'`` of the returned motion, one pointwise CasADi function gives

- ``|M v' + k - g - B u|`` (the defect of eq. (1)) and ``|M| |v'| + |k| + |g| + |B u|`` (the size of its terms),
- ``|q' - v|``, ``|diag M|``, ``|M| max|q|`` and ``|M| max|v|`` (the floors and noise of the scales),

side by side in one row; it is mapped over all rows (:class:`servocon.results.along.Rows`, machine code where
the solve's own loop ran as machine code) and the check needs only the column maxima of that one array.  In
numpy the same terms are ~10 batched matrix products and reductions, each dominated by its per-matrix overhead.

The function depends only on the sizes ``(f, m)``, not on the model: it is built and compiled once per size.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from servocon.results.along import Rows
from servocon.verification.scales import column_max

DEFECT_TERMS = 6  # blocks of f columns in a row of the pass (see defect_maxima)

_PASSES: dict[tuple[int, int], Rows] = {}


def defect_row(M, k, g, B, motion, derivative, u, sizes):
    """The check's terms at one row, as one CasADi column of ``DEFECT_TERMS`` blocks of ``f``: ``|M v' + k - g -
    B u|``, ``|M| |v'| + |k| + |g| + |B u|``, ``|q' - v|``, ``|diag M|``, ``|M| max|q|`` and ``|M| max|v|``, from the
    model's ``M, k, g, B`` there, ``motion`` (``[q, v]``), ``derivative`` (``[q', v']``), ``u`` and ``sizes``
    (``max |q_j|`` and ``max |v_j|`` over the run)."""
    f = M.shape[0]
    v, dq, dv = motion[f:], derivative[:f], derivative[f:]
    magnitude, actuation = ca.fabs(M), ca.mtimes(B, u)
    # The additions in the order of the numpy expressions they replace (the same rounding where the products
    # round alike).
    defect = ca.mtimes(M, dv) + k - g - actuation
    terms = ca.mtimes(magnitude, ca.fabs(dv)) + ca.fabs(k) + ca.fabs(g) + ca.fabs(actuation)
    return ca.vertcat(
        ca.fabs(defect),
        terms,
        ca.fabs(dq - v),
        ca.fabs(ca.diag(M)),
        ca.mtimes(magnitude, sizes[:f]),
        ca.mtimes(magnitude, sizes[f:]),
    )


def _pass(f: int, m: int) -> Rows:
    """The pointwise function of the check's equation terms for ``f`` coordinates and ``m`` inputs, mapped."""
    if (f, m) not in _PASSES:
        M_rows, k, g, B_rows = (ca.SX.sym(name, size) for name, size in (("M", f * f), ("k", f), ("g", f),
                                                                           ("B", f * m)))  # fmt: skip
        # [q, v] and [q', v'] side by side, as the caller holds them (no copies of their halves).
        motion, derivative, u = ca.SX.sym("qv", 2 * f), ca.SX.sym("dqdv", 2 * f), ca.SX.sym("u", m)
        sizes = ca.SX.sym("sizes", 2 * f)  # max |q_j| and max |v_j| over the run
        # The callers' (N, f, f) row-major matrices: each row of the flat array is M^T column-major.
        M, B = ca.reshape(M_rows, f, f).T, ca.reshape(B_rows, m, f).T
        row = defect_row(M, k, g, B, motion, derivative, u, sizes)
        pointwise = ca.Function("check_defects", [M_rows, k, g, B_rows, derivative, motion, u, sizes], [row])
        _PASSES[(f, m)] = Rows(pointwise)
    return _PASSES[(f, m)]


def defect_maxima(terms, motion, U, derivative, jit: bool | str | None = None, sizes=None) -> dict[str, np.ndarray]:
    """Per coordinate, the maxima over all rows of the pass's columns: ``defect`` (``|M v' + k - g - B u|``),
    ``terms`` (``|M| |v'| + |k| + |g| + |B u|``), ``kinematic`` (``|q' - v|``), ``diagonal`` (``|M_jj|``),
    ``rest`` (``|M| max|q|``) and ``noise`` (``|M| max|v|``), with ``position`` and ``velocity``, the largest
    ``|q_j|`` and ``|v_j|``.  ``terms``: ``(M, k, g, B)`` at the rows, ``(N, f, f)``, ``(N, f, 1)``, ``(N, f, 1)``,
    ``(N, f, m)``; ``motion``: ``[q, v]`` and ``derivative``: ``[q', v']`` at the rows, ``(N, 2 f)`` each; ``jit``
    as for :class:`~servocon.results.along.Rows`; ``sizes``: the column maxima of ``|motion|``, where the caller
    has them."""
    M, k, g, B = terms
    N, f = motion.shape[0], motion.shape[1] // 2
    sizes = column_max(np.abs(motion)) if sizes is None else sizes
    position, velocity = sizes[:f], sizes[f:]
    rows = [x.reshape(N, -1) for x in (M, k, g, B)] + [derivative, motion, U]
    (values,) = _pass(f, U.shape[1])(*rows, p=np.concatenate([position, velocity]), jit=jit)
    return defect_maxima_of(values[:, :, 0], sizes)


def defect_maxima_of(values: np.ndarray, sizes: np.ndarray) -> dict[str, np.ndarray]:
    """What :func:`defect_maxima` reports, from the pass's ``values`` (one :func:`defect_row` per row, ``(N,
    DEFECT_TERMS f)``) and the ``sizes`` of the motion (``max |q_j|``, ``max |v_j|``)."""
    f = sizes.size // 2
    maxima = column_max(values).reshape(DEFECT_TERMS, f)
    names = ("defect", "terms", "kinematic", "diagonal", "rest", "noise")
    return {**dict(zip(names, maxima, strict=True)), "position": sizes[:f], "velocity": sizes[f:]}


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
