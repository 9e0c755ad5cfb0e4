"""The points of a sweep: a full grid or seeded samples over named quantities, and what each name sets.

A name is a model parameter (``kappa``, ``mL``) or a datum of the problem's maneuver.  Of a rest-to-rest maneuver:
``tau`` (its duration), ``start_<output>`` or ``end_<output>`` (an end point of an output, e.g. ``end_x``).  Of a
path through waypoints: ``t@<i>`` (the time of waypoint ``i``, 0 the first) and ``<output>@<i>`` (its coordinate,
e.g. ``z@2``); ``@`` is in no parameter's or output's name, so these cannot be confused with one.  Points are
numbered in a fixed order (the grid's first name varies slowest, as :func:`itertools.product`), so that a
sweep cut into chunks gives the same table whatever ran the chunks, and a partial table can be resumed.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from servocon.checks import is_real, real_vector
from servocon.exceptions import OptionError, ResourceLimitError
from servocon.model.trajectory import RestToRest
from servocon.model.waypoints import Waypoints

TRAJECTORY_NAMES = ("tau",)  # and start_<output>, end_<output>
DESIGNS = ("lhs", "random")
# The most points one sweep call computes: its rows are kept in memory as Python records until the table is
# written, and a million solves are already days of work on one core; a larger study is several sweeps.
MAX_POINTS = 1_000_000
# The most memory the points and the rows of one sweep may take, and what a cell costs as a Python record
# (a boxed float and its dictionary slot, ~100 bytes, rounded up for the text of an error).
MAX_TABLE_BYTES = 2 * 2**30
BYTES_PER_CELL = 128
# Metric and status columns of a typical table (the defaults with two inputs), for the check before the
# metrics are known to the caller.
TYPICAL_COLUMNS = 8


def grid_points(grid: dict, duplicates: bool = False) -> tuple[list[str], np.ndarray]:
    """``(names, values)`` of the full grid: ``values[i]`` is point ``i``; ``grid`` maps names to sequences of
    real, finite numbers (a value repeated within one name only with ``duplicates=True``)."""
    if not isinstance(grid, dict) or not grid:
        raise OptionError("grid must be a dict of names and values, e.g. {'kappa': [0.3, 0.5]}.")
    names = _names(grid)
    sizes = [_size(name, grid[name]) for name in names]
    check_size(math.prod(sizes), len(names))
    axes = [_axis(name, grid[name], duplicates) for name in names]
    return names, np.array(list(itertools.product(*axes)), dtype=float).reshape(-1, len(names))


def check_size(points: int, names: int, columns: int = TYPICAL_COLUMNS) -> None:
    """Refuse a sweep of more than :data:`MAX_POINTS` points, or whose table would need more than
    :data:`MAX_TABLE_BYTES`, before anything is allocated."""
    cells = points * (1 + names + columns)
    if points > MAX_POINTS or cells * BYTES_PER_CELL > MAX_TABLE_BYTES:
        raise ResourceLimitError(
            f"This sweep has {points:,} points; servocon sweeps at most {MAX_POINTS:,} points (a table of at "
            f"most {MAX_TABLE_BYTES / 2**30:g} GiB) in one call, and this one would need about "
            f"{cells * BYTES_PER_CELL / 2**30:.3g} GiB. Use fewer values, or cut the study into several sweeps "
            "(each a range of one name, each with its own out=... file)."
        )


def _names(mapping: dict) -> list[str]:
    names = list(mapping)
    for name in names:
        if not isinstance(name, str) or not name:
            raise OptionError(f"A swept name must be a non-empty string (a parameter or maneuver datum), got {name!r}.")
    return names


def _size(name: str, values) -> int:
    """The number of values of ``grid[name]``, without converting them (a range or an array of any size)."""
    if isinstance(values, str | bytes | dict) or not hasattr(values, "__len__"):
        if is_real(values):
            return 1
        kind = type(values).__name__
        raise OptionError(f"grid['{name}'] must be a sequence of real numbers, got {values!r} ({kind}).")
    if isinstance(values, np.ndarray) and values.ndim == 0:
        return 1
    if isinstance(values, np.ndarray) and values.ndim > 1:
        raise OptionError(f"grid['{name}'] must be one-dimensional, got an array of shape {values.shape}.")
    return len(values)


def _axis(name: str, values, duplicates: bool) -> np.ndarray:
    listed = values if hasattr(values, "__len__") and np.ndim(values) > 0 else [values]
    axis = real_vector(f"grid['{name}']", listed, None, OptionError, flat=True)  # a nested list is no axis
    if axis.size == 0:
        raise OptionError(f"grid['{name}'] must be a non-empty sequence of finite numbers.")
    if not duplicates:
        unique, counts = np.unique(axis, return_counts=True)
        if np.any(counts > 1):
            raise OptionError(
                f"grid['{name}'] repeats {', '.join(f'{v:g}' for v in unique[counts > 1])}: every repeat solves the "
                "same points again. Remove the repeats, or pass duplicates=True where they are meant."
            )
    return axis


def sample_points(ranges: dict, count: int, seed: int, design: str = "lhs") -> tuple[list[str], np.ndarray]:
    """``count`` points in the box ``ranges`` (names to ``(low, high)``): a Latin hypercube (scipy.stats.qmc)
    or independent uniform draws, reproducible from ``seed``."""
    if design not in DESIGNS:
        raise OptionError(f"design must be one of {', '.join(DESIGNS)}, got {design!r}.")
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
        raise OptionError(f"samples must be a positive number of points, got {count!r}.")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise OptionError(f"seed must be a non-negative whole number, got {seed!r}.")
    if not isinstance(ranges, dict) or not ranges:
        raise OptionError("samples need ranges: a dict of names and (low, high), e.g. {'tau': (1.5, 4.0)}.")
    names = _names(ranges)
    check_size(int(count), len(names))
    low, high = np.zeros(len(names)), np.zeros(len(names))
    for i, name in enumerate(names):
        try:
            bounds = real_vector(f"the range of '{name}'", ranges[name], 2, OptionError)
        except OptionError as error:
            raise OptionError(f"{error} Give (low, high) with low <= high.") from None
        if bounds[1] < bounds[0]:
            raise OptionError(f"the range of '{name}' must be (low, high) with low <= high, got {ranges[name]!r}.")
        low[i], high[i] = bounds[0], bounds[1]
    if design == "lhs":
        from scipy.stats import qmc

        unit = qmc.LatinHypercube(d=len(names), seed=np.random.default_rng(seed)).random(count)
    else:
        unit = np.random.default_rng(seed).random((count, len(names)))
    return names, low + unit * (high - low)


def check_names(problem, names: list[str]) -> None:
    """Every name must set something, and mean one thing only."""
    parameters = set(problem.parameters)
    maneuver = maneuver_names(problem)
    for name in names:
        if name in parameters and name in maneuver:
            raise OptionError(f"'{name}' is both a parameter of '{problem.name}' and a datum of its maneuver.")
        if name not in parameters and name not in maneuver:
            raise OptionError(
                f"'{name}' is not a parameter of '{problem.name}' nor a datum of its maneuver. Sweep one of: "
                f"{', '.join(sorted(parameters))}; or {', '.join(sorted(maneuver))}."
            )
    trajectory = _prescribed(problem)
    if any(name in maneuver for name in names) and not isinstance(trajectory, RestToRest | Waypoints):
        raise OptionError(
            f"'{problem.name}' has a {type(trajectory).__name__} trajectory: only a RestToRest maneuver (tau, "
            "start_<output>, end_<output>) and a Waypoints path (t@<i>, <output>@<i>) have data a sweep can "
            "change."
        )


def _prescribed(problem):
    """The maneuver the user gave: a constrained problem's trajectory holds its constraints c(q) = 0 after it
    (:class:`servocon.model.held_constraints.HeldConstraints`)."""
    return getattr(problem.trajectory, "prescribed", problem.trajectory)


def maneuver_names(problem) -> set[str]:
    """The names of the maneuver's data: a Waypoints path's times and coordinates, else the rest-to-rest
    maneuver's."""
    trajectory = _prescribed(problem)
    held = getattr(problem.trajectory, "n_constraints", 0)  # a constrained problem's outputs c(q) = 0: not swept
    outputs = problem.output_names[: len(problem.output_names) - held]
    if isinstance(trajectory, Waypoints):
        indices = range(len(trajectory.times))
        return {*(f"t@{i}" for i in indices), *(f"{y}@{i}" for y in outputs for i in indices)}
    return {*TRAJECTORY_NAMES, *(f"start_{y}" for y in outputs), *(f"end_{y}" for y in outputs)}


def point_data(problem, names: list[str], values) -> tuple[dict, object]:
    """``(parameters, trajectory)`` of one point: the parameter values it sets and its maneuver (None where
    the point keeps the problem's)."""
    parameters, changes = {}, {}
    for name, value in zip(names, values, strict=True):
        (parameters if name in problem.parameters else changes)[name] = float(value)
    if not changes:
        return parameters, None
    nominal = _prescribed(problem)
    smoothness = "auto" if nominal.auto_smoothness else nominal.smoothness
    if isinstance(nominal, Waypoints):
        times, points = nominal.times.copy(), nominal.points.copy()
        for name, value in changes.items():
            label, _, index = name.rpartition("@")
            if label == "t":
                times[int(index)] = value
            else:
                points[int(index), problem.output_names.index(label)] = value
        # Times that no longer increase are the Waypoints' own TrajectoryError: that point fails, with the reason.
        return parameters, Waypoints(times, points, stops=list(nominal.stops), smoothness=smoothness)
    start, end = np.array(nominal.start, dtype=float), np.array(nominal.end, dtype=float)
    for i, output in enumerate(problem.output_names[: nominal.n_outputs]):
        start[i] = changes.get(f"start_{output}", start[i])
        end[i] = changes.get(f"end_{output}", end[i])
    duration = changes.get("tau", nominal.duration)
    return parameters, RestToRest(start, end, duration, t0=nominal.t_start, smoothness=smoothness)
