"""From a computed motion ``(t, q, v, u)`` to a :class:`Result`: the model's terms along it, the
servo-constraint residuals, the physical validity checks and the provenance.  Every route ends here."""

from __future__ import annotations

import numpy as np

from servocon.model.conditions import check_conditions
from servocon.model.limits import check_limits
from servocon.model.mass import solve_mass_matrix
from servocon.results.along import Rows, evaluate, joined_motion, same_view, without_subnormals
from servocon.results.result import Result, SolverStats
from servocon.version import __version__

# y~ and its derivatives evaluated once per grid, for the residuals (two) and the independent check (three).
REFERENCE_LEVELS = 3


class ModelTerms(tuple):
    """``(M, k, g, B)`` of eq. (1) along a motion, with what the same compiled call gave: ``decoupling`` (the
    scaled ``Y`` of :mod:`servocon.analysis.singularity`), ``conditions`` (the values of the model's conditions, None
    without conditions), ``reference`` (``y~`` and its first :data:`REFERENCE_LEVELS` derivatives at the
    motion's times) and ``residuals`` (position, velocity, acceleration), the last two None without times;
    ``jit``: where the call ran (:func:`~servocon.symbolic.jit.machine_code`'s argument), for the check's own
    compiled functions to run alike; ``motion``: ``(q, v, [q, v])``, the arrays the terms were evaluated at and
    their :func:`~servocon.results.along.joined_motion` (the check reads the returned ``q, v`` from it where
    they are these very arrays); ``inputs``: ``(U, [U])``, the inputs the terms were evaluated at as the caller
    gave them, and the C-contiguous copy the call read (subnormal numbers zero);
    ``check``: the independent check's row terms where the call evaluated them too (what ``motion_terms``'s
    ``check`` made of their values), else None."""

    def __new__(
        cls, M, k, g, B, decoupling=None, conditions=None, reference=None, residuals=None, jit=None, motion=None,
        inputs=None, check=None,
    ):  # fmt: skip
        terms = super().__new__(cls, (M, k, g, B))
        terms.decoupling, terms.conditions, terms.reference = decoupling, conditions, reference
        terms.residuals, terms.jit, terms.motion = residuals, jit, motion
        terms.inputs, terms.check = inputs, check
        return terms

    def evaluated_at(self, result) -> bool:
        """Whether these terms were evaluated at ``result``'s own arrays: its ``q`` and ``v`` are the very arrays
        given (:attr:`motion`), its inputs and reactions views of the very ``U`` given (:attr:`inputs`), so that
        the joined motion and the contiguous inputs hold the Result's numbers."""
        if self.motion is None or self.inputs is None:
            return False
        if self.motion[0] is not result.q or self.motion[1] is not result.v:
            return False
        given, n_u = self.inputs[0], result.u.shape[1]
        return same_view(result.u, given[:, :n_u]) and same_view(result.reactions, given[:, n_u:])


def _accelerations(problem, values, U, Q, t) -> tuple[np.ndarray, bool]:
    """The compiled call's accelerations, with numpy's solve (and its ModelError naming a singular ``M``)
    at finite rows where the compiled solve gave no finite value; and whether numpy solved any."""
    A = values.A[..., 0]
    if np.isfinite(A).all():
        return A, False
    rows = ~np.isfinite(A).all(axis=1) & np.isfinite(values.M).all(axis=(1, 2)) & np.isfinite(U).all(axis=1)
    if not rows.any():
        return A, False
    rhs = values.g[rows] - values.k[rows] + values.B[rows] @ U[rows][..., None]
    times = None if t is None else np.asarray(t)[rows]
    A[rows] = solve_mass_matrix(problem, values.M[rows], rhs, Q[rows], times)[..., 0]
    return A, True


_PRESCRIBED: dict = {}  # (trajectory structure, order) -> Rows of its template


def prescribed_motion(trajectory, t: np.ndarray, order: int, jit: bool | None) -> np.ndarray:
    """``trajectory.derivatives(t, order)``; in machine code (the trajectory's template mapped over rows) when
    ``jit`` and the trajectory has one: much faster than numpy, equal to rounding."""
    template = trajectory.symbolic_template(order) if jit else None
    if template is None:
        return trajectory.derivatives(t, order)
    key = (trajectory.structure, order)
    if key not in _PRESCRIBED:
        _PRESCRIBED[key] = Rows(template)
    (stacked,) = _PRESCRIBED[key](np.asarray(t, dtype=float)[:, None], p=trajectory.data(), jit=jit)
    m = trajectory.n_outputs
    return stacked[:, :, 0].reshape(len(t), order + 1, m).transpose(1, 0, 2)


def motion_terms(problem, Q, V, U, t=None, jit: bool | None = None, check=None):
    """Outputs, constraint terms, accelerations and the terms ``(M, k, g, B)`` of eq. (1) at every row (times
    ``t``), in one compiled call (machine code where cached or ``jit``): ``(Phi, H, h, A, terms)``, ``terms``
    a :class:`ModelTerms` (with the residuals against the prescribed motion where ``t`` is given).

    ``check``: where the independent check will follow, a function of ``(problem, t, [q, v], |[q, v]|,
    reference, jit)`` (:func:`servocon.verification.riding.riding_check`) that gives the check's row terms to
    evaluate in the same call (as :func:`~servocon.results.along.evaluate` takes them, with a method
    ``evaluated(values)`` that keeps their values), or None where it cannot; needs ``t``."""
    reference = None if t is None else prescribed_motion(problem.trajectory, t, REFERENCE_LEVELS, jit)
    # Subnormal numbers (the ~1e-320 velocities a BDF loop leaves at rest) cost ~100 cycles per operation; as
    # zeros they change no term by more than 1e-308.
    given, given_inputs = (Q, V), U
    motion, magnitude = joined_motion(np.asarray(Q, dtype=float), np.asarray(V, dtype=float), magnitude=True)
    f = motion.shape[1] // 2
    Q, V = motion[:, :f], motion[:, f:]
    U = without_subnormals(np.ascontiguousarray(U, dtype=float))
    riding = None if check is None or reference is None else check(problem, t, motion, magnitude, reference, jit)
    values = evaluate(problem, motion, U, None if reference is None else reference[2], jit, riding)
    A, patched = _accelerations(problem, values, U, Q, t)
    residuals = None
    if reference is not None:
        Phi, H = values.Phi[..., 0], values.H
        # Position and velocity residuals as numpy rounds them (they are rounding-level for most routes, and
        # the check's tracking error is their maximum); the acceleration residual from the compiled call.
        # H v by einsum: matmul over a stack of small matrices pays a call per matrix (crane, 4501 rows of
        # 2 x 3: 0.43 against 0.18 ms); the two differ in rounding only.
        acceleration = values.acceleration_residual[..., 0]
        if patched:
            acceleration = (H @ A[..., None])[..., 0] + values.h[..., 0] - reference[2]
        residuals = (Phi - reference[0], np.einsum("nij,nj->ni", H, V) - reference[1], acceleration)
    terms = ModelTerms(
        values.M, values.k, values.g, values.B, values.decoupling, values.conditions, reference, residuals, jit,
        (*given, motion), (given_inputs, U), None if riding is None else riding.evaluated(values.check),
    )  # fmt: skip
    return values.Phi[..., 0], values.H, values.h[..., 0], A, terms


def build_result(
    problem, t, Q, V, U, stats: SolverStats, provenance: dict, batched=None, reference=None, terms=None
) -> Result:
    """A :class:`Result` with the servo-constraint residuals of the motion ``(t, Q, V, U)``; ``batched``
    (``(Phi, H, h, A)``), ``reference`` (``trajectory.derivatives(t, 2)``) and ``terms`` (the
    :class:`ModelTerms` of :func:`motion_terms`, with the residuals and condition values) where the caller
    has them already."""
    if batched is None:
        Phi, H, h, A, terms = motion_terms(problem, Q, V, U, t)
    else:
        Phi, H, h, A = batched
    residuals = getattr(terms, "residuals", None)
    if reference is None:
        known = getattr(terms, "reference", None)
        reference = known if known is not None else problem.trajectory.derivatives(t, 2)
    elif residuals is not None:
        residuals = None  # the caller's reference wins
    d = reference
    if residuals is None:
        residuals = (Phi - d[0], (H @ V[..., None])[..., 0] - d[1], (H @ A[..., None])[..., 0] + h - d[2])
    # The model's physical validity: raises or warns.
    conditions = check_conditions(problem, t, Q, V, U, A, getattr(terms, "conditions", None))
    if conditions:
        provenance["conditions"] = conditions
    limits = check_limits(problem, t, V, U)  # the actuator limits: warns
    if limits:
        provenance["limits"] = limits
    n_u = problem.model.n_actuators  # the inputs the user applies; the reactions of passive constraints after them
    if problem.model.reactions:
        provenance["reactions"] = list(problem.model.reactions)  # how a saved table's columns split (table_reading)
    return Result(
        t=t,
        q=Q,
        v=V,
        u=U[:, :n_u],
        reactions=U[:, n_u:],
        reaction_names=list(problem.model.reactions),
        y=Phi,
        y_ref=d[0],
        position_residual=residuals[0],
        velocity_residual=residuals[1],
        acceleration_residual=residuals[2],
        coordinate_names=problem.model.coordinate_names,
        input_names=problem.model.input_names[:n_u],
        output_names=problem.output_names,
        stats=stats,
        provenance=provenance,
    )


def provenance(problem, formulation: str, method: str | None, dt, t0: float, t_end: float, **details) -> dict:
    """What produced a Result: model, parameters, formulation, method, step, times, version, and details."""
    return {
        "model": problem.name,
        "parameters": dict(problem.parameters),
        "formulation": formulation,
        "method": method,
        "dt": dt,
        "t0": t0,
        "t_end": t_end,
        "maneuver_end": problem.trajectory.t_end,
        "servocon": __version__,
        **details,
    }
