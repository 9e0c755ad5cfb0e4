"""Model files: a servo-constraint problem written as YAML (or TOML) text, read without running any of it.

The format is described in docs/model-files.md.  A file is read in three steps, each refusing what it does
not know with a :class:`~servocon.exceptions.ModelFileError` that names the file, the line and the key:

1. :mod:`servocon.models.files.reader`: UTF-8, PyYAML's safe loader without aliases, tags or deep nesting,
2. :mod:`servocon.models.files.schema`: a pydantic schema that forbids unknown keys,
3. here: every expression through the allow-list parser (:mod:`servocon.symbolic.expressions`) with exactly the
   names its quantity may use, then :meth:`MechanicalModel.from_lagrangian` and
   :class:`ServoConstraintProblem` as for the built-in models.
"""

from __future__ import annotations

import keyword
import math
import re
import traceback
from functools import lru_cache
from pathlib import Path

import sympy as sp
from pydantic import ValidationError

from servocon.exceptions import ModelError, ModelFileError, OptionError, TrajectoryError
from servocon.model import constraints as constraints_module
from servocon.model.bounds import FINITE, NONNEGATIVE, POSITIVE, Bound
from servocon.model.conditions import Condition, acceleration_symbols
from servocon.model.mechanical import MechanicalModel, make_symbols
from servocon.model.trajectory import RestToRest
from servocon.models.files.maneuver import check_motion, maneuver_trajectory, uses_parameters
from servocon.models.files.reader import FileContent, parse_file_text, read_file, read_text
from servocon.models.files.schema import SECTION_HELP, ModelFile, Parameter
from servocon.models.files.values import number as _number
from servocon.models.files.values import parsed as _parsed
from servocon.problem.definition import ServoConstraintProblem
from servocon.routes.allocation import Allocation
from servocon.symbolic.expressions import CONSTANTS, FUNCTIONS, declared_symbols

__all__ = ["load_model_file", "read_model_file"]

_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}", re.ASCII)
_NAMED_BOUNDS = {"positive": POSITIVE, "nonnegative": NONNEGATIVE, "finite": FINITE}
# How many of pydantic's alternatives (one per member of a union) an error message lists.
_ALTERNATIVES_LISTED = 3


def load_model_file(path, **parameters: float) -> ServoConstraintProblem:
    """The servo-constraint problem of the model file at ``path``, with parameters overridden.

    The problem is built once per file content (its compiled functions are then shared by every call);
    ``parameters`` change values as ``with_parameters`` does, and a trajectory written in parameters
    follows them.
    """
    path = Path(path)
    problem, spec, content = _built(str(path), read_text(path))
    if not parameters:
        return problem
    problem = problem.with_parameters(**parameters)
    if not _depends_on_parameters(spec):
        return problem
    trajectory, t_end = _trajectory(content, spec, problem.model, problem.parameters)
    return problem.with_trajectory(trajectory, default_t_end=t_end)


def read_model_file(path) -> ModelFile:
    """The validated contents of a model file (no expressions read yet)."""
    return _validated(read_file(path))


@lru_cache(maxsize=32)
def _built(path: str, text: str):
    """The problem of one file text (built once: its compiled functions are then shared)."""
    content = parse_file_text(path, text)
    spec = _validated(content)
    return _problem(content, spec), spec, content


def _validated(content: FileContent) -> ModelFile:
    if not isinstance(content.data, dict):
        raise content.error((), f"a model file is a mapping of keys, got {type(content.data).__name__}.")
    try:
        spec = ModelFile.model_validate(content.data)
    except ValidationError as exc:
        raise _schema_error(content, exc) from None
    check_motion(content, spec)
    return spec


def _schema_error(content: FileContent, exc: ValidationError) -> ModelFileError:
    """The first problem pydantic found, at its key in the file, with what the key's section allows."""
    # An unknown key is most often a misspelt one: reported before the key it leaves missing.
    errors = sorted(exc.errors(include_url=False), key=lambda e: e["type"] != "extra_forbidden")
    located = [(_data_location(content.data, e), e) for e in errors]
    location = located[0][0]
    messages = []
    for where, e in located:
        if where == location and e["msg"] not in messages:
            messages.append(e["msg"])
    first = errors[0]
    if first["type"] == "extra_forbidden":
        parent = location[:-1]
        allowed = SECTION_HELP.get(parent[0], "") if parent else "the keys " + ", ".join(SECTION_HELP)
        problem = f"unknown key '{location[-1]}'"
    elif first["type"] == "missing":
        allowed = SECTION_HELP.get(location[0], "") if location else ""
        problem = f"the key '{location[-1]}' is missing" if location else "a key is missing"
    else:
        allowed = SECTION_HELP.get(location[0], "") if location else ""
        problem = "; or ".join(m[0].lower() + m[1:] for m in messages[:_ALTERNATIVES_LISTED])
    return content.error(location, problem + (f". Allowed here: {allowed}." if allowed else "."))


def _data_location(data, error: dict) -> tuple:
    """The part of pydantic's location that names keys and list positions of the file (pydantic puts the
    names of union members, such as 'Parameter' or 'float', between them); a missing key ends it."""
    loc = list(error["loc"])
    missing = [loc.pop()] if error["type"] == "missing" else []
    location, current = [], data
    for part in loc:
        if isinstance(current, dict) and part in current:
            current = current[part]
        elif isinstance(current, list) and isinstance(part, int) and 0 <= part < len(current):
            current = current[part]
        else:
            continue  # a union member's name
        location.append(part)
    return tuple(location + missing)


# -- names and expressions ---------------------------------------------------------------------------------------
def _names(content: FileContent, spec: ModelFile) -> None:
    """Every name is an ASCII identifier, not a function, constant or keyword, and unique across the model
    (with the velocity names <coordinate>_dot and the acceleration names <coordinate>_ddot)."""
    reserved = set(FUNCTIONS) | set(CONSTANTS)
    seen: dict[str, tuple] = {}
    groups = {"coordinates": spec.coordinates, "inputs": spec.inputs, "parameters": spec.parameters}
    groups["outputs"] = spec.outputs
    groups["constraints"] = spec.constraints  # a constraint's name is its reaction's, an input of the solves
    for section, names in groups.items():
        for name in names:
            location = (section, name)
            if not _NAME.fullmatch(name) or keyword.iskeyword(name) or name in reserved:
                raise content.error(
                    location,
                    f"'{name}' is not a usable name: names are ASCII letters, digits and _ (starting with a "
                    f"letter, at most 64), and not a Python keyword, pi or a function ({', '.join(FUNCTIONS)}).",
                )
            derived = [name, f"{name}_dot", f"{name}_ddot"] if section == "coordinates" else [name]
            for each in derived:
                if each in seen:
                    raise content.error(
                        location, f"the name '{each}' is also declared at {'.'.join(seen[each])}; names must differ."
                    )
                seen[each] = location


def _bound(content: FileContent, location: tuple, bounds) -> Bound:
    if bounds is None or isinstance(bounds, str):
        return _NAMED_BOUNDS[bounds or "finite"]
    low = -math.inf if bounds.low is None else float(bounds.low)
    high = math.inf if bounds.high is None else float(bounds.high)
    if not low <= high:
        raise content.error(location, f"the bounds are empty: low = {low:g} > high = {high:g}.")
    return Bound(low, high, bounds.low_inclusive, bounds.high_inclusive)


# -- the model and the problem -------------------------------------------------------------------------------
def _model(content: FileContent, spec: ModelFile) -> MechanicalModel:
    _names(content, spec)
    q, v = make_symbols(list(spec.coordinates))
    u = [sp.Symbol(name, real=True) for name in spec.inputs]
    p = [sp.Symbol(name, real=True) for name in spec.parameters]
    values, bounds, units = {}, {}, {}
    for name, entry in spec.parameters.items():
        entry = entry if isinstance(entry, Parameter) else Parameter(value=entry)
        values[name] = _number(content, ("parameters", name), entry.value)
        bounds[name] = _bound(content, ("parameters", name, "bounds"), entry.bounds)
        units[name] = entry.unit
    for section in (spec.coordinates, spec.inputs):
        units.update({name: entry.unit for name, entry in section.items() if entry is not None})
    for section in (spec.outputs, spec.constraints):
        units.update({name: entry.unit for name, entry in section.items() if hasattr(entry, "unit")})
    nominal = [
        _number(content, ("coordinates", name, "nominal"), entry.nominal if entry else 0)
        for name, entry in spec.coordinates.items()
    ]
    with_velocities = declared_symbols(q, v, p)
    T = _parsed(content, ("kinetic_energy",), spec.kinetic_energy, with_velocities)
    V = _parsed(content, ("potential_energy",), spec.potential_energy, declared_symbols(q, p))
    D = _parsed(content, ("dissipation",), spec.dissipation, with_velocities)
    forces = dict.fromkeys(spec.coordinates, sp.S.Zero)
    for name, value in spec.generalized_forces.items():
        if name not in forces:
            raise content.error(
                ("generalized_forces", name),
                f"'{name}' is not a coordinate; the coordinates are {', '.join(spec.coordinates)}.",
            )
        forces[name] = _parsed(content, ("generalized_forces", name), value, declared_symbols(q, v, u, p))
    constraints = {
        name: _parsed(content, ("constraints", name), getattr(entry, "expression", entry), declared_symbols(q, p))
        for name, entry in spec.constraints.items()
    }
    try:
        model = MechanicalModel.from_lagrangian(
            q, v, u, T, V, D, list(forces.values()), parameters=values, nominal_configuration=nominal,
            name=spec.name or content.path.stem, description=spec.description, parameter_bounds=bounds,
            units={name: unit for name, unit in units.items() if unit}, constraints=constraints or None,
        )  # fmt: skip
    except ModelFileError:
        raise
    except ModelError as exc:
        raise content.error(_constraint_location(spec, exc), str(exc)) from None
    model = _allocation(content, spec, _limits(content, spec, model))
    if not spec.conditions:
        return model
    names = declared_symbols(q, v, u, acceleration_symbols(spec.coordinates), p)
    conditions = [
        Condition(
            c.name,
            _parsed(content, ("conditions", i, "expression"), c.expression, names),
            c.severity,
            c.unit,
            c.meaning,
        )
        for i, c in enumerate(spec.conditions)
    ]
    return model.with_conditions(*conditions)


def _constraint_location(spec: ModelFile, exc: ModelError) -> tuple:
    """Where a model error belongs: the constraint it names, the constraints section when it was raised while
    checking them (:mod:`servocon.model.constraints`: does the set hold, are the gradients independent), else
    the whole file."""
    frames = traceback.extract_tb(exc.__traceback__)
    if not any(Path(frame.filename) == Path(constraints_module.__file__) for frame in frames):
        return ()
    named = [name for name in spec.constraints if f"'{name}'" in str(exc)]
    return ("constraints", named[0]) if len(named) == 1 else ("constraints",)


def _limits(content: FileContent, spec: ModelFile, model: MechanicalModel) -> MechanicalModel:
    """The model with the file's ``limits:`` (an input's low/high/rate, a coordinate's velocity), each checked
    by :meth:`MechanicalModel.with_limits` with the line of its entry."""
    for name, entry in spec.limits.items():
        given = {key for key in ("low", "high", "rate", "velocity") if getattr(entry, key) is not None}
        is_input = name in spec.inputs
        allowed = {"low", "high", "rate"} if is_input else {"velocity"}
        if name not in spec.inputs and name not in spec.coordinates:
            message = f"'{name}' is neither an input ({', '.join(spec.inputs)}) nor a coordinate of the model."
        elif not given or given - allowed:
            what = "an input takes low and high, and rate" if is_input else "a coordinate takes velocity"
            message = f"give {' or '.join(sorted(allowed))} for '{name}' ({what})."
        elif is_input and len(given & {"low", "high"}) == 1:
            message = f"give both low and high for input '{name}' (a one-sided limit is a large number)."
        else:
            message = None
        if message:
            raise content.error(("limits", name), message)
        band = {name: (entry.low, entry.high)} if "low" in given else None
        rate = {name: entry.rate} if entry.rate is not None else None
        speed = {name: entry.velocity} if entry.velocity is not None else None
        try:
            model = model.with_limits(band, rate, speed)
        except ModelError as exc:
            raise content.error(("limits", name), str(exc)) from None
    return model


def _allocation(content: FileContent, spec: ModelFile, model: MechanicalModel) -> MechanicalModel:
    """The model with the file's ``allocation:`` (:meth:`MechanicalModel.with_allocation`), each entry checked as
    a solve checks it (:meth:`servocon.Allocation.checked`), with the line of the entry that fails."""
    section = spec.allocation
    if section is None:
        return model
    bounds = {name: (-math.inf if b.low is None else b.low, math.inf if b.high is None else b.high)
              for name, b in section.bounds.items()}  # fmt: skip
    given = {"weights": section.weights, "bounds": bounds, "preferred": section.preferred}
    try:
        model = model.with_allocation(**{key: values or None for key, values in given.items()})
    except ModelError as exc:
        raise content.error(("allocation",), str(exc)) from None
    for key, values in given.items():
        for name, value in values.items():
            try:
                Allocation(**{key: {name: value}}).checked(model.input_names)
            except OptionError as exc:
                raise content.error(("allocation", key, name), str(exc)) from None
    return model


def _depends_on_parameters(spec: ModelFile) -> bool:
    """Whether the trajectory or the default end time is written in names (then --set changes them)."""
    if isinstance(spec.solve.t_end, str):
        return True
    if spec.maneuver is not None:
        return uses_parameters(spec)
    trajectory = spec.trajectory
    entries = [*_entries(trajectory.start), *_entries(trajectory.end), trajectory.duration, trajectory.t0]
    return any(isinstance(e, str) for e in entries)


def _entries(vector) -> list:
    return list(vector.values()) if isinstance(vector, dict) else list(vector)


def _vector(content: FileContent, spec: ModelFile, key: str, names, values) -> list[float]:
    vector = getattr(spec.trajectory, key)
    outputs = list(spec.outputs)
    if isinstance(vector, dict):
        if set(vector) != set(outputs):
            raise content.error(
                ("trajectory", key), f"give one value for each output ({', '.join(outputs)}), got {', '.join(vector)}."
            )
        vector = [vector[name] for name in outputs]
        keys = outputs
    else:
        if len(vector) != len(outputs):
            raise content.error(
                ("trajectory", key), f"{len(vector)} values for {len(outputs)} outputs ({', '.join(outputs)})."
            )
        keys = range(len(vector))
    return [_number(content, ("trajectory", key, k), e, names, values) for k, e in zip(keys, vector, strict=True)]


def _trajectory(content: FileContent, spec: ModelFile, model: MechanicalModel, values: dict):
    if spec.maneuver is not None:
        return maneuver_trajectory(content, spec, model, values)
    names = declared_symbols(model.parameters)
    start, end = (_vector(content, spec, key, names, values) for key in ("start", "end"))
    duration = _number(content, ("trajectory", "duration"), spec.trajectory.duration, names, values)
    t0 = _number(content, ("trajectory", "t0"), spec.trajectory.t0, names, values)
    try:
        trajectory = RestToRest(start, end, duration=duration, t0=t0, smoothness=spec.trajectory.smoothness)
    except TrajectoryError as exc:
        raise content.error(("trajectory",), str(exc)) from None
    t_end = spec.solve.t_end
    return trajectory, None if t_end is None else _number(content, ("solve", "t_end"), t_end, names, values)


def _problem(content: FileContent, spec: ModelFile) -> ServoConstraintProblem:
    from servocon.routes.choose import FORMULATIONS

    if spec.solve.formulation not in FORMULATIONS:
        raise content.error(
            ("solve", "formulation"),
            f"unknown formulation '{spec.solve.formulation}'. Formulations: {', '.join(FORMULATIONS)}.",
        )
    model = _model(content, spec)
    outputs_allowed = declared_symbols(model.coordinates, model.parameters)
    outputs = [
        _parsed(content, ("outputs", name), entry if isinstance(entry, str) else entry.expression, outputs_allowed)
        for name, entry in spec.outputs.items()
    ]
    trajectory, t_end = _trajectory(content, spec, model, model.parameter_values())
    try:
        return ServoConstraintProblem(
            model,
            outputs,
            trajectory,
            output_names=list(spec.outputs),
            default_t_end=t_end,
            default_formulation=spec.solve.formulation,
        )
    except (ModelError, TrajectoryError) as exc:
        end = ("solve", "t_end") if spec.solve.t_end is not None or spec.maneuver is None else ("maneuver",)
        location = end if isinstance(exc, TrajectoryError) else ("outputs",)
        raise content.error(location, str(exc)) from None
