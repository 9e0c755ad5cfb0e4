"""The trajectory smoothness a solve needs: chosen for the method where it is "auto", checked where it is fixed.

A rest-to-rest trajectory of smoothness ``s`` has ``s`` continuous derivatives; ``y~^(s+1)`` jumps at the ends
of the maneuver.  The inputs depend on ``y~^(index - 1)``, so they have kinks there, and a fixed-step method
whose local error needs more continuous derivatives than the solution has loses its order: the largest error
over a run then comes from the few steps at the kinks.  The rule below is the smallest smoothness, as a function
of the problem's index, realization and internal dynamics and of the method's order ``k``, that kept BDF-k at its
nominal order in the study of ``tests/test_smoothness_validity.py`` (self-convergence of ``u`` and ``q`` over
dt = 40, 20, 10, 5 ms; ``i`` is the index of DAE 11):

- orthogonal realization (DAE 15 of index 1, ODE 13): ``max(i - 1, k)``.  The arm (index 3) keeps order k with
  BDF2-4 already from ``s = k - 1`` (4.2 for BDF4 at s = 3); ``s = k`` leaves room.
- flat problems (no internal dynamics): ``i + k - 2``.  BDF4 at s = 6, 7: two-mass 3.0, 3.7 (4.3 at 8), crane
  3.4, 3.9, two-link flexible joint 2.9, 3.9; BDF2 at s = i: 1.8-2.0.  The orders 5.0 (BDF5) and 5.6 (BDF6) of
  ``tests/test_solve.py`` on the two-mass system at s = 8 fit it too.
- internal dynamics: ``i + k - 1``.  The damped chains need it: BDF4 reaches 3.4 (n = 3) and 3.3 (n = 4) at
  ``i + k - 2``, 4.0 and 3.9 at ``i + k - 1``; BDF2 1.5 and 1.8 against 2.0; backward Euler on the 4-chain 0.2
  at ``s = i - 1``.  The three-mass chain with output x2 and the damped two-mass system keep order k from
  ``i + k - 2`` on (4.0 at s = 7, 6): the rule is one above their minimum, which the index alone cannot tell.

Backward Euler on a flat problem needs only the continuity ``s = i - 1``, the
smoothness of the paper's eq. (26) for its case studies.  Pointwise solves (``flat``, and ``reduced`` without
internal dynamics) and error-controlled steps (``adaptive``, ``cvodes``) have no fixed order to keep: they need
only ``s = i - 1``, the continuity of the inputs.
"""

from __future__ import annotations

import warnings

from servocon.exceptions import ServoconWarning

# Radau IIA (3 stages) has order 5 on ODEs and index-1 DAEs; on higher index it reaches less whatever the
# trajectory (see the README), so asking for more smoothness than order 5 needs would not help.
RADAU_ORDER = 5


def nominal_order(method: str | None, adaptive: bool) -> int | None:
    """The order of a fixed-step method, or None for error-controlled steps (``cvodes``, ``adaptive``) and
    unknown methods."""
    method = method or "euler"
    if adaptive or method == "cvodes":
        return None
    if method == "euler":
        return 1
    if method == "radau":
        return RADAU_ORDER
    if method.startswith("bdf") and method[3:].isdigit():
        return int(method[3:])
    return None  # unknown: the solve refuses it with its own message


def _pointwise(analysis, formulation: str) -> bool:
    """No time stepping: the flat parametrisation, or the reduced array of a problem without internal dynamics."""
    return formulation == "flat" or (formulation == "reduced" and analysis.internal_dynamics_dim == 0)


def required_smoothness(analysis, formulation: str, method: str | None, adaptive: bool) -> tuple[int, str]:
    """The smallest smoothness that keeps the method's order, and why (see the module docstring)."""
    i = analysis.index
    continuity = max(i - 1, 1)
    k = nominal_order(method, adaptive)
    if _pointwise(analysis, formulation):
        return continuity, f"a pointwise solve needs the inputs continuous: y~ in C^{i - 1} (index {i})"
    if k is None:
        return continuity, f"error-controlled steps need the inputs continuous: y~ in C^{i - 1} (index {i})"
    if analysis.realization == "orthogonal":
        need, why = max(continuity, k), f"order {k} on an orthogonal realization (index {i}) needs y~ in C^{k}"
    elif analysis.internal_dynamics_dim == 0:
        need = max(continuity, i + k - 2)
        why = f"order {k} on a flat problem of index {i} needs y~ in C^(index + k - 2)"
    else:
        need = max(continuity, i + k - 1)
        why = f"order {k} with internal dynamics at index {i} needs y~ in C^(index + k - 1)"
    return need, why


def guaranteed_order(analysis, formulation: str, method: str | None, adaptive: bool, smoothness: int) -> int | None:
    """The order the rule guarantees the method with a trajectory of this smoothness (the rule inverted; some
    problems do better, see the module docstring), None where there is no order to keep; 0: not even the
    convergence of the largest error is guaranteed."""
    k = nominal_order(method, adaptive)
    if k is None or _pointwise(analysis, formulation):
        return None
    i = analysis.index
    if analysis.realization == "orthogonal":
        return min(k, smoothness)
    if analysis.internal_dynamics_dim == 0:
        return max(0, min(k, smoothness - i + 2))
    return max(0, min(k, smoothness - i + 1))


def _method_name(method: str | None) -> str:
    method = method or "euler"
    return {"euler": "backward Euler", "radau": "Radau IIA"}.get(method, method.upper())


def for_solve(problem, analysis, formulation: str, method: str | None, adaptive: bool):
    """The problem to solve, with its trajectory's smoothness chosen for the method where it is "auto", and the
    record of that choice for ``Result.provenance["smoothness"]``.

    The given problem is never changed: an automatic choice is a view of it on ``trajectory.with_smoothness(s)``
    that shares its compiled functions and analysis.  A fixed smoothness that limits the method's order warns
    (:class:`ServoconWarning`) with the order reached and the smoothness that would keep it.
    """
    trajectory = problem.trajectory
    need, why = required_smoothness(analysis, formulation, method, adaptive)
    # The inputs depend on y~^(index - 1): a trajectory whose derivative of that order is noise says so.
    trajectory.check_derivative_order(max(analysis.index - 1, 1), problem.name)
    if getattr(trajectory, "auto_smoothness", False) and hasattr(trajectory, "with_smoothness"):
        solved = problem._with_smoothness(need)
        return solved, {"value": need, "chosen": "auto", "reason": why}
    s = trajectory.smoothness
    record = {"value": s, "chosen": "fixed by the trajectory", "needed for the nominal order": need}
    if s is None:
        record["value"] = "infinite"
        return problem, record
    order = guaranteed_order(analysis, formulation, method, adaptive, s)
    record["guaranteed order"] = order
    k = nominal_order(method, adaptive)
    if order is not None and s >= analysis.index - 1 and order < k:
        # (s < index - 1 is refused by the solve's smoothness check, with its own message.)
        reach = "is not guaranteed to converge" if order == 0 else f"is guaranteed order {order} only"
        warnings.warn(
            f"The trajectory of '{problem.name}' has smoothness {s}: y~^({s + 1}) jumps at the ends of the "
            f"maneuver, so {_method_name(method)} (order {k}) {reach} on this problem (index {analysis.index}, "
            f"{formulation}); its largest error is made at those kinks. Smoothness {need} keeps order {k}: use "
            f"RestToRest(..., smoothness={need}) or smoothness='auto'.",
            ServoconWarning,
            stacklevel=4,
        )
    return problem, record
