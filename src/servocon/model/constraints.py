"""Passive holonomic constraints ``c(q) = 0`` of a model in redundant coordinates.

A closed kinematic loop, a rope of a crane written in Cartesian coordinates or a joint that mimics another is
described by ``n`` coordinates and ``n_c`` constraint equations ``c(q) = 0``; the model then has
``f = n - n_c`` degrees of freedom and its equations of motion carry the reactions ``lambda`` along the
constraint gradients ``C = dc/dq``::

    M(q) q'' + k(q, q') + C(q)^T lambda = g(q, q') + B(q) u,        c(q) = 0.

The reactions enter like inputs whose directions are fixed by the constraints: servocon solves such a model as
the model with the inputs ``[u, lambda]``, the input matrix ``[B, -C^T]`` and the servo-constraints
``[Phi(q) = y~(t), c(q) = 0]`` (:meth:`MechanicalModel.augmented`).  This module checks the constraints a
model is given and finds whether they can hold: at a configuration near the nominal one, with ``C`` of full
rank ``n_c`` (:func:`check_constraints_hold`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

import casadi as ca
import numpy as np
import sympy as sp

from servocon.exceptions import ModelError
from servocon.solvers.newton import gauss_newton
from servocon.symbolic.expressions import declared_symbols, parse_expression
from servocon.symbolic.graph import free_symbols
from servocon.symbolic.to_casadi import to_casadi

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
# Gauss-Newton iterations onto c(q) = 0 from the nominal configuration: a consistent set converges
# quadratically in a few; an inconsistent one stagnates (servocon.solvers.newton.gauss_newton stops there).
CONSISTENCY_ITERATIONS = 50
# A singular value of C below this, relative to its largest, makes a constraint depend on the others to rounding
# (C is evaluated in double precision from exact expressions; a true rank drop is exact, a near one at 1e-9
# would amplify rounding in the reactions by 1e9).
CONSTRAINT_RANK_RTOL = 1e-9


def checked_constraints(constraints, coordinates, velocities, parameters, taken: Sequence[str]):
    """The constraints a model is given, as ``(c, names)``: an ``n_c x 1`` sympy Matrix in the coordinates and
    parameters, and the name of each (the name of its reaction in results).

    Parameters
    ----------
    constraints:
        None (no constraints), a sequence of expressions (sympy or text; named ``lambda1``, ``lambda2``, ...), or a
        mapping ``{name: expression}``.
    coordinates, velocities, parameters:
        the model's symbols (the parameters as an iterable of Symbols).
    taken:
        names the constraints may not take (coordinates, velocities, inputs, parameters).

    Raises
    ------
    ModelError
        for an expression with velocities or unknown names, a constraint without coordinates, a name that is
        not an identifier or is taken, or as many constraints as coordinates.
    """
    if constraints is None:
        return sp.zeros(0, 1), ()
    if isinstance(constraints, str | bytes) or not isinstance(constraints, Mapping | Sequence):
        raise ModelError(
            f"constraints must be a list of expressions c(q) (each = 0) or a mapping {{name: expression}}, "
            f"got {type(constraints).__name__}."
        )
    items = (
        list(constraints.items())
        if isinstance(constraints, Mapping)
        else [(f"lambda{i + 1}", c) for i, c in enumerate(constraints)]
    )
    if not items:
        return sp.zeros(0, 1), ()
    n = len(coordinates)
    if len(items) >= n:
        raise ModelError(
            f"{len(items)} constraints for {n} coordinates leave no degree of freedom (f = n - n_c = "
            f"{n - len(items)}); a model needs fewer constraints than coordinates."
        )
    names = declared_symbols(coordinates, velocities, parameters)
    values, labels = [], []
    for name, value in items:
        if not isinstance(name, str) or not _NAME.match(name):
            raise ModelError(f"The constraint name {name!r} must be an identifier such as 'rope' or 'lambda1'.")
        if name in taken or name in labels:
            raise ModelError(
                f"The constraint name '{name}' is taken (by a coordinate, velocity, input, parameter or another "
                "constraint): it names the constraint's reaction in results. Name it apart (e.g. 'lambda_"
                f"{name}')."
            )
        expression = parse_expression(value, names, what=f"constraint '{name}'")
        used = free_symbols([expression])
        if used & set(velocities):
            named = ", ".join(sorted(map(str, used & set(velocities))))
            raise ModelError(
                f"The constraint '{name}' depends on velocities ({named}); "
                "servocon's passive constraints are holonomic: c(q) = 0 in the coordinates and parameters only."
            )
        if not used & set(coordinates):
            raise ModelError(
                f"The constraint '{name}' = {expression} does not depend on the coordinates: it constrains no "
                "motion. Remove it, or write it in the coordinates it relates."
            )
        values.append(expression)
        labels.append(name)
    return sp.Matrix(values), tuple(labels)


def constraint_functions(model) -> ca.Function:
    """``(q, p) -> (c, C)``: the constraints and their Jacobian ``C = dc/dq`` as one CasADi function of the
    coordinates and the parameter vector (in the order of ``model.parameters``)."""
    q = ca.SX.sym("q", model.n_coordinates)
    p = ca.SX.sym("p", len(model.parameters))
    symbols = dict(zip(model.coordinates, ca.vertsplit(q), strict=True))
    symbols |= dict(zip(model.parameters, ca.vertsplit(p), strict=True))
    c = to_casadi(model.constraints, symbols)
    return ca.Function("constraints", [q, p], [c, ca.jacobian(c, q)], ["q", "p"], ["c", "C"])


def check_constraints_hold(model) -> None:
    """Refuse constraints that cannot hold near the model's nominal configuration (inconsistent) or whose
    gradients are dependent there (redundant), naming the configuration, ``|c|`` and the rank of ``C``.

    Gauss-Newton with minimum-norm steps ``dq = -C^+ c`` projects the nominal configuration onto ``c(q) = 0``
    with the default parameter values; the rank of ``C`` is taken where it converged.
    """
    if not model.n_constraints:
        return
    function = constraint_functions(model)
    p = np.array([float(v) for v in model.parameters.values()], dtype=float)
    n_c = model.n_constraints

    def terms(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        values, gradients = function(q, p)
        return np.array(values, dtype=float).reshape(n_c), np.array(gradients, dtype=float).reshape(n_c, -1)

    q = np.array(model.nominal_configuration, dtype=float)
    if not all(np.all(np.isfinite(x)) for x in terms(q)):
        raise ModelError(
            f"The constraints of '{model.name}' are not finite at q = {configuration_text(model, q)}: give a "
            "nominal_configuration inside their domain."
        )
    # Minimum-norm steps dq = -C^+ c, each one reducing |c|: where it stagnates is the configuration nearest to
    # c = 0 that the refusal of an inconsistent set names.
    outcome = gauss_newton(lambda x: terms(x)[0], lambda x: terms(x)[1], q, max_iterations=CONSISTENCY_ITERATIONS)
    q = outcome.x
    c, C = terms(q)
    if not outcome.converged:
        raise ModelError(
            f"The constraints of '{model.name}' are inconsistent: no configuration near the nominal one satisfies "
            f"c(q) = 0. Gauss-Newton from nominal_configuration comes nearest at q = {configuration_text(model, q)} "
            f"with |c| = {np.linalg.norm(c):.3g} (rank of C = dc/dq there: {constraint_rank(C)} of n_c = {n_c}). "
            "Check the constraints for equations that contradict each other, or give a nominal_configuration near "
            "where they hold."
        )
    rank = constraint_rank(C)
    if rank < n_c:
        dependent = _dependent(C, model.constraint_names)
        raise ModelError(
            f"The constraints of '{model.name}' are redundant: at q = {configuration_text(model, q)}, where they hold, "
            f"C = dc/dq has rank {rank} of n_c = {n_c}, so the reactions are not unique ('{dependent}' depends on "
            "the others). Remove the dependent constraints (a closed loop's equations often repeat one)."
        )


def constraint_rank(C: np.ndarray) -> int:
    """The rank of a constraint Jacobian ``C``: its singular values above CONSTRAINT_RANK_RTOL of the largest."""
    s = np.linalg.svd(C, compute_uv=False)
    return int(np.sum(s > CONSTRAINT_RANK_RTOL * max(float(s[0]) if s.size else 0.0, np.finfo(float).tiny)))


def _dependent(C: np.ndarray, names: Sequence[str]) -> str:
    """The name of the last constraint whose gradient lies in the span of the earlier ones' (QR without
    pivoting on C^T: the first small diagonal entry)."""
    r = np.abs(np.diag(np.linalg.qr(C.T, mode="r")))
    small = np.flatnonzero(r <= CONSTRAINT_RANK_RTOL * max(float(np.max(r)), np.finfo(float).tiny))
    return names[int(small[0])] if small.size else names[-1]


def configuration_text(model, q: np.ndarray) -> str:
    return ", ".join(f"{name}={value:.6g}" for name, value in zip(model.coordinate_names, q, strict=True))
