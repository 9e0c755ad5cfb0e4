"""The ``maneuver:`` section of a model file: waypoints, an expression of time, or samples from a CSV file.

Everything is checked here, with the line of its key, before a trajectory is built: exactly one kind of
maneuver and only the keys of that kind, times that increase, one value for every output and none for
anything else, finite numbers, stops that are waypoints.  Values may be expressions in the parameters
(they follow ``--set``); the expression of a path is text in ``t`` and the parameters, read by the
allow-list parser.
"""

from __future__ import annotations

import math

import sympy as sp

from servocon.exceptions import ModelFileError, TrajectoryError
from servocon.model.samples import ESTIMATE
from servocon.models.files.path_table import TIME_COLUMN, read_path_table
from servocon.models.files.reader import FileContent
from servocon.models.files.schema import ModelFile
from servocon.models.files.values import number, parsed
from servocon.symbolic.expressions import declared_symbols

__all__ = ["KEYS", "check_motion", "maneuver_trajectory", "uses_parameters"]

# The keys of each kind of maneuver (the first names the kind).
KEYS = {
    "waypoints": ("waypoints", "stops", "smoothness"),
    "expression": ("expression", "t_end", "t0"),
    "samples": ("samples", "noise", "smoothness"),
}
SECTION = "maneuver"


def check_motion(content: FileContent, spec: ModelFile) -> None:
    """The file gives its motion once, as ``trajectory`` or as ``maneuver`` of one kind with its own keys.

    Raises
    ------
    ModelFileError
        Naming the line and key: both or neither of ``trajectory`` and ``maneuver``; not exactly one of
        ``waypoints``, ``expression`` and ``samples``; a key of another kind; a model name ``t``.
    """
    if (spec.trajectory is None) == (spec.maneuver is None):
        given = "both" if spec.maneuver is not None else "neither"
        raise content.error(
            (SECTION,) if spec.maneuver is not None else (),
            f"give the prescribed motion as trajectory (rest-to-rest) or as maneuver (waypoints, expression or "
            f"samples), not {given}.",
        )
    if spec.maneuver is not None:
        _kind(content, spec.maneuver)
        _no_name_t(content, spec)


def maneuver_trajectory(content: FileContent, spec: ModelFile, model, values: dict):
    """The trajectory of ``spec.maneuver`` and the run's default end (None: the problem's default).

    Parameters
    ----------
    content : FileContent
        The file, for the lines of its keys.
    spec : ModelFile
        The validated file, with a ``maneuver`` section.
    model : MechanicalModel
        The model of the file (its parameters are the names values may use).
    values : dict
        The parameter values, ``{name: value}``.

    Returns
    -------
    trajectory : Trajectory
        A :class:`servocon.Waypoints`, :class:`servocon.Expression` or :class:`servocon.Samples`.
    t_end : float or None
        ``solve.t_end``, else for an expression its ``t_end``, else None.

    Raises
    ------
    ModelFileError
        Naming the line and key of the first problem found.
    """
    section = spec.maneuver
    kind = _kind(content, section)
    outputs = list(spec.outputs)
    names = declared_symbols(model.parameters)
    if kind == "waypoints":
        trajectory = _waypoints(content, section, outputs, names, values)
        run_end = None
    elif kind == "expression":
        trajectory, run_end = _expression(content, section, outputs, names, values)
    else:
        trajectory = _samples(content, section, outputs, names, values)
        run_end = None
    t_end = spec.solve.t_end
    return trajectory, run_end if t_end is None else number(content, ("solve", "t_end"), t_end, names, values)


def uses_parameters(spec: ModelFile) -> bool:
    """Whether a value of the maneuver is written in names (then ``--set`` changes the path)."""
    section = spec.maneuver
    entries = [section.t0, section.t_end, None if section.noise == ESTIMATE else section.noise]
    for row in section.waypoints or []:
        entries.extend(row.values())
    expression = section.expression or []
    entries.extend(expression.values() if isinstance(expression, dict) else expression)
    return any(isinstance(entry, str) for entry in entries)


def _kind(content: FileContent, section) -> str:
    given = [kind for kind in KEYS if getattr(section, kind) is not None]
    if len(given) != 1:
        got = f"got {' and '.join(given)}" if given else "got none"
        raise content.error((SECTION,), f"give exactly one of waypoints, expression and samples ({got}).")
    kind = given[0]
    for key in section.model_fields_set:
        if key not in KEYS[kind]:
            raise content.error(
                (SECTION, key),
                f"'{key}' does not apply to a maneuver by {kind}; its keys are {', '.join(KEYS[kind])}.",
            )
    return kind


def _no_name_t(content: FileContent, spec: ModelFile) -> None:
    """``t`` is the time of a maneuver: no coordinate, parameter, input or output may be named so."""
    for section in ("coordinates", "parameters", "inputs", "outputs"):
        if TIME_COLUMN in getattr(spec, section):
            raise content.error(
                (section, TIME_COLUMN),
                f"the name '{TIME_COLUMN}' is the time of the maneuver; give this {section[:-1]} another name.",
            )


def _waypoints(content: FileContent, section, outputs: list[str], names, values):
    rows = section.waypoints
    if len(rows) < 2:
        raise content.error((SECTION, "waypoints"), f"{len(rows)} waypoint; a path needs at least 2.")
    times, points = [], []
    for i, row in enumerate(rows):
        where = (SECTION, "waypoints", i)
        unknown = [key for key in row if key != TIME_COLUMN and key not in outputs]
        if unknown:
            raise content.error(
                (*where, unknown[0]), f"'{unknown[0]}' is not an output; the outputs are {', '.join(outputs)}."
            )
        missing = [key for key in (TIME_COLUMN, *outputs) if key not in row]
        if missing:
            raise content.error(
                where,
                f"waypoint {i} gives no {', '.join(missing)}; each waypoint gives its time t and every output "
                f"({', '.join(outputs)}).",
            )
        times.append(number(content, (*where, TIME_COLUMN), row[TIME_COLUMN], names, values))
        points.append([number(content, (*where, name), row[name], names, values) for name in outputs])
        if i and not times[i] > times[i - 1]:
            raise content.error(
                (*where, TIME_COLUMN),
                f"the times must increase: waypoint {i} has t = {times[i]:g} after t = {times[i - 1]:g}.",
            )
    stops = "ends" if section.stops is None else section.stops
    if isinstance(stops, list):
        for j, stop in enumerate(stops):
            if not 0 <= stop < len(rows):
                raise content.error(
                    (SECTION, "stops", j),
                    f"{stop} is not a waypoint; stops are ends, all or indices 0 ... {len(rows) - 1}.",
                )
    return _built(content, "waypoints", times, points, stops=stops, smoothness=section.smoothness or "auto")


def _expression(content: FileContent, section, outputs: list[str], names, values):
    entries = section.expression
    where = (SECTION, "expression")
    if isinstance(entries, dict):
        unknown = [key for key in entries if key not in outputs]
        if unknown:
            raise content.error(
                (*where, unknown[0]), f"'{unknown[0]}' is not an output; the outputs are {', '.join(outputs)}."
            )
        missing = [name for name in outputs if name not in entries]
        if missing:
            raise content.error(where, f"no expression for {', '.join(missing)}; give one per output.")
        located = [((*where, name), entries[name]) for name in outputs]
    else:
        if len(entries) != len(outputs):
            raise content.error(where, f"{len(entries)} expressions for {len(outputs)} outputs ({', '.join(outputs)}).")
        located = [((*where, i), entry) for i, entry in enumerate(entries)]
    if section.t_end is None:
        raise content.error(where, "a maneuver by expression needs t_end, the end of the path [s].")
    t = sp.Symbol(TIME_COLUMN, real=True)
    with_time = {**names, TIME_COLUMN: t}
    expressions = {
        name: parsed(content, location, entry, with_time)
        for name, (location, entry) in zip(outputs, located, strict=True)
    }
    # The parameters stay symbols: the problem gives them their values, and --set changes only those values.
    used = sorted({s.name for e in expressions.values() for s in e.free_symbols} - {TIME_COLUMN})
    t0 = 0.0 if section.t0 is None else number(content, (SECTION, "t0"), section.t0, names, values)
    t_end = number(content, (SECTION, "t_end"), section.t_end, names, values)
    if not t_end > t0:
        raise content.error((SECTION, "t_end"), f"t_end = {t_end:g} s must be after t0 = {t0:g} s.")
    return _built(content, "expression", expressions, t_end=t_end, t0=t0, parameters=used), t_end


def _samples(content: FileContent, section, outputs: list[str], names, values):
    path = content.path.parent / section.samples
    try:
        t, y = read_path_table(path, outputs)
    except TrajectoryError as exc:
        raise content.error((SECTION, "samples"), str(exc)) from None
    noise = section.noise  # None (exact samples) or "estimate" pass as they are
    if noise not in (None, ESTIMATE):
        try:
            noise = number(content, (SECTION, "noise"), section.noise, names, values)
        except ModelFileError as exc:
            if "unknown name" not in str(exc):
                raise
            # A word that is no parameter: most likely a misspelt "estimate"; name the one word that is no number.
            raise ModelFileError(f"{exc}\nOr write noise: {ESTIMATE} to estimate it from the samples.") from None
        if not (noise >= 0 and math.isfinite(noise)):
            raise content.error((SECTION, "noise"), f"the noise is a finite standard deviation >= 0, got {noise:g}.")
    return _built(content, "samples", t, y, smoothness=section.smoothness or "auto", noise=noise)


def _built(content: FileContent, kind: str, *arguments, **options):
    """The trajectory of ``kind``; what its class still refuses is named at the maneuver."""
    from servocon.model.expression import Expression
    from servocon.model.samples import Samples
    from servocon.model.waypoints import Waypoints

    make = {"waypoints": Waypoints, "expression": Expression, "samples": Samples}[kind]
    try:
        return make(*arguments, **options)
    except TrajectoryError as exc:
        raise content.error((SECTION, kind), str(exc)) from None
