"""Equations of motion of ``sympy.physics.mechanics`` in the plain symbols of :class:`servocon.MechanicalModel`.

``LagrangesMethod`` and ``KanesMethod`` give ``M(q) q'' = F(q, q', u)`` (Kane: ``M(q) u' = F(q, u)`` with the
kinematic equations ``q' = u``) in *dynamicsymbols*: functions of time ``q(t)``, ``q'(t)``, ``F(t)``.  servocon's
models are written in plain real Symbols ``q``, ``q_dot`` and ``u`` (:func:`servocon.model.mechanical.make_symbols`), so
the dynamicsymbols are replaced by sympy's own ``msubs`` (derivatives before the functions they differentiate),
and every other symbol by the real Symbol of its name.  Then eq. (1) follows from the forcing:

* ``B = dF/du`` (``F`` must be linear in the inputs, ``B`` free of inputs and velocities),
* ``k = -(the part of F(q, v, 0) quadratic in v)`` (centrifugal and Coriolis terms),
* ``g = F(q, v, 0) + k`` (gravity, springs, dampers), so that ``g - k + B u = F``.

This module knows sympy only; :meth:`MechanicalModel.from_mechanics` builds the model from its result.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import sympy as sp

from servocon.exceptions import ModelError

__all__ = ["EquationsOfMotion", "equations_of_motion", "plain_symbols"]


@dataclass(frozen=True)
class EquationsOfMotion:
    """``M v' + k = g + B u`` in plain real Symbols (the arguments of :meth:`MechanicalModel.from_matrices`)."""

    coordinates: list[sp.Symbol]
    velocities: list[sp.Symbol]
    inputs: list[sp.Symbol]
    mass_matrix: sp.Matrix
    dynamic_forces: sp.Matrix
    applied_forces: sp.Matrix
    input_matrix: sp.Matrix


def _time():
    from sympy.physics.mechanics import dynamicsymbols

    return dynamicsymbols._t


def _name(function) -> str:
    """The name of a dynamicsymbol ``q(t)`` (``q``), or of a Symbol."""
    return function.name if isinstance(function, sp.Symbol) else str(function.func)


def _replacements(expressions: Iterable, speeds: dict | None = None) -> dict:
    """dynamicsymbol -> plain Symbol for everything in ``expressions``: ``q(t)`` -> ``q``, ``q'(t)`` ->
    ``q_dot``, each Kane speed ``u(t)`` (in ``speeds``) -> the velocity of its coordinate; other Symbols ->
    the real Symbol of their name."""
    from sympy.physics.mechanics import find_dynamicsymbols

    t = _time()
    mapping: dict = {}
    for expression in expressions:
        for dynamic in find_dynamicsymbols(expression):
            if isinstance(dynamic, sp.Derivative):
                function, order = dynamic.expr, dynamic.derivative_count
                if order > 1:
                    raise ModelError(
                        f"The expression contains the derivative {dynamic} of order {order}; the forcing and the "
                        f"outputs may contain coordinates and their first derivatives only."
                    )
                mapping[dynamic] = sp.Symbol(f"{_name(function)}_dot", real=True)
            elif speeds is not None and dynamic in speeds:
                mapping[dynamic] = speeds[dynamic]
            else:
                mapping[dynamic] = sp.Symbol(_name(dynamic), real=True)
        for symbol in expression.free_symbols - {t}:
            plain = sp.Symbol(symbol.name, real=True) if isinstance(symbol, sp.Symbol) else symbol
            if plain != symbol:  # other assumptions (positive=True, none): servocon's symbols are real
                mapping[symbol] = plain
    return mapping


def _substituted(matrix: sp.Matrix, mapping: dict, what: str) -> sp.Matrix:
    from sympy.physics.mechanics import msubs

    result = sp.Matrix(msubs(matrix, mapping))
    if _time() in result.free_symbols:
        raise ModelError(
            f"{what} depends on the time t explicitly (or on a dynamicsymbol that is neither a coordinate nor an "
            f"input); servocon's models are autonomous. Declare time-varying forces as inputs."
        )
    return result


def plain_symbols(expressions, speeds: dict | None = None):
    """``expressions`` (an expression or a list of them) with dynamicsymbols replaced by servocon's plain
    Symbols: ``q(t)`` -> ``q``, ``q'(t)`` -> ``q_dot``, ``F(t)`` -> ``F``, every Symbol by the real Symbol of
    its name, e.g. the outputs ``y = Phi(q)`` of a ``sympy.physics.mechanics`` model.

    >>> from sympy.physics.mechanics import dynamicsymbols
    >>> x, phi = dynamicsymbols("x phi")
    >>> plain_symbols([x + sp.sin(phi)])
    [x + sin(phi)]
    """
    single = not isinstance(expressions, list | tuple | sp.MatrixBase)
    matrix = _sympy_matrix([expressions] if single else list(expressions), "plain_symbols")
    result = _substituted(matrix, _replacements(matrix, speeds), "An output")
    return result[0] if single else list(result)


def _sympy_matrix(entries: list, what: str) -> sp.Matrix:
    """A column of sympy expressions; text is refused (``sp.Matrix`` would hand it to ``sympify``, i.e. eval)."""
    for entry in entries:
        if not isinstance(entry, sp.Basic | int | float):
            raise ModelError(
                f"{what} takes sympy expressions, got {type(entry).__name__} {entry!r:.60}; text is never "
                f"evaluated (servocon.symbolic.expressions reads text in declared names)."
            )
    return sp.Matrix(entries)


def _as_input(value):
    """An input: a dynamicsymbol ``F(t)``, a Symbol, or a name (which becomes a real Symbol, never parsed)."""
    if isinstance(value, str):
        return sp.Symbol(value, real=True)
    if isinstance(value, sp.Basic):
        return value
    raise ModelError(f"An input must be a dynamicsymbol, a Symbol or a name, got {type(value).__name__} {value!r:.60}.")


def _speeds(method) -> dict | None:
    """Kane's speeds ``u(t)`` -> the velocity Symbols of their coordinates, where ``q' = u``; None for
    Lagrange's method (whose velocities are the ``q'`` themselves)."""
    if not hasattr(method, "kindiffdict"):
        return None
    kinematics = method.kindiffdict()  # {q'(t): expression in u}
    speeds = {}
    for q in method.q:
        speed = kinematics.get(q.diff(_time()))
        if speed is None or speed not in list(method.u) or speed in speeds:
            raise ModelError(
                f"The kinematic differential equation of {q} is {q.diff(_time())} = {speed}; servocon needs "
                f"generalized speeds equal to the coordinate derivatives (kd_eqs = [q' - u for each q])."
            )
        speeds[speed] = sp.Symbol(f"{_name(q)}_dot", real=True)
    return speeds


def equations_of_motion(method, inputs: Sequence) -> EquationsOfMotion:
    """``M v' + k = g + B u`` of a ``LagrangesMethod`` or ``KanesMethod`` whose equations have been formed.

    ``inputs`` are dynamicsymbols (``F(t)``) or Symbols of the inputs in the method's forcing.
    """
    from sympy.physics.mechanics import KanesMethod, LagrangesMethod

    if not isinstance(method, LagrangesMethod | KanesMethod):
        raise ModelError(
            f"from_mechanics takes a sympy.physics.mechanics LagrangesMethod or KanesMethod, got "
            f"{type(method).__name__}."
        )
    try:
        mass_matrix, forcing = sp.Matrix(method.mass_matrix), sp.Matrix(method.forcing)
    except (ValueError, AttributeError) as exc:
        step = "form_lagranges_equations()" if isinstance(method, LagrangesMethod) else "kanes_equations(...)"
        raise ModelError(f"The equations of motion have not been formed yet: call {step} first ({exc}).") from exc
    if not inputs:
        raise ModelError("Give the inputs: the dynamicsymbols (or Symbols) of the forces and torques that act.")
    inputs = [_as_input(u) for u in inputs]
    speeds = _speeds(method)
    mapping = _replacements([*method.q, *inputs, mass_matrix, forcing], speeds)
    coordinates = [mapping[q] for q in method.q]
    velocities = [sp.Symbol(f"{c.name}_dot", real=True) for c in coordinates]
    plain_inputs = [mapping.get(u, u) for u in inputs]
    for original, plain in zip(inputs, plain_inputs, strict=True):
        if not isinstance(plain, sp.Symbol):
            raise ModelError(f"Input {original} is not a dynamicsymbol or a Symbol.")
    M = _substituted(mass_matrix, mapping, "The mass matrix")
    F = _substituted(forcing, mapping, "The forcing")
    B = F.jacobian(plain_inputs)
    if B.free_symbols & set(plain_inputs) or B.free_symbols & set(velocities):
        raise ModelError(
            "The forcing is not linear in the inputs with coefficients free of the velocities: servocon's "
            "models are M(q) v' + k(q, v) = g(q, v) + B(q) u (eq. 1)."
        )
    unforced = F.subs(dict.fromkeys(plain_inputs, 0))
    scale = sp.Dummy("scale")
    stretched = unforced.xreplace({v: scale * v for v in velocities})
    quadratic = stretched.diff(scale, 2).subs(scale, 0) / 2
    k = -quadratic
    return EquationsOfMotion(
        coordinates=coordinates,
        velocities=velocities,
        inputs=plain_inputs,
        mass_matrix=M,
        dynamic_forces=k,
        applied_forces=(unforced + k).applyfunc(sp.expand),
        input_matrix=B,
    )
