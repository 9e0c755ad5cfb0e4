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

from servocon.exceptions import ConvergenceError, ModelError, TrajectoryError
from servocon.model.mass import solve_mass_matrix
from servocon.solvers.buffered import BufferedFunction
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


def static_equilibrium(problem, y: np.ndarray, q_guess=None, path=()) -> tuple[np.ndarray, np.ndarray] | None:
    """``(q, u)`` with ``Phi(q) = y`` and ``g(q, 0) - k(q, 0) + B(q) u = 0`` on the branch of equilibria
    connected to ``q_guess`` (default: the model's nominal configuration), or None if that branch does not
    reach ``y``.

    Static equilibria have branches (a pendulum hangs or stands), and a Newton search started far from
    one may land on another (a hanging pendulum was found at phi = 59 pi, inverted).  So the equilibrium
    is *followed* instead: first from ``q_guess`` to the outputs it has, then through the outputs ``path``
    (e.g. samples of the prescribed motion) to ``y``, by :func:`_continue`.  The result is reported as
    found (angles are not wrapped).
    """
    residual, jacobian = _buffered_static_equations(problem)
    p = problem.parameter_vector
    q0 = problem._q(problem.model.nominal_configuration if q_guess is None else q_guess)
    z = np.concatenate([q0, _balancing_inputs(problem, q0)])
    outputs = [problem.output(q0), *(np.asarray(w, dtype=float).ravel() for w in path), np.asarray(y, float).ravel()]
    f = problem.n_coordinates
    for target in outputs:
        z = _continue(
            lambda zz, yy=target: residual(zz, yy, p)[0].ravel(order="F").copy(),
            lambda zz, yy=target: jacobian(zz, yy, p)[0].copy(),
            z,
            f,
        )
        if z is None:
            return None
    return z[:f], z[f:]


def _buffered_static_equations(problem) -> tuple[BufferedFunction, BufferedFunction]:
    """The static equations evaluated through buffers, kept with the compiled problem: a continuation calls
    them some forty times per equilibrium, and converting CasADi's arguments and results cost more than the
    evaluations (the same values: the same functions, dense)."""
    compiled = problem.compiled

    def build():
        residual, jacobian = compiled.static_equations
        return BufferedFunction(residual), BufferedFunction(jacobian)

    return compiled.functions.get(("static equations buffered",), build)


def nearest_equilibrium(problem, y: np.ndarray, q_guess) -> tuple[np.ndarray, np.ndarray] | None:
    """``(q, u)`` of a static equilibrium at outputs ``y`` by Gauss-Newton from the configuration nearest
    ``q_guess`` with those outputs: whichever branch the iteration lands on (compare
    :func:`static_equilibrium`, which follows one)."""
    residual, jacobian = problem.compiled.static_equations
    p = problem.parameter_vector
    q0 = problem.configuration_for_output(y, q_guess)
    outcome = gauss_newton(
        lambda z: np.array(residual(z, y, p)).ravel(),
        lambda z: np.array(jacobian(z, y, p)),
        np.concatenate([q0, np.zeros(problem.n_inputs)]),
    )
    f = problem.n_coordinates
    return (outcome.x[:f], outcome.x[f:]) if outcome.converged else None


def _balancing_inputs(problem, q: np.ndarray) -> np.ndarray:
    """The inputs that balance as much of the static force at ``q`` as they can (least squares)."""
    _, k, g, B = problem._dynamics(q)
    return np.linalg.lstsq(B, k - g, rcond=None)[0]


# Continuation of static equilibria: first step, smallest step and the growth after an easy step, as
# fractions of the homotopy parameter mu in [0, 1].
CONTINUATION_FIRST_STEP = 0.125
CONTINUATION_MIN_STEP = 2.0**-14
# Accepted plus rejected steps before the continuation gives up (a smooth branch takes ~10).
CONTINUATION_MAX_STEPS = 500
# Corrector: Newton iterations allowed per step (more means the step left the branch's neighbourhood),
# and the largest correction accepted, relative to the predictor's move (a larger one is a jump to
# another branch) and absolutely (pi: half a turn of an angle).
CORRECTOR_MAX_ITERATIONS = 8
CORRECTOR_RATIO = 0.5
CORRECTOR_MAX_MOVE = np.pi
# Converged: max-norm of the correction relative to 1 + |z|.
CORRECTOR_TOL = 1e-12


def _continue(residual, jacobian, z0: np.ndarray, f: int) -> np.ndarray | None:
    """A zero of ``residual`` connected to ``z0``: the Newton homotopy ``R(z) - (1 - mu) R(z0) = 0`` followed
    from ``mu = 0`` (``z = z0``) to ``mu = 1`` with a tangent predictor and a Newton corrector (minimum-norm
    least-squares steps, so that a family of neutral equilibria does not stop it).  A step whose corrector
    needs many iterations or moves far from the predictor is halved; None when the step gets too small
    (a fold of the branch: the equilibrium disappears on the way).  ``z = (q, u)``, ``q`` of size ``f``: the
    moves of ``q`` and of ``u`` are judged separately (their units differ)."""
    groups = (slice(0, f), slice(f, None))
    r0 = residual(z0)
    z, mu, step = np.array(z0, dtype=float), 0.0, CONTINUATION_FIRST_STEP
    for _ in range(CONTINUATION_MAX_STEPS):
        if mu >= 1.0:
            return z
        step = min(step, 1.0 - mu)
        tangent = np.linalg.lstsq(jacobian(z), -r0, rcond=None)[0]
        predicted = z + step * tangent
        corrected = _correct(residual, jacobian, predicted, r0, 1.0 - (mu + step))
        if corrected is not None and _near_predictor(corrected, predicted, step * tangent, groups):
            z, mu, step = corrected, (1.0 if step >= 1.0 - mu else mu + step), 2 * step
        elif step <= CONTINUATION_MIN_STEP:
            return None
        else:
            step /= 2
    return z if mu >= 1.0 else None


def _near_predictor(corrected, predicted, predictor_move, groups) -> bool:
    """The corrector stayed on the followed branch: in each group its move is at most
    ``CORRECTOR_RATIO`` of the predictor's (plus rounding), and no coordinate moved by ``CORRECTOR_MAX_MOVE``."""
    move = np.abs(corrected - predicted)
    for group in groups:
        floor = 1e-9 * (1 + np.abs(predicted[group]))  # a predictor already on the branch
        limit = CORRECTOR_RATIO * np.max(np.abs(predictor_move[group]), initial=0.0) + floor
        if np.any(move[group] > limit):
            return False
    return bool(np.all(move[groups[0]] < CORRECTOR_MAX_MOVE))


def _correct(residual, jacobian, z, r0, weight) -> np.ndarray | None:
    """Newton on ``R(z) - weight R(z0) = 0`` from the predictor ``z``."""
    for _ in range(CORRECTOR_MAX_ITERATIONS):
        r = residual(z) - weight * r0
        if not np.all(np.isfinite(r)):
            return None
        dz = np.linalg.lstsq(jacobian(z), -r, rcond=None)[0]
        z = z + dz
        if np.max(np.abs(dz) / (1 + np.abs(z))) <= CORRECTOR_TOL:
            return z
    return None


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
    if not user_given and not at_rest(problem, t0, index):
        _refuse_moving_start(problem, t0)
    if q is None:
        # The branch connected to the nominal configuration; where it folds away, whichever equilibrium a
        # Newton search finds (the start only needs to be consistent, the analysis reports the branch).
        equilibrium = static_equilibrium(problem, y0) or nearest_equilibrium(problem, y0, None)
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


# Newton iterations of a rest start from a nearby equilibrium (quadratic convergence: 3-5 suffice), and its
# stopping test: the increment at rounding level, relative to 1 + |z|.
REST_ITERATIONS = 12
REST_TOL = 4 * np.finfo(float).eps


def rest_newton(evaluate, z: np.ndarray) -> np.ndarray | None:
    """Newton on the rows of ``z`` (``S x k``, one system each) to rounding level: ``evaluate(z) -> (F, J)``
    of shapes ``S x k`` and ``S x k x k``; None where it does not converge."""
    for _ in range(REST_ITERATIONS):
        F, J = evaluate(z)
        try:
            dz = np.linalg.solve(J, -F[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return None
        z = z + dz
        if not np.all(np.isfinite(z)):
            return None
        if np.max(np.abs(dz) / (1 + np.abs(z))) <= REST_TOL:
            return z
    return None


def _refuse_moving_start(problem, t0: float) -> None:
    """A motion that does not rest at ``t0`` fixes the whole state there only on a flat problem (the flat
    parametrisation); with internal dynamics the internal state at ``t0`` is free and must be given."""
    analysis = problem.analysis()
    if analysis.internal_dynamics_dim > 0:
        raise TrajectoryError(
            f"The prescribed motion of '{problem.name}' does not start at rest at t0 = {t0:g} s, and the problem "
            f"has internal dynamics of dimension {analysis.internal_dynamics_dim}: the outputs do not determine "
            f"its state there. Give initial_state=(q0, v0) to the solve, or start the motion at rest."
        )


def at_rest(problem, t0: float, index: int) -> bool:
    """The prescribed motion rests at ``t0`` (``y~`` constant there up to the ``index``-th derivative, as before a
    rest-to-rest maneuver): a start from rest is then a static equilibrium, at rest before ``t0`` too."""
    return problem.trajectory.rests_at(t0, index)


def rest_start(problem, t0: float, q_guess, u_guess) -> InitialState | None:
    """The consistent state at ``t0`` of a motion that rests there: the static equilibrium ``Phi(q) = y~(t0)``,
    ``g(q, 0) - k(q, 0) + B(q) u = 0``, ``v = 0``, by Newton from the nearby equilibrium ``(q_guess, u_guess)``
    to rounding level; None where Newton does not converge or leaves the guess's branch (the caller then
    computes :func:`consistent_initial_state`).  Every start from rest goes through this last Newton, so
    that starts computed from different guesses agree to rounding."""
    residual, jacobian = problem.compiled.static_equations
    p = problem.parameter_vector
    y0 = problem.trajectory(np.array([float(t0)]))[0]
    f = problem.n_coordinates
    start = np.concatenate([q_guess, u_guess]).astype(float)

    def evaluate(z):
        return np.array(residual(z[0], y0, p)).T, np.array(jacobian(z[0], y0, p))[None]

    z = rest_newton(evaluate, start[None])
    if z is None:
        return None
    z = z[0]
    if np.max(np.abs(z[:f] - start[:f])) >= CORRECTOR_MAX_MOVE:
        return None  # another branch of equilibria: the full search decides
    q, u = z[:f], z[f:]
    v = np.zeros(f)
    residuals = constraint_residuals(problem, t0, q, v, u)
    if max(residuals.values()) > CONSISTENCY_RTOL:
        return None
    return InitialState(float(t0), q, v, u, accelerations(problem, q, v, u), residuals, np.zeros(0))
