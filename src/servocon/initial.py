"""Consistent initial values of the servo-constraint problem.

Consistent values satisfy not only ``Phi(q) = y~`` but every hidden
constraint: the derivative array of DAE (11) up to its index.  They are
computed by Gauss-Newton on that array, starting from the static equilibrium
with the outputs at ``y~(t0)`` (or from the state the user gives), and then
checked at position, velocity and acceleration level.  For flat problems they
are unique; for non-flat ones the internal state is the one nearest to the
starting guess (rest, by default).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from servocon.exceptions import ConvergenceError, ModelError
from servocon.mass import solve_mass_matrix
from servocon.solvers.newton import gauss_newton

# Largest accepted residual of a consistent initial state at each constraint
# level, relative to 1 + |y~^(j)|: far above rounding, far below any error a
# solver could recover from.
CONSISTENCY_RTOL = 1e-9


@dataclass(frozen=True)
class InitialState:
    t0: float
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    a: np.ndarray
    residuals: dict[str, float]
    array_point: np.ndarray  # consistent (x, x', ..., x^(level+1)) of the derivative array at the index level


def static_equilibrium(problem, y: np.ndarray, q_guess=None) -> tuple[np.ndarray, np.ndarray] | None:
    """``(q, u)`` with ``Phi(q) = y`` and ``g(q, 0) - k(q, 0) + B(q) u = 0``, or None if there is none nearby."""
    f, m = problem.n_coordinates, problem.n_inputs
    residual, jacobian = problem.compiled.static_equations
    p = problem.parameter_vector
    q0 = problem.configuration_for_output(y, q_guess)
    outcome = gauss_newton(
        lambda z: np.array(residual(z, y, p)).ravel(),
        lambda z: np.array(jacobian(z, y, p)),
        np.concatenate([q0, np.zeros(m)]),
    )
    if not outcome.converged:
        return None
    return outcome.x[:f], outcome.x[f:]


def accelerations(problem, q, v, u) -> np.ndarray:
    """``a = M^-1 (g - k + B u)`` of eq. (1)."""
    M, k, g, B = problem._dynamics(q, v)
    return solve_mass_matrix(problem, M, g - k + B @ u, q)


def constraint_residuals(problem, t: float, q, v, u) -> dict[str, float]:
    """Max-norm of the servo-constraints (2)-(4) at one point, relative to 1 + |y~^(j)|."""
    d = problem.trajectory.derivatives(t, 2)[:, 0, :]
    Phi, H, h = problem._outputs(q, v)
    a = accelerations(problem, q, v, u)
    levels = {"position": Phi - d[0], "velocity": H @ v - d[1], "acceleration": H @ a + h - d[2]}
    return {k: float(np.max(np.abs(r) / (1 + np.abs(d[j])))) for j, (k, r) in enumerate(levels.items())}


def consistent_initial_state(problem, t0: float, index: int, q=None, v=None) -> InitialState:
    """Consistent ``(q, v, u, a)`` at ``t0``; see the module docstring.

    ``q`` and ``v`` (optional) give the starting guess of the internal state
    of a non-flat problem; they must be consistent themselves up to the
    tolerance, otherwise :class:`ModelError` names the violated level.
    """
    f, m = problem.n_coordinates, problem.n_inputs
    y0 = problem.trajectory(t0)
    user_given = q is not None or v is not None
    if q is None:
        equilibrium = static_equilibrium(problem, y0)
        q_guess, u_guess = equilibrium if equilibrium is not None else (problem.configuration_for_output(y0), None)
    else:
        q_guess, u_guess = problem._q(q), None
    v_guess = np.zeros(f) if v is None else problem._v(v)
    u_guess = np.zeros(m) if u_guess is None else u_guess
    array = problem.compiled.derivative_array
    n = array.n
    residual, jacobian = array.functions(index)
    Y = problem.trajectory.derivatives(t0, index)[:, 0, :].ravel()
    p = problem.parameter_vector
    z0 = np.concatenate([q_guess, v_guess, u_guess, np.zeros(n * (index + 1))])
    # A given state is kept: only u and the derivatives are unknown.  Otherwise
    # the whole point moves (minimum-norm) to the nearest consistent one.
    free = slice(2 * f, None) if user_given else slice(0, None)

    def full(z_free):
        z = z0.copy()
        z[free] = z_free
        return z

    outcome = gauss_newton(
        lambda zf: np.array(residual(full(zf), Y, p)).ravel(),
        lambda zf: np.array(jacobian(full(zf), Y, p))[:, free],
        z0[free],
        tol=1e-13,
        acceptable=1e-10,  # rounding floor of high-level arrays; the result is checked below
    )
    if not outcome.converged:
        if user_given:
            given = constraint_residuals(problem, t0, q_guess, v_guess, u_guess)
            raise ModelError(
                f"The given initial state violates the servo-constraints or their hidden consequences at "
                f"t0 = {t0} s (relative residuals {', '.join(f'{k} {r:.2e}' for k, r in given.items())}). "
                f"Give q0, v0 with Phi(q0) = y~(t0), H v0 = y~'(t0) and, for tangential realizations, the "
                f"hidden constraints; or leave initial_state unset to start from rest."
            )
        raise ConvergenceError(
            f"No consistent initial state of '{problem.name}' at t0 = {t0} s was found (Gauss-Newton on the "
            f"derivative array stopped with residual {outcome.residual_norm:.3e}). Give initial_state=(q, v) "
            f"nearer to the prescribed motion, or check the trajectory's start."
        )
    x0 = full(outcome.x)[:n]
    q0, v0, u0 = x0[:f], x0[f : 2 * f], x0[2 * f :]
    residuals = constraint_residuals(problem, t0, q0, v0, u0)
    worst = max(residuals, key=residuals.get)
    if residuals[worst] > CONSISTENCY_RTOL:
        raise ConvergenceError(
            f"The computed initial state of '{problem.name}' violates the {worst}-level servo-constraint by "
            f"{residuals[worst]:.2e} (relative); the derivative array is ill-conditioned at t0 = {t0} s."
        )
    return InitialState(float(t0), q0, v0, u0, accelerations(problem, q0, v0, u0), residuals, full(outcome.x))
