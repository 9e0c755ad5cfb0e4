"""What the independent check knows of a grid before it looks at a result: the grid's smooth pieces, the sizes
of the prescribed motion, and the check's own differentiation error.

All of it depends on the trajectory followed, the grid ``t``, the prescribed motion there and the problem's
internal oscillation, not on the returned ``q, v, u``: it is computed once per grid and kept with the problem
(:class:`GridReference`), so that repeated solves on one grid (a warm call, a plan run again) do not redo it.
A kept entry is used only where the grid and the prescribed motion are equal, value for value, to those it was
computed from: it gives the numbers a fresh computation gives.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from servocon.verification.differences import derivative
from servocon.verification.plant import uniform_grid
from servocon.verification.scales import column_max, envelope, maneuver_reference, output_scales
from servocon.verification.simulation_check import grid_pieces
from servocon.verification.tolerances import free_oscillation, oscillation_rate, trajectory_rate

REFERENCE_LEVELS = 3  # y~ .. y~'' are differentiated: the states of a flat problem are built from such levels
# The check's own error is estimated by differentiating the prescribed motion y~, y~', y~'' (known exactly) the
# same way, on the same pieces, and taken as this multiple of the largest relative error found.  It is not
# estimated from the returned data: noise in a wrong result would loosen its own tolerance.
SPLINE_ERROR_FACTOR = 10.0
GRIDS_KEPT = 4  # grids kept per problem (a solve, its plan's runs, a shorter run beside them)


def check_levels(index: int) -> int:
    """The levels of y~ that differentiating ``(q, v)`` stands for: ``v`` is built from y~ .. ``y~^(index - 2)``
    (at most :data:`REFERENCE_LEVELS`).  A level beyond would charge the check with a jump it never meets: the
    third derivative of a smoothness-2 move (all a pointwise solve of index 3 needs) jumps at the ends."""
    return min(REFERENCE_LEVELS, max(index - 1, 1))


def check_error(t: np.ndarray, pieces: list[slice], reference: np.ndarray, scales=None, levels=REFERENCE_LEVELS):
    """The differentiation's own relative error on this grid: the largest ``|D y~^(j) - y~^(j+1)|`` over
    ``max |y~^(j+1)|`` for ``j < levels`` (:func:`check_levels`), times ``SPLINE_ERROR_FACTOR`` (``reference``:
    y~ and its derivatives up to ``REFERENCE_LEVELS`` on the grid; ``scales``: y~ and its derivatives over the
    whole maneuver, whose maxima are the sizes, where the run sees only a part of it)."""
    exact = np.concatenate(list(reference[1 : levels + 1]), axis=1)
    scale = column_max(np.abs(exact))
    if scales is not None:
        scale = np.maximum(scale, column_max(np.abs(np.concatenate(list(scales[1 : levels + 1]), axis=1))))
    moving = scale > 0
    if not np.any(moving):
        return 0.0  # before differentiating: nothing moves (a model without an internal oscillation)
    estimate = derivative(t, np.concatenate(list(reference[:levels]), axis=1), pieces)
    # max over rows of |error| / scale = (max over rows of |error|) / scale: the division is monotone.
    error = np.max(column_max(np.abs(estimate - exact))[moving] / scale[moving])
    return SPLINE_ERROR_FACTOR * float(error)


@dataclass(frozen=True)
class GridReference:
    """The check's view of one grid ``t`` of a problem: its ``pieces`` (:func:`grid_pieces`), the prescribed
    motion's ``scales`` (:func:`maneuver_reference`) and ``rate`` (:func:`trajectory_rate`), the
    differentiation's ``check_error`` (:func:`check_error`, on y~ and on the internal oscillation), whether each
    piece and the whole grid are ``uniform`` (:func:`uniform_grid`), its smallest and largest steps ``min_step``
    and ``max_step``, the outputs' ``output_scales`` (:func:`~servocon.verification.scales.output_scales` of the
    ``scales``) and the RK4 check's ``schedules`` (filled as the simulation asks), with the ``trajectory``,
    ``t`` and ``reference`` (y~ and its derivatives on ``t``) they were computed from."""

    trajectory: object
    t: np.ndarray
    reference: np.ndarray
    pieces: list[slice]
    scales: tuple
    rate: float
    check_error: float
    uniform: tuple[bool, ...]
    whole_uniform: bool
    min_step: float
    max_step: float
    output_scales: tuple  # output_scales(*scales): the position and velocity scales of the outputs
    schedules: dict = field(default_factory=dict)  # the RK4 check's steps on spans of the grid


def _computed(trajectory, t, reference, analysis, levels: int, jit) -> GridReference:
    pieces = grid_pieces(t, list(trajectory.kinks))
    uniform = tuple(uniform_grid(t[piece]) for piece in pieces)
    scales = maneuver_reference(trajectory, t, REFERENCE_LEVELS, reference, jit)
    # The coordinates also carry the internal dynamics' own oscillation, which y~ does not: the check's error on
    # it counts too (on an adaptive grid with steps of 0.1 s it is the larger one).  Both in one differentiation,
    # side by side: the largest error over the columns is the larger of the two.
    oscillation = free_oscillation(t, analysis, REFERENCE_LEVELS)
    error = check_error(
        t,
        pieces,
        np.concatenate([reference, oscillation], axis=2),
        np.concatenate([scales[0], envelope(oscillation)], axis=2),  # an oscillation's sizes are its own
        levels,
    )
    steps = np.diff(t)
    outputs = output_scales(*scales)
    for scale in outputs:  # shared by every check on this grid
        scale.setflags(write=False)
    return GridReference(
        trajectory,
        t.copy(),
        reference.copy(order="K"),  # in the caller's memory order: the next comparison runs along memory
        pieces,
        scales,
        trajectory_rate(reference),
        error,
        uniform,
        uniform_grid(t),
        float(np.min(steps)),  # as the noise floor asks it (a grid of one point has none: ValueError)
        float(np.max(steps)),  # as the bounds and the simulation ask it
        outputs,
    )


def grid_reference(problem, t: np.ndarray, reference: np.ndarray, analysis, jit=None) -> GridReference:
    """The :class:`GridReference` of ``problem``'s trajectory on ``t`` with the prescribed motion ``reference``
    there: kept with the problem (the last :data:`GRIDS_KEPT` grids), recomputed where the grid or the
    prescribed motion differ in any value from the kept one's.  ``jit``: how the maneuver's samples are
    evaluated (:func:`maneuver_reference`)."""
    trajectory, levels = problem.trajectory, check_levels(analysis.index)
    if t.size < 2 or getattr(problem, "data_cache", None) is None:  # nothing worth keeping, or nowhere to keep it
        return _computed(trajectory, t, reference, analysis, levels, jit)
    w = oscillation_rate(analysis)
    key = ("verification grid", id(trajectory), t.size, float(t[0]), float(t[-1]), levels, w, bool(jit))
    kept = problem.data_cache.get(
        key, lambda: _computed(trajectory, t, reference, analysis, levels, jit), keep=GRIDS_KEPT
    )
    same = (
        kept.trajectory is trajectory
        and np.array_equal(kept.t, t)
        and kept.reference.shape == reference.shape
        and np.array_equal(kept.reference, reference)
    )
    return kept if same else _computed(trajectory, t, reference, analysis, levels, jit)
