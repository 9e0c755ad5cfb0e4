"""``servocon models --describe NAME``: the parameters (defaults, units, bounds), coordinates, inputs and outputs
of a built-in model or a model file, as text."""

from __future__ import annotations

from servocon.model.bounds import FINITE
from servocon.models import _BUILTINS, is_model_file, load
from servocon.symbolic.graph import readable


def _unit(units, name: str) -> str:
    unit = units.get(name, "")
    return f"[{unit}]" if unit else "[?]"


def _table(rows: list[tuple[str, ...]]) -> list[str]:
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return ["  " + "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip() for row in rows]


def _speed(model, name: str) -> str:
    """The joint-velocity limit of coordinate ``name`` as text (empty where the model gives none)."""
    return f"|velocity| <= {model.velocity_limits[name]:g}/s" if name in model.velocity_limits else ""


def _input_limits(model, name: str) -> str:
    """The actuator limits of input ``name`` as text (empty where the model gives none)."""
    texts = []
    if name in model.limits:
        texts.append("limits [{:g}, {:g}]".format(*model.limits[name]))
    if name in model.rate_limits:
        texts.append(f"rate <= {model.rate_limits[name]:g}/s")
    return "; ".join(texts)


def describe(name, **parameters: float) -> str:
    """The model ``name`` (built-in or a model file) described in a few lines of text."""
    problem = load(name, **parameters)
    model = problem.model
    units = model.units
    entry = None if is_model_file(name) else _BUILTINS[name]
    description = entry.description if entry else model.description
    lines = [f"{problem.name}: {description}" if description else problem.name]
    if entry is not None and entry.structure:
        structure = ", ".join(f"{k} = {parameters.get(k, v)}" for k, v in entry.structure.items())
        lines.append(f"structure: {structure} (--set {'/'.join(entry.structure)}=... selects another)")
    counts = f"f = {model.n_coordinates}"
    if model.n_constraints:  # passive constraints: n coordinates, n_c constraints, f = n - n_c degrees of freedom
        counts = f"n = {model.n_coordinates}, n_c = {model.n_constraints}, f = {model.n_degrees_of_freedom}"
    lines.append(f"coordinates ({counts}; velocities <name>_dot):")
    nominal = model.nominal_configuration or (0.0,) * model.n_coordinates
    lines += _table(
        [
            (c, _unit(units, c), f"nominal {x:g}", _speed(model, c))
            for c, x in zip(model.coordinate_names, nominal, strict=True)
        ]
    )
    reactions = f"; then the reactions {', '.join(model.reactions)}" if model.reactions else ""
    lines.append(f"inputs (m = {model.n_actuators}{reactions}):")
    lines += _table([(u, _unit(units, u), _input_limits(model, u)) for u in model.input_names])
    lines.append("outputs:")
    lines += _table(
        [(y, _unit(units, y), readable(e)) for y, e in zip(problem.output_names, problem.output_function, strict=True)]
    )
    lines.append("parameters (--set NAME=VALUE):")
    rows = [("name", "value" if parameters else "default", "unit", "bounds")]
    for key, value in problem.parameters.items():
        bound = model.parameter_bounds.get(key, FINITE)
        rows.append((key, f"{value:g}", _unit(units, key), str(bound)))
    lines += _table(rows) if len(rows) > 1 else ["  (none)"]
    lines.append(f"trajectory: {problem.trajectory!r}")
    lines.append(f"defaults: formulation {problem.default_formulation}, t_end {problem.default_t_end:g} s")
    return "\n".join(lines)
