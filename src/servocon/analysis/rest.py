"""The rest configurations of a servo-constraint problem: static equilibria followed along the motion, the
zero dynamics linearised there, and control singularities at rest (used by :mod:`servocon.analysis.structure`)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from servocon.analysis.initial import static_equilibrium
from servocon.analysis.singularity import (
    RANK_RTOL,
    decoupling_singular_values,
    numerical_rank,
    rank_from_values,
    scaled_output_jacobian,
)


def rest_singularity_notes(problem, p: int, rests: dict) -> tuple[list[str], dict[str, float]]:
    """Notes on control singularities at the rest configurations ``rests`` ({label: q}): Y of rank below
    ``p`` (the inputs lose their action on the outputs there), or H of rank below m; and the gap of
    each rest's rank of Y (keys "Y at <label>")."""
    notes, gaps = [], {}
    for label, q in rests.items():
        M, _, _, B = problem._dynamics(q)
        H = problem.output_jacobian(q)
        values = decoupling_singular_values(H, M, B).singular_values
        rank, gaps[f"Y at {label}"] = rank_from_values(values, RANK_RTOL)
        where = f"at rest at the {label} of the motion (q = {np.round(q, 6).tolist()})"
        if rank < p:
            notes.append(
                f"control singularity {where}: rank(H M^-1 B) = {rank} < p = {p} (singular value {p} is "
                f"{values[p - 1]:.1e} of the size of its factors). Y is singular where the motion rests, so the "
                f"inputs there are not determined by the outputs; solve() refuses with ControlSingularityError. "
                f"Choose another output point (one for which Y does not vanish at rest)."
            )
        if numerical_rank(scaled_output_jacobian(H, M), RANK_RTOL, scale=1.0) < problem.n_inputs:
            notes.append(
                f"control singularity {where}: H = dPhi/dq loses rank, so no partition q_a has det(H_a) != 0; "
                f"choose other outputs."
            )
    return notes, gaps


def equilibria_along_motion(problem, samples: int) -> list:
    """The static equilibria ``(q, u)`` with the outputs at ``samples`` points of the prescribed motion,
    followed from the nominal configuration and then from sample to sample, so that all lie on the branch
    of equilibria the motion stays on (a hanging pendulum stays hanging); None from the first sample the
    branch does not reach."""
    traj = problem.trajectory
    outputs = traj(np.linspace(traj.t_start, traj.t_end, samples))
    equilibria = [static_equilibrium(problem, outputs[0])]
    for y in outputs[1:]:
        previous = equilibria[-1]
        equilibria.append(None if previous is None else static_equilibrium(problem, y, q_guess=previous[0]))
    return equilibria


def rest_equilibria(equilibria: list):
    """The static equilibria at the start and at the end of the motion, ``((q, u) | None, (q, u) | None)``,
    from :func:`equilibria_along_motion`: the start followed from the nominal configuration (as the
    consistent start of solve() is), the end through the motion -- where the motion actually ends."""
    return equilibria[0], equilibria[-1]


def zero_dynamics(problem, equilibrium) -> tuple[np.ndarray | None, str | None]:
    """Eigenvalues of the zero dynamics linearised at the rest ``equilibrium = (q, u)`` at the final outputs."""
    if equilibrium is None:
        y_rest = problem.trajectory(problem.trajectory.t_end)
        return None, (
            f"no static equilibrium with the outputs at rest at {np.round(y_rest, 6).tolist()} was found on the "
            f"branch the motion starts on (it folds or ends on the way); the stability of the internal dynamics "
            f"is undetermined."
        )
    import scipy.linalg  # here: ~0.35 s to import, and a solve whose analysis is cached needs none of it

    A, E = zero_dynamics_pencil(problem, equilibrium)
    # Each row of the pencil over its largest entry: the equations of motion carry the model's mass unit, the
    # kinematic and output rows do not, and QZ's backward error is relative to the whole pencil (masses 1e11 kg
    # put 1e-4 on the arm's imaginary-axis pair).  A row scaling multiplies E z' = A z through: the same
    # eigenvalues.
    size = np.maximum(np.max(np.abs(A), axis=1), np.max(np.abs(E), axis=1))
    scale = 1.0 / np.where(size > 0, size, 1.0)
    A, E = A * scale[:, None], E * scale[:, None]
    alpha_beta = scipy.linalg.eig(A, E, right=False, homogeneous_eigvals=True)
    alpha, beta = alpha_beta
    finite = np.abs(beta) > 1e-9 * np.maximum(np.abs(alpha), 1.0)
    return alpha[finite] / beta[finite], None


def zero_dynamics_pencil(problem, equilibrium) -> tuple[np.ndarray, np.ndarray]:
    """The pencil ``(A, E)`` of the motion linearised at the rest ``equilibrium = (q, u)`` with the outputs held,
    ``E z' = A z`` over ``z = (dq, dv, du)``: ``dq' = dv``, ``M dv' = dF/dq dq + dF/dv dv + B du`` (``F = g - k``)
    and ``H dq = 0``.  Its finite eigenvalues are the zero dynamics'."""
    f, m = problem.n_coordinates, problem.n_inputs
    q_e, u_e = equilibrium
    linear = problem.compiled.functions.get(("linearised motion",), lambda: _linearised_motion(problem.compiled, m))
    dFq, dFv, Bn, Mn, Hn = (np.array(a) for a in linear(q_e, np.zeros(f), u_e, problem.parameter_vector))
    n = 2 * f + m
    A = np.zeros((n, n))
    E = np.zeros((n, n))
    A[:f, f : 2 * f] = np.eye(f)
    E[:f, :f] = np.eye(f)
    A[f : 2 * f, :f], A[f : 2 * f, f : 2 * f], A[f : 2 * f, 2 * f :] = dFq, dFv, Bn
    E[f : 2 * f, f : 2 * f] = Mn
    A[2 * f :, :f] = Hn
    return A, E


def _linearised_motion(compiled, m: int) -> ca.Function:
    """``(q, v, u, p) -> (dF/dq, dF/dv, B, M, H)`` with ``F = g - k + B u`` (built once per compiled problem)."""
    q, v, pp = compiled.q, compiled.v, compiled.p
    u = ca.SX.sym("u", m)
    M, k, g, B = compiled.dynamics(q, v, pp)
    _, H, _ = compiled.outputs(q, v, pp)
    force = g - k + ca.mtimes(B, u)  # = M v' (eq. 1)
    return ca.Function("linear", [q, v, u, pp], [ca.jacobian(force, q), ca.jacobian(force, v), B, M, H])
