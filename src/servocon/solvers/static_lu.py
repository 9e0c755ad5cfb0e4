"""LU factorization with a row order fixed in advance, unrolled into straight-line CasADi code.

A fresh Newton step of the compiled loop factorizes its step Jacobian; with a sparse LU whose row order
(partial pivoting on the Jacobian at the first step) is fixed when the loop is built, the factorization has
no index arithmetic and no branches, and CasADi compiles it to straight-line code.  No pivot is checked at
run time: callers test the result (backward error) and fall back to a pivoting solver.
"""

from __future__ import annotations

import json

import casadi as ca
import numpy as np

from servocon.symbolic.cache import MISSING, cached, package_digest
from servocon.symbolic.jit import processor

# The unrolled LU is used while a factorization, an inverse and two solves take at most this many
# multiply-adds (StaticLU.count); beyond, building the straight-line code (in Python, at every solve: it
# is part of the cache key) and compiling it cost more than it saves (serial-arm n = 10: 27,000).  Below it
# (the crane: n = 11, 52 nonzeros, 1,100) a fresh Newton step is several times faster than with the sparse
# QR, which refactorizes at every iteration (benchmarks/results.md).
LU_MAX_OPERATIONS = 5_000

_FACTORIZATIONS: dict[tuple, StaticLU | None] = {}


def _elimination(sparsity: ca.Sparsity, pivots) -> tuple[list[tuple[int, int, tuple[int, ...]]], int] | None:
    """Gaussian elimination of ``A[pivots, :]`` on index sets: ``(k, i, columns)`` for each row ``i``
    that pivot row ``k`` eliminates, with the columns ``j > k`` it updates, and the nonzeros of ``L`` and
    ``U``; None for a structurally zero pivot.  Both the operation count and the SX factorization of
    :class:`StaticLU` replay it."""
    n = sparsity.size1()
    pattern = [set() for _ in range(n)]
    for r, c in zip(*sparsity.get_triplet(), strict=True):
        pattern[r].add(c)
    rows = [set(pattern[r]) for r in pivots]
    schedule = []
    for k in range(n):
        if k not in rows[k]:
            return None
        right = tuple(sorted(j for j in rows[k] if j > k))
        for i in range(k + 1, n):
            if k in rows[i]:
                rows[i].discard(k)
                rows[i].update(right)
                schedule.append((k, i, right))
    return schedule, len(schedule) + sum(len(row) for row in rows)


class StaticLU:
    """LU factorization of matrices of one sparsity pattern with a fixed row order, as SX expressions.

    ``factor(A) -> F`` (the nonzeros of ``L`` and ``U`` of ``A[pivots, :]``, one vector), ``solve(F, b)``
    and ``inverse(F)``.  Elimination follows the sparsity, so the code has the operations of a sparse
    LU and no index arithmetic.  The row order is chosen once (see :func:`static_pivots`); no pivot is
    checked at run time: callers test the result (backward error) and fall back to a pivoting solver.
    """

    def __init__(self, sparsity: ca.Sparsity, pivots):
        elimination = _elimination(sparsity, pivots)
        if elimination is None:
            raise ValueError("structurally zero pivot for this row order")
        schedule, _ = elimination
        n = sparsity.size1()
        A = ca.SX.sym("A", sparsity)
        rows_of = [dict() for _ in range(n)]
        for r, c in zip(*sparsity.get_triplet(), strict=True):
            rows_of[r][c] = A[r, c]
        rows = [rows_of[r] for r in pivots]  # row k of the permuted matrix: {column: value}
        lower = [dict() for _ in range(n)]
        for k, i, right in schedule:
            factor = rows[i].pop(k) / rows[k][k]
            lower[i][k] = factor
            for j in right:
                rows[i][j] = rows[i][j] - factor * rows[k][j] if j in rows[i] else -factor * rows[k][j]
        self.n = n
        self._lower = [sorted(row) for row in lower]
        self._upper = [sorted(row) for row in rows]
        values = [lower[i][k] for i in range(n) for k in self._lower[i]]
        values += [rows[i][j] for i in range(n) for j in self._upper[i]]
        self.size = len(values)
        self._pivots = list(pivots)
        self.factor = ca.Function("lu_factor", [A], ca.cse([ca.vertcat(*values)]))
        F, b = ca.SX.sym("F", self.size), ca.SX.sym("b", n)
        self.solve = ca.Function("lu_solve", [F, b], ca.cse([self._substitute(F, b)]))
        self.inverse = ca.Function(
            "lu_inverse", [F], ca.cse([ca.horzcat(*(self._substitute(F, ca.DM.eye(n)[:, j]) for j in range(n)))])
        )

    def _entry(self):
        """The JSON data of the disk cache's entry: the index sets and the three functions, serialized; MISSING
        unless the functions read back serialize to the same text (then the blocks built on them have the same
        cache keys and round the same)."""
        functions = [f.serialize() for f in (self.factor, self.solve, self.inverse)]
        data = {"n": self.n, "lower": self._lower, "upper": self._upper, "pivots": self._pivots, "functions": functions}
        back = StaticLU._from_entry(data)
        exact = [f.serialize() for f in (back.factor, back.solve, back.inverse)] == functions
        return data if exact else MISSING

    @classmethod
    def _from_entry(cls, data: dict) -> StaticLU:
        """The factorization of :meth:`_entry`'s data; ValueError for data that is not one."""
        try:
            factor, solve, inverse = (ca.Function.deserialize(text) for text in data["functions"])
        except (RuntimeError, TypeError) as exc:  # not the text of a CasADi function
            raise ValueError(f"unreadable function: {exc}") from exc
        lu = cls.__new__(cls)
        lu.n, lu._lower, lu._upper, lu._pivots = data["n"], data["lower"], data["upper"], data["pivots"]
        lu.size = sum(len(row) for row in lu._lower) + sum(len(row) for row in lu._upper)
        lu.factor, lu.solve, lu.inverse = factor, solve, inverse
        names = [f.name() for f in (factor, solve, inverse)]
        if (
            names != ["lu_factor", "lu_solve", "lu_inverse"]
            or factor.nnz_out(0) != lu.size
            or solve.nnz_in(0) != lu.size
        ):
            raise ValueError("not the functions of this factorization")
        return lu

    def _substitute(self, F, b):
        n, position = self.n, 0
        lower = []
        for i in range(n):
            lower.append({k: F[position + t] for t, k in enumerate(self._lower[i])})
            position += len(self._lower[i])
        upper = []
        for i in range(n):
            upper.append({j: F[position + t] for t, j in enumerate(self._upper[i])})
            position += len(self._upper[i])
        y = [b[r] for r in self._pivots]
        for i in range(n):
            for k, factor in lower[i].items():
                y[i] = y[i] - factor * y[k]
        x = [None] * n
        for i in range(n - 1, -1, -1):
            total = y[i]
            for j, u in upper[i].items():
                if j != i:
                    total = total - u * x[j]
            x[i] = total / upper[i][i]
        return ca.vertcat(*x)

    @property
    def operations(self) -> int:
        return self.factor.n_instructions() + self.solve.n_instructions()

    @staticmethod
    def count(sparsity: ca.Sparsity, pivots) -> int | None:
        """Multiply-adds of one factorization, an inverse and two solves, from the sparsity alone;
        None for a structurally zero pivot."""
        elimination = _elimination(sparsity, pivots)
        if elimination is None:
            return None
        schedule, solve = elimination  # a solve takes one multiply-add per nonzero of L and U
        factor = sum(1 + len(right) for _, _, right in schedule)
        return factor + (sparsity.size1() + 2) * solve

    @classmethod
    def maybe(cls, sparsity: ca.Sparsity, pivots) -> StaticLU | None:
        """The LU, or None where it does not pay (too many operations: see LU_MAX_OPERATIONS) or this
        row order has a structurally zero pivot.  Built once per pattern and row order: building it is most
        of a warm solve's setup."""
        if pivots is None:
            return None
        key = (sparsity.size1(), tuple(sparsity.colind()), tuple(sparsity.row()), tuple(pivots))
        if key not in _FACTORIZATIONS:
            operations = cls.count(sparsity, pivots)
            usable = operations is not None and operations <= LU_MAX_OPERATIONS
            _FACTORIZATIONS[key] = _stored(sparsity, pivots) if usable else None
        return _FACTORIZATIONS[key]


def _stored(sparsity: ca.Sparsity, pivots) -> StaticLU:
    """:func:`_built`, or the same read back from the disk cache (building the SX expressions in Python is most
    of the setup of a warm solve in a new process).  The entry is keyed on the pattern, the row order,
    servocon's sources and CasADi's version."""
    pattern = [sparsity.size1(), sparsity.size2(), list(sparsity.colind()), list(sparsity.row()), list(pivots)]

    def decode(data):
        lu = StaticLU._from_entry(data)
        if lu.n != sparsity.size1() or tuple(lu._pivots) != tuple(pivots):
            raise ValueError("the factorization of another pattern")
        return lu

    return cached(
        "static-lu", [json.dumps(pattern), package_digest()], _built, StaticLU._entry, decode, sparsity, pivots
    )


def _built(sparsity: ca.Sparsity, pivots) -> StaticLU:
    """``StaticLU(sparsity, pivots)`` as its disk entry reads back.  A deserialized function computes what the
    original does (the same serialized text), but a block that calls it is another graph: every process uses
    the read-back form, whether it found the entry or built it, so that the compiled block of the same inputs
    (what its cache key is made of, :mod:`servocon.solvers.compiled`) is the same graph in all of them."""
    lu = StaticLU(sparsity, pivots)
    data = lu._entry()
    return lu if data is MISSING else StaticLU._from_entry(data)


# A process keeps the row orders of its first few matrices on disk (a solve's own and its defaults'); the rest are
# factored (a sweep then writes no entry per run).
KEPT_PER_PROCESS = 4
_kept_calls = 0


def static_pivots(J: np.ndarray) -> tuple[int, ...]:
    """The row order of LU with partial pivoting of ``J`` (``J[order] = L U``).  A process's first
    :data:`KEPT_PER_PROCESS` matrices have theirs read from the disk (:func:`kept_pivots`): the first solve
    of a warm ``servocon solve`` then imports no scipy.linalg (~0.3 s).  Later ones are factored (~20 us,
    scipy.linalg imported by then)."""
    global _kept_calls
    if _kept_calls < KEPT_PER_PROCESS:
        _kept_calls += 1
        return kept_pivots(J)
    return _partial_pivoting(np.ascontiguousarray(J, dtype=float))


def kept_pivots(J: np.ndarray) -> tuple[int, ...]:
    """:func:`static_pivots` of ``J``, kept on disk under the exact bits of ``J``, scipy's version and the
    processor (whose LAPACK kernels could break a near-tie of two pivots otherwise)."""
    import scipy  # the package alone (~10 ms), for its version, as the analysis's key reads it

    J = np.ascontiguousarray(J, dtype=float)
    n = J.shape[0]

    def decode(data) -> tuple[int, ...]:
        order = tuple(int(i) for i in data)
        if sorted(order) != list(range(n)):
            raise ValueError("not a row order of this matrix")
        return order

    parts = [repr(J.shape), J.tobytes().hex(), f"scipy {scipy.__version__}", processor()]
    return cached("pivots", parts, _partial_pivoting, list, decode, J)


def _partial_pivoting(J: np.ndarray) -> tuple[int, ...]:
    from scipy.linalg import lu_factor  # here: ~0.35 s to import, and a kept row order needs none of it

    _, swaps = lu_factor(J, check_finite=False)
    order = list(range(J.shape[0]))
    for i, j in enumerate(swaps):
        order[i], order[j] = order[j], order[i]
    return tuple(order)


# A fixed row order is kept for new data while the LU it gives grows the entries by at most this much (the
# growth factor max |U| / max |A| of partial pivoting is <= 2^(n-1) in theory and small in practice; beyond
# this the factors lose more digits than the Newton tests allow).
MAX_GROWTH = 1e6


def growth_factors(A: np.ndarray, pivots) -> np.ndarray:
    """``max |U| / max |A|`` of Gaussian elimination on each ``A[s][pivots, :]`` (``A``: ``S x n x n``) without
    further pivoting; inf for a zero or non-finite pivot.  Tells whether a row order chosen on other data still
    serves these matrices."""
    U = np.array(np.asarray(A, dtype=float)[:, list(pivots), :])
    scale = np.max(np.abs(U), axis=(1, 2))
    n = U.shape[1]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for k in range(n - 1):
            U[:, k + 1 :, k:] -= (U[:, k + 1 :, k] / U[:, k, k][:, None])[:, :, None] * U[:, k, None, k:]
        growth = np.max(np.abs(U), axis=(1, 2)) / scale
    growth[(U[:, n - 1, n - 1] == 0) | ~np.all(np.isfinite(U), axis=(1, 2))] = np.inf
    return np.where(np.isfinite(growth), growth, np.inf)


def growth_factor(A: np.ndarray, pivots) -> float:
    """:func:`growth_factors` of one matrix."""
    return float(growth_factors(np.asarray(A, dtype=float)[None], pivots)[0])
