"""How the compiled loop scales its step equations: row and column scales (powers of two, so scaling is exact)
and the row order of the static-pivot LU, for one run (:func:`step_scales`) or a batch (:func:`batch_scales`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from servocon.solvers.newton import state_scale
from servocon.solvers.static_lu import static_pivots


@dataclass(frozen=True)
class StepScaling:
    """How the compiled loop scales its step equations and factorizes their Jacobian: row scales, column
    scales (``x = columns * xi``) and the row order of the static-pivot LU (:func:`step_scales`)."""

    rows: np.ndarray
    columns: np.ndarray
    pivots: tuple[int, ...] | None = None


def step_scales(J: np.ndarray, history: np.ndarray, pivots: bool = True) -> StepScaling:
    """Row scales (inverse row max-norms of the unscaled step Jacobian ``J`` at the first step), column
    scales (state magnitudes of ``history``) and, with ``pivots``, the static LU row order (partial pivoting
    on the scaled Jacobian; None where it has a non-finite entry)."""
    rows, columns, scaled = batch_scales(np.asarray(J, dtype=float)[None], np.asarray(history)[None])
    order = static_pivots(scaled[0]) if pivots and np.all(np.isfinite(scaled)) else None
    return StepScaling(rows[0], columns[0], order)


def batch_scales(J: np.ndarray, history: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rows, columns, scaled J)`` of :func:`step_scales` for each of ``S`` runs (``J``: ``S x n x n``,
    ``history``: ``S x depth x n``)."""
    rows = np.max(np.abs(J), axis=2)
    rows[rows == 0] = 1.0
    # Powers of two: scaling is then exact in floating point.
    rows = _power_of_two(1.0 / rows)
    columns = _power_of_two(np.array([state_scale(*h) for h in history]))
    return rows, columns, rows[:, :, None] * J * columns[:, None, :]


def _power_of_two(x: np.ndarray) -> np.ndarray:
    return np.exp2(np.round(np.log2(x)))
