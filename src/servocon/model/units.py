"""The physical unit of every column of a result (``t``, coordinates, velocities, inputs, outputs).

One place answers "in what unit is this column?" for result files, summaries and figures.  The units of
coordinates, parameters and inputs come from the model (``model.units``: name -> unit text such as ``"m"``,
``"rad"``, ``"N"``); a model without them gives empty units, never wrong ones.  A velocity has its
coordinate's unit per second.  An output's unit is the problem's ``output_units`` where it gives one, else
the model's unit of that name, else that of the coordinate the output is, else the one unit shared by the
factors of its terms outside any function (``l*sin(theta) + xT`` is in metres because ``l`` and ``xT`` are;
``kappa*theta2 + ...`` in radians because ``kappa`` is dimensionless); where the factors disagree the unit
is left empty.
"""

from __future__ import annotations

from collections.abc import Mapping

import sympy as sp

from servocon.symbolic.graph import free_symbols

__all__ = ["DIMENSIONLESS", "column_units", "unit_of", "velocity_unit", "with_unit"]

#: Unit texts that mean "no unit".
DIMENSIONLESS = ("", "1", "-")


def model_units(problem) -> dict[str, str]:
    """The model's ``units`` (name -> unit), or ``{}`` for a model that declares none."""
    units = getattr(getattr(problem, "model", None), "units", None) or {}
    return {str(name): str(unit) for name, unit in dict(units).items()}


def velocity_unit(unit: str) -> str:
    """The unit of the time derivative of a quantity in ``unit``: ``"m"`` -> ``"m/s"``, ``""`` -> ``"1/s"``."""
    if unit in DIMENSIONLESS:
        return "1/s"
    return f"{unit}/s" if "/" not in unit and " " not in unit else f"({unit})/s"


def unit_of(problem, column: str) -> str:
    """The unit of the result column ``column`` of ``problem`` (``""`` where it is not known)."""
    return _units_of(problem)(column)


def column_units(problem, columns) -> dict[str, str]:
    """``{column: unit}`` for ``columns`` (see :func:`unit_of`)."""
    unit = _units_of(problem)  # what every column asks of the problem, read once
    return {str(c): unit(c) for c in columns}


def _units_of(problem):
    """The function of a column name that :func:`unit_of` is, with the problem's units, coordinate, input and
    output names read once."""
    units = model_units(problem)
    model = problem.model
    coordinates = {str(c) for c in model.coordinate_names}
    inputs = {str(c) for c in model.input_names}
    names = [str(n) for n in problem.output_names]
    given = getattr(problem, "output_units", None) or {}

    def unit(column) -> str:
        column = str(column)
        if column == "t":
            return "s"
        if column in coordinates or column in inputs:
            return units.get(column, "")
        if column.endswith("_dot") and column[: -len("_dot")] in coordinates:
            unit = units.get(column[: -len("_dot")], "")
            return velocity_unit(unit) if unit else ""
        if column in names:
            if column in given:
                return str(given[column])
            if column in units:  # models may declare their outputs' units with the others
                return units[column]
            return _expression_unit(problem.output_function[names.index(column)], units)
        return units.get(column, "")

    return unit


def with_unit(name: str, unit: str) -> str:
    """An axis label: ``"xT [m]"``, or the name alone where the unit is not known."""
    return f"{name} [{unit}]" if unit else str(name)


def _expression_unit(expression, units: Mapping[str, str]) -> str:
    """The one unit of the symbols multiplying the terms of ``expression`` outside functions, else ``""``."""
    expression = sp.sympify(expression)
    if isinstance(expression, sp.Symbol):
        return units.get(expression.name, "")
    if isinstance(expression, sp.Function) and expression.func in (sp.atan2, sp.atan, sp.asin, sp.acos):
        return "rad"
    found = set()
    for term in sp.Add.make_args(expression):
        for factor in sp.Mul.make_args(term):
            base = factor.base if isinstance(factor, sp.Pow) and factor.exp == 1 else factor
            if isinstance(base, sp.Symbol):
                unit = units.get(base.name)
                if unit is None:
                    return ""  # a factor of unknown unit: nothing can be said
                if unit not in DIMENSIONLESS:
                    found.add(unit)
            elif isinstance(base, sp.Function | sp.Number):
                continue  # functions of angles and numbers are dimensionless factors here
            elif all(units.get(s.name) in DIMENSIONLESS for s in free_symbols([base])):
                continue  # (1 - kappa): a dimensionless sum
            else:
                return ""  # other sums inside a product: ask no more of a heuristic
    return found.pop() if len(found) == 1 else ""
