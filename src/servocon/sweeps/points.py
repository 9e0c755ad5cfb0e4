"""The points of a sweep: a full grid or seeded samples over named quantities, and what each name sets.

A name is a model parameter (``kappa``, ``mL``) or a datum of the problem's rest-to-rest maneuver: ``tau`` (its
duration), ``start_<output>`` or ``end_<output>`` (an end point of an output, e.g. ``end_x``).  Points are
numbered in a fixed order (the grid's first name varies slowest, as :func:`itertools.product`), so that a
sweep cut into chunks gives the same table whatever ran the chunks, and a partial table can be resumed.
"""

from __future__ import annotations

import itertools

import numpy as np

from servocon.exceptions import OptionError
from servocon.model.trajectory import RestToRest

TRAJECTORY_NAMES = ("tau",)  # and start_<output>, end_<output>
DESIGNS = ("lhs", "random")


def grid_points(grid: dict) -> tuple[list[str], np.ndarray]:
    """``(names, values)`` of the full grid: ``values[i]`` is point ``i``; ``grid`` maps names to sequences."""
    if not isinstance(grid, dict) or not grid:
        raise OptionError("grid must be a dict of names and values, e.g. {'kappa': [0.3, 0.5]}.")
    names = list(grid)
    axes = []
    for name in names:
        values = np.atleast_1d(np.asarray(grid[name], dtype=float))
        if values.ndim != 1 or values.size == 0 or not np.all(np.isfinite(values)):
            raise OptionError(f"grid['{name}'] must be a non-empty sequence of finite numbers.")
        axes.append(values)
    return names, np.array(list(itertools.product(*axes)), dtype=float).reshape(-1, len(names))


def sample_points(ranges: dict, count: int, seed: int, design: str = "lhs") -> tuple[list[str], np.ndarray]:
    """``count`` points in the box ``ranges`` (names to ``(low, high)``): a Latin hypercube (scipy.stats.qmc)
    or independent uniform draws, reproducible from ``seed``."""
    if design not in DESIGNS:
        raise OptionError(f"design must be one of {', '.join(DESIGNS)}, got {design!r}.")
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
        raise OptionError(f"samples must be a positive number of points, got {count!r}.")
    if not isinstance(ranges, dict) or not ranges:
        raise OptionError("samples need ranges: a dict of names and (low, high), e.g. {'tau': (1.5, 4.0)}.")
    names = list(ranges)
    low, high = np.zeros(len(names)), np.zeros(len(names))
    for i, name in enumerate(names):
        bounds = np.asarray(ranges[name], dtype=float).ravel()
        if bounds.size < 2 or not np.all(np.isfinite(bounds[:2])) or bounds[1] < bounds[0]:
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
    if any(name in maneuver for name in names) and not isinstance(problem.trajectory, RestToRest):
        raise OptionError(
            f"'{problem.name}' has a {type(problem.trajectory).__name__} trajectory: only a RestToRest maneuver "
            "has the data tau, start_<output>, end_<output> that a sweep can change."
        )


def maneuver_names(problem) -> set[str]:
    outputs = problem.output_names
    return {*TRAJECTORY_NAMES, *(f"start_{y}" for y in outputs), *(f"end_{y}" for y in outputs)}


def point_data(problem, names: list[str], values) -> tuple[dict, object]:
    """``(parameters, trajectory)`` of one point: the parameter values it sets and its maneuver (None where
    the point keeps the problem's)."""
    parameters, changes = {}, {}
    for name, value in zip(names, values, strict=True):
        (parameters if name in problem.parameters else changes)[name] = float(value)
    if not changes:
        return parameters, None
    nominal = problem.trajectory
    start, end = np.array(nominal.start, dtype=float), np.array(nominal.end, dtype=float)
    for i, output in enumerate(problem.output_names):
        start[i] = changes.get(f"start_{output}", start[i])
        end[i] = changes.get(f"end_{output}", end[i])
    duration = changes.get("tau", nominal.duration)
    smoothness = "auto" if nominal.auto_smoothness else nominal.smoothness
    return parameters, RestToRest(start, end, duration, t0=nominal.t_start, smoothness=smoothness)
