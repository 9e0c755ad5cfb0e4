"""The sizes the independent check measures defects against, each in the units of its own coordinate or output:
the largest magnitude of a column, the floors for coordinates and outputs that do not move, and the sizes of the
prescribed motion over the whole maneuver."""

from __future__ import annotations

import numpy as np

from servocon.results.postprocess import prescribed_motion

# Units-free floor of a per-coordinate scale, relative to the largest scale of its kind: a coordinate that does
# not move (or feels no force) would otherwise divide by zero.  Mixing units here is only a floor.
SCALE_FLOOR = 1e-3
# Floor of the per-coordinate scales of the equations of motion, relative to the largest in mass-normalised
# coordinates (see mass_weighted_scales): a coordinate with terms below a tenth of the largest is measured
# against that tenth.
MASS_WEIGHTED_FLOOR = 0.1
# Points at which the whole maneuver is sampled for the sizes of y~ and its derivatives (the peaks of a
# rest-to-rest polynomial are broad: 257 points find them to a fraction of a percent).
MANEUVER_SAMPLES = 257


TINY = np.finfo(float).tiny  # the smallest normal number (np.finfo is a lookup per call)
# Rows folded into one row of a column maximum's wide view (see column_max).
WIDE_ROWS = 64


def column_max(x: np.ndarray) -> np.ndarray:
    """``np.max(x, axis=0)`` (the same numbers: a maximum does not round, and a NaN is kept).  numpy's
    reduction over the rows of a narrow array costs about ten times a reduction along contiguous memory: a
    contiguous ``x`` of ``c`` columns is reduced as ``WIDE_ROWS * c`` columns (each ``WIDE_ROWS``-th row side by
    side), then over those ``WIDE_ROWS`` rows; another over a transposed copy."""
    x = np.asarray(x)
    n = x.shape[0]
    flat = x.reshape(n, -1)
    if flat.flags.c_contiguous and n >= 2 * WIDE_ROWS:
        whole = n - n % WIDE_ROWS
        wide = flat[:whole].reshape(whole // WIDE_ROWS, -1).max(axis=0)
        largest = wide.reshape(WIDE_ROWS, -1).max(axis=0)
        if whole < n:
            largest = np.maximum(largest, flat[whole:].max(axis=0))
        return largest.reshape(x.shape[1:])
    return np.ascontiguousarray(flat.T).max(axis=1).reshape(x.shape[1:])


def scales(values: np.ndarray) -> np.ndarray:
    """Per-column maximum magnitude, floored at ``SCALE_FLOOR`` of the largest (and at the smallest normal)."""
    scale = column_max(np.abs(values))
    return np.maximum(scale, max(SCALE_FLOOR * float(scale.max(initial=0.0)), TINY))


def mass_weighted_scales(
    force: np.ndarray, velocity: np.ndarray, diagonal: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-coordinate force and velocity scales from the largest ``force`` (the size of the terms of each
    equation), ``velocity`` (``|v_j|``) and ``diagonal`` (``|M_jj|``) over a run, floored at
    ``MASS_WEIGHTED_FLOOR`` of the largest in mass-normalised coordinates (force_j / sqrt(M_jj), velocity_j
    sqrt(M_jj): one unit for every coordinate).  A coordinate that barely moves (one the inputs do not excite)
    would otherwise measure the others' truncation errors against its own near-zero terms."""
    root = np.sqrt(diagonal)
    tiny = TINY
    force_floor = MASS_WEIGHTED_FLOOR * root * np.max(force / np.maximum(root, tiny), initial=0.0)
    velocity_floor = MASS_WEIGHTED_FLOOR * np.max(velocity * root, initial=0.0) / np.maximum(root, tiny)
    return np.maximum(np.maximum(force, force_floor), tiny), np.maximum(np.maximum(velocity, velocity_floor), tiny)


def rest_floors(size: np.ndarray, inertia: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Floors of the velocity and force scales for coordinates that do not move (a maneuver from a rest to
    the same rest, a coordinate the inputs do not excite, or the first steps of a very short run): the speed
    that moves a coordinate by ``SCALE_FLOOR`` of its size over the maneuver, ``SCALE_FLOOR |q| / tau``, and
    the inertia of that motion, ``SCALE_FLOOR |M| |q| / tau^2``.  ``size``: the largest ``|q_j|``; ``inertia``:
    the largest ``(|M| size)_j``, over the run.  Each is in the coordinate's own units; without them a velocity
    of zero is its own scale and the rounding of ``q'`` divides by the smallest normal number."""
    duration = duration if np.isfinite(duration) and duration > 0 else 1.0
    velocity = SCALE_FLOOR * size / duration
    force = SCALE_FLOOR * inertia / duration**2
    return force, velocity


def output_scales(reference: np.ndarray, duration: float | None = None, held: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The range of ``y~`` and the largest ``|y~'|`` of each output (floored like the other scales).  An output
    at rest (beside moving ones, or in a maneuver that does not move) is measured against its own size: its
    position scale is ``max |y~|``, its velocity scale at least that over the maneuver's ``duration`` (not a
    thousandth of another output's speed, in another output's units).  The last ``held`` outputs are passive
    constraints ``c(q) = 0`` (:class:`servocon.model.held_constraints.HeldConstraints`), zero by definition: they
    are measured against the largest scales of the other outputs, the size of the motion that could move them
    (their own size, zero, would leave them a thousandth of that)."""
    transposed = np.ascontiguousarray(reference[0].T)  # reductions along contiguous rows (see column_max)
    position = np.ptp(transposed, axis=1)
    position = np.where(position > 0, position, np.max(np.abs(transposed), axis=1))
    floor = max(SCALE_FLOOR * float(position.max(initial=0.0)), TINY)
    position = np.maximum(position, floor)
    velocity = scales(reference[1])
    if duration is not None and np.isfinite(duration) and duration > 0:
        velocity = np.maximum(velocity, position / duration)
    if 0 < held < position.size:
        position[-held:], velocity[-held:] = position[:-held].max(), velocity[:-held].max()
    return position, velocity


def envelope(values: np.ndarray) -> np.ndarray:
    """``(levels, 2, m)``: the smallest and the largest value of each level and column of ``values`` (``(levels,
    N, m)``).  Its largest magnitudes, ranges and maxima are those of ``values`` itself (the same numbers): the
    check's sizes need no more of the motion."""
    flat = np.ascontiguousarray(values.transpose(0, 2, 1))  # reductions along contiguous memory (see column_max)
    return np.stack([flat.min(axis=2), flat.max(axis=2)], axis=1)


def maneuver_reference(trajectory, t: np.ndarray, levels: int, on_grid: np.ndarray | None = None, jit=None):
    """``(envelope of y~ and its derivatives up to levels, duration, held)`` over the whole maneuver and the grid ``t``
    (:func:`envelope`), for the scales of the check: a run that covers only part of the maneuver (a very short
    one) or only its rests must be measured against the sizes of the motion, not against the few micrometres its
    window sees; ``held``: the passive constraints among the outputs, the trajectory's last components.
    ``on_grid``: y~ and its derivatives (at least ``levels``) at ``t`` where the caller has them
    (only the samples of the maneuver are evaluated then, in machine code where ``jit``:
    :func:`~servocon.results.postprocess.prescribed_motion`)."""
    held = getattr(trajectory, "n_constraints", 0)
    start, end = float(trajectory.t_start), float(trajectory.t_end)
    duration = end - start if end > start else float(t[-1] - t[0])
    if on_grid is None:
        times = np.concatenate([np.linspace(start, end, MANEUVER_SAMPLES), t]) if end > start else t
        return envelope(trajectory.derivatives(times, levels)), duration, held
    grid = envelope(on_grid[: levels + 1])
    if not end > start:
        return grid, duration, held
    samples = envelope(prescribed_motion(trajectory, np.linspace(start, end, MANEUVER_SAMPLES), levels, jit))
    bounds = np.stack([np.minimum(grid[:, 0], samples[:, 0]), np.maximum(grid[:, 1], samples[:, 1])], axis=1)
    return bounds, duration, held
