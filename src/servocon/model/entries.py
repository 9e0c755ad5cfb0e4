"""Checks of the entries a :class:`~servocon.model.mechanical.MechanicalModel` is built from: names that
become symbols, matrices given as text or sympy, and the units table."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import sympy as sp

from servocon.exceptions import ModelError
from servocon.symbolic.expressions import parse_matrix
from servocon.symbolic.graph import free_symbols


def as_symbols(items: Sequence[str | sp.Symbol], what: str) -> list[sp.Symbol]:
    symbols = [sp.Symbol(i, real=True) if isinstance(i, str) else i for i in items]
    for s in symbols:
        if not isinstance(s, sp.Symbol):
            raise ModelError(f"{what} must be names or sympy Symbols, got {s!r}.")
    names = [s.name for s in symbols]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ModelError(f"{what} names must be unique; repeated: {', '.join(duplicates)}.")
    return symbols


def as_matrix(value, rows: int, cols: int, what: str, names: Mapping[str, sp.Symbol]) -> sp.Matrix:
    """``value`` as a rows x cols matrix; text entries may use ``names`` (never sympified)."""
    matrix = parse_matrix(value, names, what=what)
    if cols == 1 and matrix.shape == (1, rows):
        matrix = matrix.T
    if matrix.shape != (rows, cols):
        raise ModelError(
            f"{what} has shape {matrix.shape[0]}x{matrix.shape[1]}; it must be {rows}x{cols} "
            f"for a model with {rows} coordinates" + (f" and {cols} inputs." if what.startswith("B") else ".")
        )
    return matrix


def checked_units(units: Mapping[str, str] | None) -> dict[str, str]:
    """``units`` as a name -> text dict; every value must be text.  Names that are not symbols of the model
    are kept (the outputs' names), so that one table serves the whole problem."""
    checked = {}
    for key, unit in dict(units or {}).items():
        if not isinstance(key, str) or not isinstance(unit, str):
            raise ModelError(f"units must map names to unit text such as 'm' or 'N m', got {key!r}: {unit!r}.")
        checked[key] = unit
    return checked


def check_model_matrices(M: sp.Matrix, k: sp.Matrix, g: sp.Matrix, B: sp.Matrix, q, v, params) -> None:
    """Refuse matrices of eq. (1) with symbols the model does not declare (``M`` and ``B`` in the coordinates and
    parameters, ``k`` and ``g`` also in the velocities), an asymmetric ``M`` and a zero ``B``."""
    known_q = set(q) | set(params)
    known_qv = known_q | set(v)
    for matrix, allowed, what in (
        (M, known_q, "M (mass matrix)"),
        (k, known_qv, "k (dynamic forces)"),
        (g, known_qv, "g (applied forces)"),
        (B, known_q, "B (input matrix)"),
    ):
        unknown = sorted(str(s) for s in free_symbols(matrix) - allowed)
        if unknown:
            hint = (
                " It may depend on the coordinates and parameters only."
                if allowed is known_q
                else " It may depend on coordinates, velocities and parameters."
            )
            raise ModelError(
                f"{what} contains unknown symbols {', '.join(unknown)}.{hint} "
                f"Declare physical constants as parameters with default values."
            )
    asymmetric = (M - M.T).applyfunc(sp.simplify)
    if any(e != 0 for e in asymmetric):
        raise ModelError("M (mass matrix) is not symmetric; M must equal its transpose.")
    if all(e == 0 for e in B):
        raise ModelError("B (input matrix) is zero: the inputs do not act on the system.")
