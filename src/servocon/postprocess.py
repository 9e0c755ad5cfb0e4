"""From a computed motion ``(t, q, v, u)`` to a :class:`Result`: the model's terms along it, the
servo-constraint residuals, the physical validity checks and the provenance.  Every route ends here."""

from __future__ import annotations

from servocon.mass import solve_mass_matrix
from servocon.result import Result, SolverStats
from servocon.validity import check_conditions
from servocon.version import __version__


def motion_terms(problem, Q, V, U, t=None):
    """Outputs, constraint terms, accelerations and the terms ``(M, k, g, B)`` of eq. (1) at every row (times
    ``t``), in one compiled call: ``(Phi, H, h, A, (M, k, g, B))``."""
    Phi, H, h, M, k, g, B = problem.compiled.along(Q, V, problem.parameter_vector)
    rhs = g[..., 0] - k[..., 0] + (B @ U[..., None])[..., 0]
    A = solve_mass_matrix(problem, M, rhs[..., None], Q, t)[..., 0]
    return Phi[..., 0], H, h[..., 0], A, (M, k, g, B)


def build_result(problem, t, Q, V, U, stats: SolverStats, provenance: dict, batched=None, reference=None) -> Result:
    """A :class:`Result` with the servo-constraint residuals of the motion ``(t, Q, V, U)``; ``batched``
    and ``reference`` (``trajectory.derivatives(t, 2)``) where the caller has them already."""
    Phi, H, h, A = batched if batched is not None else motion_terms(problem, Q, V, U)[:4]
    d = problem.trajectory.derivatives(t, 2) if reference is None else reference
    conditions = check_conditions(problem, t, Q, V, U, A)  # the model's physical validity: raises or warns
    if conditions:
        provenance["conditions"] = conditions
    return Result(
        t=t,
        q=Q,
        v=V,
        u=U,
        y=Phi,
        y_ref=d[0],
        position_residual=Phi - d[0],
        velocity_residual=(H @ V[..., None])[..., 0] - d[1],
        acceleration_residual=(H @ A[..., None])[..., 0] + h - d[2],
        coordinate_names=problem.model.coordinate_names,
        input_names=problem.model.input_names,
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
