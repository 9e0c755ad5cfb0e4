"""The row-wise terms of the equation check of :mod:`servocon.verification.checks` in one compiled pass.

At every point of a Result, from the model's ``M, k, g, B`` there, the returned ``q, v, u`` and its neighbours,
one pointwise CasADi function gives

- the derivatives ``q', v'`` of the returned motion: the central 7-point stencil over the row's neighbours
  where it lies within the row's smooth piece, else the value :func:`~servocon.verification.differences.
  edge_derivatives` gave (see :class:`~servocon.verification.differences.Stencils`);
- ``|M v' + k - g - B u|`` (the defect of eq. (1)) and ``|M| |v'| + |k| + |g| + |B u|`` (the size of its terms),
- ``|q' - v|``, ``|diag M|``, ``|M| max|q|`` and ``|M| max|v|`` (the floors and noise of the scales),

side by side in one row.  The row is mapped over blocks of rows (machine code where the solve's own loop ran as
machine code), each block reading the window of ``[q, v]`` rows its stencils need from one padded copy, and
reduced in the block to the maxima of its columns, all the check needs: no stencil temporaries, no array of
rows.  In numpy the same terms are ~25 batched products, sums and reductions, each dominated by its per-array
overhead.

The function depends only on the sizes ``(f, m)``, not on the model: it is built and compiled once per size.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from servocon.symbolic.jit import machine_code
from servocon.verification.differences import HALF, Stencils, central_weights, edge_derivatives
from servocon.verification.scales import column_max

DEFECT_TERMS = 6  # blocks of f columns in a row of the pass (see defect_maxima)
# Rows per compiled call (a power of two: the block's maxima are folded by halves).  The per-call overhead is
# then small against the block's rows, and a motion shorter than a block is padded to one.
BLOCK = 1024
WIDTH = 2 * HALF + 1  # rows of a stencil


def _row(f: int, m: int) -> ca.Function:
    """The check's equation terms at one row, for ``f`` coordinates and ``m`` inputs."""
    M_rows, k, g, B_rows = (ca.SX.sym(name, size) for name, size in (("M", f * f), ("k", f), ("g", f),
                                                                       ("B", f * m)))  # fmt: skip
    # [q, v] at the rows i - 3 .. i + 3 one after the other, the step of the row's central stencil (0 where the
    # stencil does not serve the row) and the derivative given there.
    near, step, given = ca.SX.sym("near", 2 * f * WIDTH), ca.SX.sym("step"), ca.SX.sym("given", 2 * f)
    u, sizes = ca.SX.sym("u", m), ca.SX.sym("sizes", 2 * f)  # sizes: max |q_j| and max |v_j| over the run
    rows = [near[2 * f * o : 2 * f * (o + 1)] for o in range(WIDTH)]
    # The sum in the order of the stencil, then divided by the step (finite_difference's order: the same
    # numbers).  Where the stencil does not serve the row the quotient is not used (not even where it is 0 / 0).
    weights = central_weights()
    total = rows[0] * weights[0]
    for x, w in zip(rows[1:], weights[1:], strict=True):
        total = total + x * w
    derivative = ca.if_else(step > 0, total / step, given)
    dq, dv, v = derivative[:f], derivative[f:], rows[HALF][f:]
    # The callers' (N, f, f) row-major matrices: each row of the flat array is M^T column-major.
    M, B = ca.reshape(M_rows, f, f).T, ca.reshape(B_rows, m, f).T
    magnitude, actuation = ca.fabs(M), ca.mtimes(B, u)
    # The additions in the order of the numpy expressions they replace (the same rounding where the products
    # round alike).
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
    return ca.Function("check_defects", [near, step, given, M_rows, k, g, B_rows, u, sizes], [row], {"cse": True})


def _block(f: int, m: int) -> ca.Function:
    """:func:`_row` over ``BLOCK`` consecutive rows, reduced to the maxima of its columns and their sums:
    ``(window, step, given, M, k, g, B, u, sizes) -> [max, sum]`` (``6 f x 2``), where ``window`` holds the
    ``BLOCK + 6`` rows of ``[q, v]`` from 3 before the block's first row to 3 after its last.  The sums are
    there for a NaN only (a sum of values >= 0 is NaN exactly where one of them is): numpy's maximum is NaN
    where a value is, the compiled ``fmax`` ignores it."""
    row = _row(f, m)
    mapped = row.map("check_defects_rows", "serial", BLOCK, [row.n_in() - 1], [])
    window = ca.MX.sym("window", 2 * f, BLOCK + 2 * HALF)
    others = [ca.MX.sym(row.name_in(i), row.size1_in(i), BLOCK) for i in range(1, row.n_in() - 1)]
    sizes = ca.MX.sym("sizes", 2 * f)
    near = ca.vertcat(*(window[:, o : o + BLOCK] for o in range(WIDTH)))
    values = mapped(near, *others, sizes)
    total, largest = ca.sum2(values), values
    while largest.shape[1] > 1:  # the largest of each column, by halves
        half = largest.shape[1] // 2
        largest = ca.fmax(largest[:, :half], largest[:, half:])
    return ca.Function("check_defects_block", [window, *others, sizes], [ca.horzcat(largest, total)])


class _Pass:
    """The compiled pass of one size ``(f, m)``: its block, in machine code where cached or asked for."""

    def __init__(self, f: int, m: int):
        self.block = _block(f, m)
        self._buffers: dict = {}

    def buffer(self, jit):
        """``(buffer, evaluate)`` of the block as :class:`~servocon.results.along.Rows` runs its functions."""
        if jit is None and True in self._buffers:  # compiled since: machine code from now on
            jit = True
        if jit not in self._buffers:
            function = machine_code(self.block, jit)
            if jit == "auto" and function is self.block:  # compiling in the background: ask again next time
                return (function, *function.buffer())[1:]
            self._buffers[jit] = (function, *function.buffer())  # the function is kept alive with its buffer
        return self._buffers[jit][1:]


_PASSES: dict[tuple[int, int], _Pass] = {}


def _pass(f: int, m: int) -> _Pass:
    if (f, m) not in _PASSES:
        _PASSES[(f, m)] = _Pass(f, m)
    return _PASSES[(f, m)]


def _padded(x: np.ndarray, rows: int) -> np.ndarray:
    """``x`` with copies of its last row appended up to ``rows`` rows (the maxima do not change)."""
    return np.concatenate([x, np.repeat(x[-1:], rows - x.shape[0], axis=0)])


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
    rows = max(N, BLOCK)
    padded = np.zeros((rows + 2 * HALF, 2 * f))  # [q, v] with HALF rows of zeros before and after
    motion = padded[HALF : N + HALF]
    motion[:, :f], motion[:, f:] = Q, V
    if N < BLOCK:  # one block: the last row repeated (its neighbours are not read: the stencil does not serve it)
        padded[N + HALF : rows + HALF] = motion[-1]
    given = edge_derivatives(t, motion, grid)
    others = [grid.step, given] + [np.ascontiguousarray(x, dtype=float).reshape(N, -1) for x in (M, k, g, B, U)]
    if N < BLOCK:
        others = [_padded(x, BLOCK) for x in others]
    sizes = np.concatenate([position, velocity])
    buffer, evaluate = _pass(f, U.shape[1]).buffer(jit)
    buffer.set_arg(len(others) + 1, memoryview(sizes))
    # Whole blocks; the last one ends at row N and overlaps the one before (its rows are evaluated twice, to the
    # same numbers: the maxima do not change, and the sums only tell a NaN), so that no row is copied.
    starts = [*range(0, rows - BLOCK, BLOCK), rows - BLOCK]
    reduced = np.empty((len(starts), 2, DEFECT_TERMS * f))  # per block: the maxima and the sums, column-major
    for block, start in enumerate(starts):
        buffer.set_arg(0, memoryview(padded[start : start + BLOCK + 2 * HALF].reshape(-1)))
        for i, x in enumerate(others):
            buffer.set_arg(i + 1, memoryview(x[start : start + BLOCK].reshape(-1)))
        buffer.set_res(0, memoryview(reduced[block].reshape(-1)))
        evaluate()
    maxima = reduced[:, 0].max(axis=0)
    maxima[np.isnan(reduced[:, 1]).any(axis=0)] = np.nan  # numpy's maximum: NaN where a value is NaN
    names = ("defect", "terms", "kinematic", "diagonal", "rest", "noise")
    return {**dict(zip(names, maxima.reshape(DEFECT_TERMS, f), strict=True)), "position": position,
            "velocity": velocity}  # fmt: skip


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
