"""Physical validity: conditions a model declares along the motion, checked after every solve.

A model's equations can hold where its physics does not: a rope of negative length, a cable that would have to
push its load.  A :class:`Condition` states such a requirement as ``expression > 0``, with the expression in
the coordinates ``q``, velocities ``v``, inputs ``u``, accelerations ``a`` (the symbols of
:func:`acceleration_symbols`) and parameters.  The conditions of a model are compiled once into one CasADi
function and evaluated on every returned motion; a violation raises :class:`PhysicalValidityError` (severity
"error") or warns :class:`PhysicalValidityWarning` ("warning") with the first time, the value and what it means.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
import sympy as sp

from servocon.exceptions import ModelError, PhysicalValidityError, PhysicalValidityWarning
from servocon.symbolic.graph import small_as_tree
from servocon.symbolic.stored import cached_value

SEVERITIES = ("error", "warning")
# Time points on which conditions fixed by the outputs are checked before a solve: a maneuver's y~ is a
# polynomial of degree 2s + 1, so 2001 points see any sign change lasting more than 1/2000 of the maneuver.
PRESCRIBED_SAMPLES = 2001
# Outputs compared with the conditions (sympy's simplify) only up to this size written out as a tree.
MATCH_MAX_NODES = 2_000
MAPPED_CACHE = 8  # mapped condition evaluators kept per compiled problem (one per number of time points)


@dataclass(frozen=True)
class Condition:
    """``expression > 0`` all along the motion.

    ``expression`` is a sympy expression of the model's coordinates, velocities, inputs, accelerations
    (:func:`acceleration_symbols`) and parameters; ``severity`` is "error" (the motion is outside the model's
    domain: refused) or "warning" (the motion is computed right for the model, but a real system would not
    follow it); ``unit`` and ``meaning`` (what a value <= 0 means physically) go into the message.
    """

    name: str
    expression: sp.Expr
    severity: str = "error"
    unit: str = ""
    meaning: str = ""

    def __post_init__(self):
        if self.severity not in SEVERITIES:
            raise ModelError(f"Condition '{self.name}': severity must be 'error' or 'warning', got {self.severity!r}.")
        if not isinstance(self.expression, sp.Expr):
            raise ModelError(
                f"Condition '{self.name}': the expression must be a sympy expression, got "
                f"{type(self.expression).__name__} (text is never evaluated)."
            )


def acceleration_symbols(coordinates: Sequence) -> list[sp.Symbol]:
    """The acceleration symbols ``<name>_ddot`` of the coordinates, for the expressions of conditions."""
    return [sp.Symbol(f"{c}_ddot", real=True) for c in coordinates]


def check_symbols(model, conditions: Sequence[Condition]) -> None:
    """Raise ModelError where a condition uses a symbol that is not a coordinate, velocity, input, acceleration
    or parameter of the model."""
    allowed = (
        set(model.coordinates)
        | set(model.velocities)
        | set(model.inputs)
        | set(model.parameters)
        | set(acceleration_symbols(model.coordinates))
    )
    for condition in conditions:
        if not isinstance(condition, Condition):
            raise ModelError(f"conditions must be servocon Condition objects, got {type(condition).__name__}.")
        unknown = sorted(str(s) for s in condition.expression.free_symbols - allowed)
        if unknown:
            raise ModelError(
                f"Condition '{condition.name}' of model '{model.name}' uses {', '.join(unknown)}, which are not "
                f"coordinates, velocities, inputs, accelerations (<coordinate>_ddot) or parameters of the model."
            )


def compiled_conditions(problem) -> ca.Function | None:
    """``(q, v, u, a, p) -> [condition values]`` of the problem's model, built once per compiled problem (it
    serves every problem sharing the model's compiled functions), or None for a model without conditions."""
    from servocon.symbolic.to_casadi import to_casadi

    model = problem.model
    conditions = getattr(model, "conditions", ())
    if not conditions:
        return None
    c = problem.compiled

    def build():
        u, a = ca.SX.sym("u", model.n_inputs), ca.SX.sym("a", model.n_coordinates)
        symbols = {s: c.q[i] for i, s in enumerate(model.coordinates)}
        symbols.update({s: c.v[i] for i, s in enumerate(model.velocities)})
        symbols.update({s: u[i] for i, s in enumerate(model.inputs)})
        symbols.update({s: a[i] for i, s in enumerate(acceleration_symbols(model.coordinates))})
        symbols.update({s: c.p[i] for i, s in enumerate(model.parameters)})
        values = to_casadi(sp.Matrix([k.expression for k in conditions]), symbols)
        return conditions, ca.Function("conditions", [c.q, c.v, u, a, c.p], [values])

    # The conditions are kept with their function so that their id is not reused.
    return c.functions.get(("conditions", id(conditions)), build)[1]


def condition_values(problem, Q, V, U, A) -> np.ndarray:
    """The values of the model's conditions at every row of ``(Q, V, U, A)``: shape ``(N, n_conditions)``.

    The mapped function is kept per ``N`` and called through a buffer, as ``CompiledProblem.along`` is (mapping
    and converting at every call cost more than the call itself)."""
    from servocon.solvers.buffered import BufferedFunction

    function = compiled_conditions(problem)
    N = Q.shape[0]
    if function is None:
        return np.zeros((N, 0))
    mapped = problem.compiled.functions.get(
        ("mapped conditions", function, N), lambda: BufferedFunction(function.map(N)), keep=MAPPED_CACHE
    )
    P = np.broadcast_to(problem.parameter_vector[None, :], (N, problem.parameter_vector.size))
    (values,) = mapped(Q.ravel(), V.ravel(), U.ravel(), A.ravel(), P.ravel())
    return values.ravel(order="F").reshape(N, -1).copy()


def check_conditions(problem, t, Q, V, U, A, values=None) -> dict:
    """Evaluate the model's conditions along the motion; raise or warn at a violation (see the module docstring).
    ``values``: :func:`condition_values` where the caller evaluated them already (with the model's other terms).

    Returns ``{name: {"minimum": value, "at": time}}`` for the provenance of the result.
    """
    conditions = getattr(problem.model, "conditions", ())
    if not conditions:
        return {}
    if values is None:
        values = condition_values(problem, Q, V, U, A)
    else:
        values = values.reshape(len(t), -1)
    summary, errors = {}, []
    for j, condition in enumerate(conditions):
        column = values[:, j]
        worst = int(np.argmin(np.where(np.isnan(column), -np.inf, column)))
        summary[condition.name] = {"minimum": float(column[worst]), "at": float(t[worst])}
        bad = np.flatnonzero(~(column > 0))  # NaN violates too
        if bad.size == 0:
            continue
        message = _violation_message(problem, condition, t, column, bad, worst)
        if condition.severity == "error":
            errors.append((t[bad[0]], message))
        else:
            warnings.warn(message, PhysicalValidityWarning, stacklevel=5)
    if errors:
        raise PhysicalValidityError(min(errors)[1])
    return summary


def _output_conditions(problem) -> list[tuple[Condition, int, int, float]]:
    """The conditions that the outputs fix, ``expression = sign Phi_j(q) + offset`` with ``sign = +-1`` and a
    number ``offset`` (a rope length that is an output; a joint limit ``q - lower`` of an output joint), as
    ``(condition, j, sign, offset)``: the prescribed motion fixes them.  Found once per compiled problem, by
    sympy: the problems derived by with_parameters and with_trajectory share it, the same model and outputs;
    their output matrices are copies, so it is not keyed by them."""
    conditions = getattr(problem.model, "conditions", ())

    def build():
        found = []
        # Only outputs small enough for sympy's comparison (a robot's tool position is a graph, no joint limit).
        small = [j for j, e in enumerate(problem.output_function) if small_as_tree([e], MATCH_MAX_NODES)]
        if conditions and small:
            outputs = sp.Matrix([problem.output_function[j] for j in small])
            matches = _cached_matches(sp.Matrix([c.expression for c in conditions]), outputs)
            found = [(c, small[m[0]], m[1], m[2]) for c, m in zip(conditions, matches, strict=True) if m is not None]
        return conditions, problem.output_function, found

    return problem.compiled.functions.get(("output conditions", id(conditions)), build)[2]


def _cached_matches(expressions: sp.Matrix, outputs: sp.Matrix) -> list[list | None]:
    """:func:`_matching_outputs`, deterministic and slow (sympy's simplify): kept on disk."""

    def valid(data) -> bool:
        return (
            isinstance(data, list)
            and len(data) == len(expressions)
            and all(m is None or _valid_match(m, len(outputs)) for m in data)
        )

    inputs = [expressions, outputs]
    return cached_value("output-conditions-affine", inputs, _matching_outputs, valid, expressions, outputs)


def _valid_match(match, n_outputs: int) -> bool:
    return (
        isinstance(match, list)
        and len(match) == 3
        and type(match[0]) is int
        and 0 <= match[0] < n_outputs
        and match[1] in (1, -1)
        and isinstance(match[2], float)
        and np.isfinite(match[2])
    )


def _matching_outputs(expressions: sp.Matrix, outputs: sp.Matrix) -> list[list | None]:
    """For each expression ``[j, sign, offset]`` of the first output with ``expression = sign Phi_j + offset``,
    or None."""
    matches = []
    for expression in expressions:
        candidates = (
            [j, sign, _constant(expression - sign * output)] for j, output in enumerate(outputs) for sign in (1, -1)
        )
        matches.append(next((m for m in candidates if m[2] is not None), None))
    return matches


def _constant(difference) -> float | None:
    """The value of ``difference`` where it is one number identically, else None: a cheap numeric screen at two
    seeded points first (different values settle it; simplify is slow, and for the crane's conditions none is fixed
    by an output but the depth), then sympy's simplify."""
    difference = sp.sympify(difference)
    symbols = sorted(difference.free_symbols, key=str)
    rng = np.random.default_rng(0)
    values = []
    for _ in range(2):
        point = {s: sp.Float(float(rng.uniform(0.3, 1.7))) for s in symbols}
        values.append(complex(difference.evalf(subs=point)))
    # The points are of order 1: a constant difference evaluates to the same number up to rounding.
    if abs(values[0] - values[1]) > 1e-9 or abs(values[0].imag) > 1e-9:
        return None
    simplified = sp.simplify(difference)
    return float(simplified) if simplified.is_number and simplified.is_real else None


def check_prescribed_conditions(problem, samples: int = PRESCRIBED_SAMPLES) -> None:
    """Before solving: the conditions that the outputs fix (:func:`_output_conditions`), checked on ``y~(t)`` over
    the maneuver (and the rest after it); raises or warns as :func:`check_conditions` does."""
    found = _output_conditions(problem)
    if not found:
        return
    trajectory = problem.trajectory
    # A trajectory is never changed: a maneuver that met these conditions for these outputs meets them again.
    passed = trajectory.passed_checks
    key = (id(problem.model.conditions), id(problem.compiled))
    if passed.get(key) == (problem.model.conditions, problem.compiled):
        return
    t = np.linspace(trajectory.t_start, trajectory.t_end, samples)
    y = trajectory(t)
    warned = False
    for condition, j, sign, offset in found:
        column = sign * y[:, j] + offset
        bad = np.flatnonzero(~(column > 0))
        if bad.size == 0:
            continue
        worst = int(np.argmin(column))
        message = _violation_message(problem, condition, t, column, bad, worst, "The prescribed motion")
        if condition.severity == "error":
            raise PhysicalValidityError(message)
        warnings.warn(message, PhysicalValidityWarning, stacklevel=4)
        warned = True
    if not warned:  # a warning is given again at the next solve
        passed[key] = (problem.model.conditions, problem.compiled)


def _violation_message(problem, condition: Condition, t, column, bad, worst, what="The motion") -> str:
    unit = f" {condition.unit}" if condition.unit else ""
    first = bad[0]
    meaning = f": {condition.meaning}" if condition.meaning else ""
    return (
        f"{what} of '{problem.name}' violates '{condition.name} > 0' first at t = {t[first]:.6g} s "
        f"({condition.name} = {column[first]:.4g}{unit} there; {bad.size} of {len(t)} time points, smallest "
        f"{column[worst]:.4g}{unit} at t = {t[worst]:.6g} s){meaning}. Change the maneuver (a longer duration, "
        f"other end points) so that the condition holds."
    )
