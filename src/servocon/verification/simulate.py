"""Forward simulation of the plant, eq. (1), driven by given inputs, as a Result: the options and the Result
around :func:`servocon.verification.plant.integrate`.

Used to check a feedforward: the inputs ``u(t)`` computed by
:func:`servocon.routes.choose.solve`, fed into the equations of motion from the
computed initial state, must reproduce ``y~(t)`` up to the accuracy of the
inverse solution and the forward integration, and up to what the internal
dynamics does with those errors (open-loop: a marginally stable internal
dynamics lets errors persist, an unstable one amplifies them).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from servocon.checks import _items, _kind, check_initial_state, choice, keyword_options, real, real_vector
from servocon.exceptions import ConvergenceError, OptionError
from servocon.results.postprocess import build_result, provenance
from servocon.results.result import Result, SolverStats
from servocon.verification.checks import followed_problem
from servocon.verification.plant import input_interpolant, integrate, singular_mass_check

# The integrators of scipy's solve_ivp.
SIMULATION_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")


def check_simulate_options(problem, *, inputs, t_span, initial_state, t_eval, method, rtol, atol) -> None:
    """The options of :func:`servocon.verification.simulate.simulate`, checked before scipy sees them."""
    if not (isinstance(inputs, Result) or callable(inputs)):
        raise OptionError(f"inputs must be a servocon Result or a function u(t), got {inputs!r} ({_kind(inputs)}).")
    choice("method", method, SIMULATION_METHODS, allow_none=False)
    real("rtol", rtol, positive=True)
    real("atol", atol, positive=True)
    if t_span is not None:
        span = _items(t_span)
        if span is None or len(span) != 2 or isinstance(t_span, str):
            raise OptionError(f"t_span must be a pair (t0, t1) of times, got {t_span!r}.")
        if not real("t_span[0]", span[0]) < real("t_span[1]", span[1]):
            raise OptionError(f"t_span = {tuple(span)} must end after it starts.")
    if initial_state is not None:
        check_initial_state(problem, initial_state)
    if t_eval is not None:
        real_vector("t_eval", t_eval, None, OptionError)


@keyword_options
def simulate(
    problem,
    inputs: Result | Callable[[float], np.ndarray],
    t_span: tuple[float, float] | None = None,
    initial_state: tuple | None = None,
    t_eval: np.ndarray | None = None,
    method: str = "DOP853",
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> Result:
    """Integrate ``M(q) v' = g - k + B(q) u(t)``, ``q' = v`` with scipy's ``solve_ivp``.

    ``inputs`` is a Result (its inputs are interpolated with a cubic
    spline, and its first state is the default initial state and its grid
    the default output grid) or a function ``u(t)``.  Returns a Result whose
    residuals are the tracking errors of the outputs at position, velocity
    and acceleration level.
    """
    check_simulate_options(
        problem, inputs=inputs, t_span=t_span, initial_state=initial_state, t_eval=t_eval, method=method, rtol=rtol,
        atol=atol,
    )  # fmt: skip
    f = problem.n_coordinates
    if isinstance(inputs, Result):
        problem = followed_problem(problem, inputs)
        u_of_t = input_interpolant(inputs)
        t_span = t_span or (inputs.t[0], inputs.t[-1])
        t_eval = inputs.t if t_eval is None else t_eval
        if initial_state is None:
            initial_state = (inputs.q[0], inputs.v[0])
    else:
        u_of_t = inputs
        if t_span is None or initial_state is None:
            raise OptionError("simulate() with an input function needs t_span and initial_state=(q0, v0).")
    q0, v0 = (np.asarray(x, dtype=float) for x in initial_state)
    start = time.perf_counter()
    x0, check = np.concatenate([q0, v0]), singular_mass_check(problem)
    solution = integrate(problem, lambda t, x: u_of_t(t), t_span, x0, t_eval, method, rtol, atol, check)
    if not solution.success:
        raise ConvergenceError(f"The forward simulation failed at t = {solution.t[-1]:.6g} s: {solution.message}")
    X = solution.y.T
    # The spline takes the whole grid at once; a user's function is called point by point.
    U = u_of_t(solution.t) if isinstance(inputs, Result) else np.array([u_of_t(t) for t in solution.t])
    if getattr(solution, "reactions", None) is not None:  # a constrained plant: its own reactions, after the actuators
        U = np.hstack([np.asarray(U).reshape(solution.t.size, -1)[:, : problem.model.n_actuators], solution.reactions])
    stats = SolverStats(steps=int(solution.t.size), wall_time=time.perf_counter() - start)
    info = provenance(problem, "forward simulation", method, None, t_span[0], t_span[1], rtol=rtol, atol=atol)
    return build_result(problem, solution.t, X[:, :f], X[:, f:], U, stats, info)
