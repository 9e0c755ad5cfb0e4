"""Scaled rank tests of ``M``, ``H`` and ``Y = H M^-1 B``, and control singularities along a motion.

A singular value compared with the largest one cannot see a 1 x 1 matrix
vanish: ``Y = 1e-16`` has "rank 1".  Here each matrix is measured against the
sizes of its factors instead, in units set by the physics of each row and
column:

* coordinates are scaled by their inertia, ``D = diag(M)^-1/2``, so that
  ``M^ = D M D`` has a unit diagonal (an angle and a length, a heavy and a
  light body become comparable);
* each output (row of ``H D``) and each input (column of ``D B``) is scaled
  to unit norm.

Then ``Y^ = H^ M^^-1 B^`` is ``Y`` with rescaled inputs and outputs (same
rank), and its singular values are divided by ``||H^|| ||M^^-1 B^||``
(Frobenius norms), a bound of the largest value ``Y^`` can have (it is
tighter and cheaper than ``||H^|| ||M^^-1|| ||B^||``).  The rounding error of
``Y^`` is about ``eps cond(M^)`` on that scale, so a threshold of
:data:`RANK_RTOL` leaves room for condition numbers up to ~1e6 and still sees
a true rank drop.
All functions take single matrices or stacks ``(N, rows, cols)``.

What solve() does with it (:func:`check_along`): every route is built on
``rank Y = p`` (``p = m`` for ODE 13) and, for DAEs (15)/(18), on
``det H_a != 0``; both are checked at the consistent start before integrating
and along the computed motion, and a violation raises
:class:`ControlSingularityError` with the time, the configuration and the
scaled singular value.  A ``Y`` that vanishes only at rest (the bob of a
hanging pendulum as output: ``Y ~ sin^2 phi``, so the analysis finds ``p = 1``
along the motion) is refused at ``t0``: the inputs do not act on the output
there at all, so no formulation determines them, and a solver that starts
anyway returns unbounded inputs.  The fix is another output point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from servocon.exceptions import ControlSingularityError

# Scaled singular values above this count for the rank (see the module docstring).
RANK_RTOL = 1e-9
# ... and along a computed motion, where the factors come from integrated states (a little noisier).
SINGULARITY_RTOL = 1e-8
# Singular value of Y at a solver failure, relative to its value at the start, below which the failure is
# attributed to a control singularity (Y -> singular makes the step equations singular before Y reaches 0).
NEAR_SINGULAR_RTOL = 0.1
# ... or when, extrapolated from the last two accepted points, it would reach zero within this fraction of
# the time elapsed since the start (the pointwise Newton of the derivative array fails earlier than BDF).
NEAR_SINGULAR_HORIZON = 0.05
# ... provided it has at least halved (a Y that merely oscillates fast is not a singularity).
HEADING_RTOL = 0.5
# Floor of a "dropped" singular value in a rank gap: rounding of a unit-scaled matrix.
GAP_FLOOR = np.finfo(float).eps


def _unit_columns(A: np.ndarray) -> np.ndarray:
    norms = np.linalg.norm(A, axis=-2, keepdims=True)
    return A / np.where(norms > 0, norms, 1.0)


def inertia_scales(M: np.ndarray) -> np.ndarray:
    """``diag(M)^-1/2`` (coordinates without inertia get 0: their rows and columns vanish)."""
    d = np.diagonal(M, axis1=-2, axis2=-1)
    return np.where(d > 0, 1.0 / np.sqrt(np.where(d > 0, d, 1.0)), 0.0)


def scaled_mass_eigenvalues(M: np.ndarray) -> np.ndarray:
    """Eigenvalues (ascending) of ``D M D``, ``D = diag(M)^-1/2``: 1 on average, 0 where M is singular."""
    D = inertia_scales(M)
    return np.linalg.eigvalsh(D[..., :, None] * M * D[..., None, :])


def scaled_output_jacobian(H: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``H D`` with unit rows: each output per unit of each coordinate's inertia-scaled motion."""
    return np.swapaxes(_unit_columns(np.swapaxes(H * inertia_scales(M)[..., None, :], -1, -2)), -1, -2)


def scaled_input_matrix(B: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``D B`` with unit columns."""
    return _unit_columns(inertia_scales(M)[..., :, None] * B)


@dataclass(frozen=True)
class DecouplingValues:
    """Scaled singular values of ``Y`` (descending) and the sign of ``det Y^`` (square ``Y`` only, else 0)."""

    singular_values: np.ndarray
    det_sign: np.ndarray


def decoupling_singular_values(H: np.ndarray, M: np.ndarray, B: np.ndarray) -> DecouplingValues:
    """Singular values of ``Y^ = H^ M^^-1 B^`` divided by ``||H^|| ||M^^-1 B^||`` (Frobenius norms; module
    docstring): at most 1, and rounding of ``Y^`` is ``eps cond(M^)`` of that.  Rows with non-finite
    entries (a diverged state) get NaN: they are no evidence of a singular Y."""
    D = inertia_scales(M)
    Ms = D[..., :, None] * M * D[..., None, :]
    Hs, Bs = scaled_output_jacobian(H, M), scaled_input_matrix(B, M)
    finite = np.all(np.isfinite(Ms), axis=(-2, -1)) & np.all(np.isfinite(Hs), axis=(-2, -1))
    finite &= np.all(np.isfinite(Bs), axis=(-2, -1))
    mask = finite[..., None, None]
    Ms, Hs, Bs = np.where(mask, Ms, np.eye(Ms.shape[-1])), np.where(mask, Hs, 0.0), np.where(mask, Bs, 0.0)
    try:
        X = np.linalg.solve(Ms, Bs)
    except np.linalg.LinAlgError:  # M exactly singular somewhere: least squares there
        X = np.linalg.pinv(Ms) @ Bs
    Y = Hs @ X
    scale = (np.linalg.norm(Hs, axis=(-2, -1)) * np.linalg.norm(X, axis=(-2, -1)))[..., None]
    values = np.linalg.svd(Y, compute_uv=False)
    s = np.where(scale > 0, values / np.where(scale > 0, scale, 1.0), 0.0)  # zero factors: Y = 0
    sign = np.sign(np.linalg.det(Y)) if Y.shape[-1] == Y.shape[-2] else np.zeros(Y.shape[:-2])
    return DecouplingValues(np.where(finite[..., None], s, np.nan), np.where(finite, sign, np.nan))


def numerical_rank(matrix: np.ndarray, rtol: float = RANK_RTOL, scale: float | None = None) -> int:
    """Rank by SVD: singular values above ``rtol * scale`` count, ``scale`` defaulting to ``sigma_max``.

    A default (relative) scale cannot see a 1 x 1 matrix vanish; give the size the matrix would have from
    its factors (see :mod:`servocon.analysis.singularity`, which does so for ``M``, ``H`` and ``Y``)."""
    matrix = np.atleast_2d(np.asarray(matrix, dtype=float))
    if matrix.size == 0:
        return 0
    s = np.linalg.svd(matrix, compute_uv=False)
    scale = s[0] if scale is None else scale
    if scale == 0:
        return 0
    return int(np.sum(s > rtol * scale))


def rank_from_values(s: np.ndarray, rtol: float = RANK_RTOL) -> tuple[int, float]:
    """``(rank, gap)`` from scaled singular values (descending, largest possible 1): the values above
    ``rtol`` count; the gap is the last kept value over the first dropped one (1 and :data:`GAP_FLOOR`
    stand in where there is none)."""
    s = np.asarray(s, dtype=float)
    rank = int(np.sum(s > rtol))
    kept = s[rank - 1] if rank else 1.0
    dropped = s[rank] if rank < s.size else 0.0
    return rank, float(kept / max(dropped, GAP_FLOOR))


def decoupling_rank(H: np.ndarray, M: np.ndarray, B: np.ndarray, rtol: float = RANK_RTOL) -> tuple[int, float]:
    """``(rank Y, gap)`` at one configuration (:func:`decoupling_singular_values`, :func:`rank_from_values`)."""
    return rank_from_values(decoupling_singular_values(H, M, B).singular_values, rtol)


def mass_matrix_rank(M: np.ndarray, rtol: float = RANK_RTOL) -> int:
    """Rank of ``M`` from the eigenvalues of ``D M D`` (whose largest is at least 1)."""
    e = scaled_mass_eigenvalues(M)
    return int(np.sum(e > rtol * max(float(e[-1]), 1.0))) if e.size else 0


def singular_crossing(t: np.ndarray, signed: np.ndarray, tol: float) -> tuple[int, float] | None:
    """``(i, t*)``: where the signed smallest singular value ``signed`` (sampled at ``t``) reaches zero
    between samples: a sign change between ``i`` and ``i + 1``, or a parabola through three samples
    around a local minimum of ``|signed|`` whose vertex reaches ``tol`` (a double root, ``Y ~ (t - t*)^2``,
    that no sample hits).  None if neither happens."""
    change = np.nonzero(signed[:-1] * signed[1:] < 0)[0]
    first = None
    if change.size:  # the linearly interpolated zero
        i = int(change[0])
        first = (i, float(t[i] - signed[i] * (t[i + 1] - t[i]) / (signed[i + 1] - signed[i])))
    a = np.abs(signed)
    i = np.nonzero((a[1:-1] <= a[:-2]) & (a[1:-1] <= a[2:]))[0] + 1  # local minima of |signed|
    if first is not None:
        i = i[i <= first[0]]
    # The parabola through (t[i-1], t[i], t[i+1]) by divided differences: p(x) = b + d1 x + d2 x^2, x = t - t[i].
    h1, h2 = t[i] - t[i - 1], t[i + 1] - t[i]
    b, left, right = signed[i], (signed[i] - signed[i - 1]) / h1, (signed[i + 1] - signed[i]) / h2
    d2 = (right - left) / (h1 + h2)
    with np.errstate(divide="ignore", invalid="ignore"):
        d1 = right - d2 * h2
        vertex = -d1 / (2 * d2)
        lowest = np.sign(b) * (b - d1**2 / (4 * d2))  # the vertex's value, positive on the samples' side
    # Opening towards zero, vertex between the outer samples, and reaching zero (or beyond: two zeros).
    hit = np.nonzero((d2 * b > 0) & (np.abs(vertex) <= h1 + h2) & (lowest <= tol))[0]
    if hit.size:
        j = i[hit[0]]
        return int(j), float(t[j] + vertex[hit[0]])
    return first


# Along a motion, the scaled singular values come from the scaled Y the compiled call evaluated with the model:
# closed forms for vectors and 2 x 2 matrices, LAPACK's SVD of that Y otherwise; each is within a few eps ||Y||
# of the singular value, as the SVD of decoupling_singular_values is.  Rows below this floor (and non-finite
# ones) are computed by decoupling_singular_values itself, so that every value near a threshold, and every
# value a message reports, is the one the check always computed.
SCREEN_FLOOR = 1e-6


def _two_by_two(a, b, c, d, index: int) -> np.ndarray:
    """Singular value ``index`` of the 2 x 2 matrices ``[[a, b], [c, d]]`` (arrays): the largest from the
    sums of squares, the smallest as ``|det|`` over the largest.  Square roots of sums of squares, not
    ``hypot`` (a third of the time, two roundings more).  Where the squares underflow both values are zero,
    and where they overflow the smallest is zero: such rows fall below :data:`SCREEN_FLOOR` and the caller
    computes them exactly, as every row near a threshold; an overflowing largest value is infinite, far from
    any threshold."""
    largest = 0.5 * (np.sqrt((a + d) ** 2 + (c - b) ** 2) + np.sqrt((a - d) ** 2 + (b + c) ** 2))
    if index == 0:
        return largest
    return np.abs(a * d - b * c) / np.where(largest > 0, largest, 1.0)


def _screened_values(A: np.ndarray, index: int) -> np.ndarray:
    """Singular value ``index`` (descending) of each ``A`` (``(N, r, c)``): a vector's norm, the 2 x 2 closed
    form, or LAPACK's SVD (NaN where ``A`` is not finite)."""
    r, c = A.shape[-2:]
    if min(r, c) == 1:
        return np.sqrt(np.einsum("nij,nij->n", A, A))
    if r == c == 2:
        return _two_by_two(A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1], index)
    s = np.full(len(A), np.nan)
    finite = np.isfinite(A).all(axis=(1, 2))
    s[finite] = np.linalg.svd(A[finite], compute_uv=False)[:, index]
    return s


def _determinant_signs(A: np.ndarray) -> np.ndarray:
    """``sign(det A)`` of square matrices ``(N, n, n)`` (closed forms for n <= 2)."""
    n = A.shape[-1]
    if n == 1:
        return np.sign(A[:, 0, 0])
    if n == 2:
        return np.sign(A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0])
    return np.sign(np.linalg.det(A))


def _along_values(H, M, B, decoupling: np.ndarray, p: int, signed: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """Scaled singular value ``p`` of ``Y`` at every row and, if ``signed``, the sign of ``det Y`` (0 for a
    non-square ``Y``), from the scaled ``Y`` evaluated with the model (``decoupling``, :mod:`servocon.results.along`);
    rows below :data:`SCREEN_FLOOR` (and any non-finite ones) as :func:`decoupling_singular_values` gives them."""
    s = _screened_values(decoupling, p - 1)
    sign = None
    if signed:
        square = decoupling.shape[-1] == decoupling.shape[-2]
        sign = _determinant_signs(decoupling) if square else np.zeros(len(s))
    exact = np.flatnonzero(~(s >= SCREEN_FLOOR))  # NaN included
    if exact.size:
        values = decoupling_singular_values(H[exact], M[exact], B[exact])
        s[exact] = values.singular_values[:, p - 1]
        if signed:
            sign[exact] = values.det_sign
    return s, sign


def _exact_value(H, M, B, i: int, p: int) -> float:
    """Singular value ``p`` at row ``i`` as :func:`decoupling_singular_values` gives it (for a message)."""
    return float(decoupling_singular_values(H[i : i + 1], M[i : i + 1], B[i : i + 1]).singular_values[0, p - 1])


def _partition_values(H: np.ndarray, actuated) -> np.ndarray:
    """Smallest singular value of ``H_a`` over ``||H||_F`` at every row (NaN where H is not finite)."""
    finite = np.all(np.isfinite(H), axis=(1, 2))  # diverged rows are no evidence of a singular H_a
    s = np.full(len(H), np.nan)
    Ha = H[finite][:, :, list(actuated)]
    s[finite] = np.linalg.svd(Ha, compute_uv=False)[:, -1] / np.maximum(np.linalg.norm(H[finite], axis=(1, 2)), 1e-300)
    return s


def _screened_partition_values(H: np.ndarray, actuated) -> np.ndarray:
    """:func:`_partition_values`, by the closed forms of 1 x 1 and 2 x 2 ``H_a`` where they are far from zero."""
    columns = list(actuated)
    if H.shape[1] != len(columns) or len(columns) > 2:
        return _partition_values(H, actuated)
    norm = np.maximum(np.sqrt(np.einsum("nij,nij->n", H, H)), 1e-300)
    if len(columns) == 1:
        s = np.abs(H[:, 0, columns[0]]) / norm
    else:  # the 2 x 2 closed form on views of H
        i, j = columns
        s = _two_by_two(H[:, 0, i], H[:, 0, j], H[:, 1, i], H[:, 1, j], 1) / norm
    exact = np.flatnonzero(~(s >= SCREEN_FLOOR))
    if exact.size:
        s[exact] = _partition_values(H[exact], actuated)
    return s


def check_along(problem, t, Q, H, M, B, p: int, actuated=(), rtol: float = SINGULARITY_RTOL, decoupling=None) -> None:
    """Raise :class:`ControlSingularityError` where, along ``(t, Q)``, ``rank Y`` falls below ``p`` (the
    rank the solution's structure is built on) or the ``H_a`` of the partition ``actuated`` is singular.
    ``decoupling``: the scaled ``Y`` at every row (:func:`servocon.results.along.scaled_decoupling`), where the caller
    evaluated it with the model; the rows far from singular are then measured in closed form, the others
    (and any message) as without it."""
    names = problem.model.coordinate_names
    if p > 0:
        signed = p == H.shape[1]  # full row rank needed: Y changes sign where it crosses a singularity
        if decoupling is None:
            values = decoupling_singular_values(H, M, B)
            s, sign = values.singular_values[:, p - 1], values.det_sign
        else:
            s, sign = _along_values(H, M, B, decoupling, p, signed)
        bad = np.nonzero(s <= rtol)[0]
        crossing = singular_crossing(t, sign * s, rtol) if signed else None
        if bad.size and (crossing is None or bad[0] <= crossing[0]):
            raise _decoupling_error(problem, t[bad[0]], Q[bad[0]], s[bad[0]], p)
        if crossing is not None:
            i, when = crossing
            value = s[i] if decoupling is None else _exact_value(H, M, B, i, p)
            raise _decoupling_error(problem, when, Q[i], value, p, between=(t[i], t[min(i + 1, len(t) - 1)]))
    if actuated:
        s = _partition_values(H, actuated) if decoupling is None else _screened_partition_values(H, actuated)
        bad = np.nonzero(s <= rtol)[0]
        if bad.size:
            i = bad[0]
            raise ControlSingularityError(
                f"H_a of the partition q_a = {[names[j] for j in actuated]} is singular at t = {t[i]:.6g} s "
                f"(q = {np.round(Q[i], 6).tolist()}; smallest singular value {s[i]:.2e} of ||H||_F): the outputs no "
                f"longer determine these coordinates. Give another partition (partition=[...])."
            )


def check_start(problem, p: int, t0: float, q0, actuated=()) -> None:
    """:func:`check_along` at the consistent start, before integrating: a Y that vanishes at rest (an output
    point at the centre of percussion of a hanging pendulum) is refused there, naming t0."""
    M, _, _, B = problem._dynamics(q0)
    H = problem.output_jacobian(q0)
    check_along(problem, np.array([t0]), np.array([q0]), H[None], M[None], B[None], p, actuated)


def _decoupling_error(problem, t, q, s, p, between=None) -> ControlSingularityError:
    where = (
        f"t = {t:.6g} s"
        if between is None
        else f"t = {t:.6g} s (between the samples {between[0]:.6g} and {between[1]:.6g} s)"
    )
    return ControlSingularityError(
        f"Y = H M^-1 B of '{problem.name}' becomes singular at {where}, q = {np.round(q, 6).tolist()}: its "
        f"singular value {p} has fallen to {s:.2e} of the size of its factors ||H|| ||M^-1 B|| (rank "
        f"{p} is needed). The inputs lose their action on the outputs there (a control singularity), and "
        f"the computed inputs would be unbounded. Choose another output point (one whose Y keeps its sign "
        f"along the motion, e.g. nearer the actuated coordinates), another trajectory, or change the design."
    )


def decoupling_value(problem, q: np.ndarray, p: int) -> float:
    """Singular value ``p`` of ``Y(q)``, scaled (:func:`decoupling_singular_values`)."""
    M, _, _, B = problem._dynamics(q)
    return float(decoupling_singular_values(problem.output_jacobian(q), M, B).singular_values[p - 1])


def explain_failure(problem, p: int, times, Q, stability: str, failure) -> None:
    """Raise :class:`ControlSingularityError` from ``failure``, a solver that started at ``times[0], Q[0]``
    and stopped after the accepted points ``times[1:], Q[1:]`` (the last one or two), when singular value
    ``p`` of ``Y`` is nearly gone there: below :data:`NEAR_SINGULAR_RTOL` of its value at the start, or heading
    for zero within
    :data:`NEAR_SINGULAR_HORIZON` of the time elapsed (linear extrapolation of the last two points).
    ``Y`` -> singular makes the step equations singular well before ``Y`` reaches zero."""
    if p == 0:
        return
    times, Q = np.atleast_1d(np.asarray(times, dtype=float)), np.atleast_2d(Q)
    values = [decoupling_value(problem, q, p) for q in Q[1:][-2:]]
    now, start = values[-1], decoupling_value(problem, Q[0], p)
    ratio = now / max(start, np.finfo(float).tiny)
    heading = False
    if len(values) == 2 and values[0] > now:
        to_zero = now * (times[-1] - times[-2]) / (values[0] - now)
        heading = to_zero <= NEAR_SINGULAR_HORIZON * (times[-1] - times[0])
    if ratio < NEAR_SINGULAR_RTOL or now <= SINGULARITY_RTOL or (heading and ratio < HEADING_RTOL):
        raise ControlSingularityError(
            f"Y = H M^-1 B becomes singular at t = {times[-1]:.6g} s (its singular value {p} has fallen to "
            f"{ratio:.1e} of its initial value, {now:.1e} of the size of its factors, at "
            f"q = {np.round(Q[-1], 6).tolist()}): the inputs lose their direct action on the outputs and the "
            f"realization changes. This is where the internal dynamics has carried the system (see the "
            f"analysis: internal dynamics {stability}); "
            + (
                "formulation='stable-inversion' gives the bounded, non-causal inverse that keeps it near rest, or "
                if stability == "unstable"
                else ""
            )
            + "choose another output point, or change the design, so "
            f"that Y keeps its sign along the motion. [{failure}]"
        ) from failure
