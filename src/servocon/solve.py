"""``problem.solve(...)``: formulation -> solver -> Result."""

from __future__ import annotations

import dataclasses
import sys
import time
import warnings

import casadi as ca
import numpy as np

from servocon import smoothness
from servocon.certainty import require_certain
from servocon.exceptions import (
    ConvergenceError,
    OptionError,
    RealizationError,
    ServoconWarning,
    TrajectoryError,
    VerificationWarning,
)
from servocon.formulations import BUILDERS, choose_partition
from servocon.formulations.base import exogenous_function
from servocon.initial import consistent_initial_state
from servocon.mass import singular_mass_matrix
from servocon.postprocess import build_result, motion_terms, provenance
from servocon.result import Result, SolverStats
from servocon.singularity import check_along, check_start, explain_failure, mass_matrix_rank
from servocon.solvers.bdf import BDF
from servocon.solvers.newton import NewtonOptions
from servocon.solvers.radau import RadauIIA
from servocon.validation import check_solve_options, keyword_options, time_grid
from servocon.validity import check_prescribed_conditions

METHODS = ["euler", "bdf2", "bdf3", "bdf4", "bdf5", "bdf6", "radau", "cvodes"]
FORMULATIONS = [*BUILDERS, "flat", "reduced", "auto"]
# "auto" uses DAE (15) while its index (that of DAE 11 minus two) is at most
# this: BDF and Radau keep (or nearly keep) their orders there.
AUTO_PROJECTION_MAX_INDEX = 2
# From this index on, BDF-k (k > 1) and Radau IIA are dominated by rounding
# noise amplified like dt^-(index-1) (measured on the two-mass system, DAE 11).
HIGH_INDEX = 5
# Largest index of a system that runs in compiled blocks by default.
COMPILED_MAX_INDEX = 3
# Steps from which compiling to machine code (0.5-2 s) pays off by default.
JIT_MIN_STEPS = 200_000


def _run_compiled(solver, progress, jit: bool | None):
    """The fixed-step BDF solve in compiled blocks, or None where it cannot run or a step failed
    (the Python loop then runs, and explains a failure).  ``jit=None``: machine code when it pays
    (many steps) or is already cached."""
    from servocon.solvers import compiled as blocks
    from servocon.solvers.base import SolverOutput

    start = time.perf_counter()
    t0, t_end, dt, k = solver.t0, solver.t_end, solver.dt, solver.order
    depth = blocks.history_depth(k)
    steps = int(round((t_end - t0) / dt))
    if abs(t0 + steps * dt - t_end) > 1e-9 * dt or steps < depth:
        return None  # t_end off the grid: the Python loop handles the short last step
    # Starting steps as the Python method takes them (Radau IIA for BDF-k, k > 1), until the
    # compiled predictor has its history.
    for _ in range(depth - 1):
        solver.step()
    history = np.array(solver.states[::-1][:depth])
    times = t0 + dt * np.arange(depth, steps + 1)
    scaling = blocks.step_scales(
        solver.system, k, history, dt, solver.system.exogenous(times[:1])[0], solver.step_equations
    )
    if jit is None and steps >= JIT_MIN_STEPS:
        jit = True
    loop = blocks.compiled_block(solver.system, k, scaling, jit=jit)
    run = blocks.run_blocks(
        loop,
        history,
        times,
        dt,
        solver.system.exogenous,
        None if progress is None else (lambda done: progress(times[done - 1])),
    )
    if not np.all(run.errors <= blocks.FAILURE_RESIDUAL):
        return None
    t = np.concatenate([solver.times, times])
    x = np.vstack([np.array(solver.states), run.x])
    stats = SolverStats(
        steps=steps,
        jacobian_evaluations=solver.jacobians + int(run.jacobians.sum()),
        wall_time=time.perf_counter() - start,
    )  # compiled Newton iterations are not counted
    return SolverOutput(
        t=t, x=x, stats=stats, compiled="machine code" if loop.machine_code else "CasADi virtual machine"
    )


def _solver_class(method: str):
    if method == "radau":
        return RadauIIA, {}
    if method == "euler":
        return BDF, {"order": 1}
    if method.startswith("bdf") and method[3:].isdigit() and 2 <= int(method[3:]) <= 6:
        return BDF, {"order": int(method[3:])}
    raise OptionError(f"Unknown method '{method}'. Methods: {', '.join(METHODS)}.")


def _progress_bar(enabled, t0, t_end):
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=t_end - t0, unit="s", unit_scale=True, desc="servocon solve", leave=False)
    state = {"t": t0}

    def update(t):
        bar.update(t - state["t"])
        state["t"] = t

    return bar, update


def _needed_rank(analysis, formulation: str) -> int:
    """The rank of Y the route's structure is built on: m for ODE (13), else the analysed p (index and
    internal dynamics change where rank Y drops below it)."""
    return analysis.m if formulation == "ode" else analysis.p


@keyword_options
def solve(
    problem,
    formulation: str | None = None,
    method: str | None = None,
    dt: float = 1e-3,
    t_end: float | None = None,
    partition=None,
    initial_state=None,
    adaptive: bool = False,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    newton: NewtonOptions | None = None,
    progress: bool | None = None,
    compiled: bool | None = None,
    trust_analysis: bool = False,
    verify: bool = True,
) -> Result:
    """Compute ``q(t)``, ``v(t)`` and the feedforward ``u(t)`` realizing the servo-constraints.

    Parameters
    ----------
    formulation:
        ``"projection"`` (DAE 15, any realization), ``"coordinates"``
        (DAE 18), ``"ode"`` (eq. 13, orthogonal realization only),
        ``"index3"`` (the initial DAE 11, for comparison), ``"flat"`` (the
        flat parametrisation (21), computed pointwise from the derivative
        array; flat problems), ``"reduced"`` (the reduced derivative array:
        hidden constraints exact, internal dynamics by BDF; any index) or
        ``"auto"``: ``flat`` for flat problems, ``projection`` when DAE (15)
        has index <= 2, ``reduced`` otherwise.  Default: the problem's
        ``default_formulation`` (``projection`` for the paper's case studies,
        ``auto`` otherwise).
    method:
        ``"euler"`` (backward Euler, schemes 19/20; default), ``"bdf2"`` ...
        ``"bdf6"``, ``"radau"`` (Radau IIA, order 5; not for ``reduced``),
        ``"cvodes"`` (``formulation="ode"`` only: SUNDIALS CVODES with error
        control at ``rtol``/``atol``, output every ``dt``).
        ``flat`` takes no method: it is a pointwise solve.
    dt:
        the step (the initial step if ``adaptive``).
    t_end:
        end time; default: the problem's ``default_t_end``.
    partition:
        names of the ``m`` actuated coordinates ``q_a`` for ``projection``
        and ``coordinates``; chosen automatically if None.
    initial_state:
        ``(q0, v0)`` of a non-flat problem's internal state; default: rest.
    adaptive, rtol, atol:
        error-controlled steps (``method="radau"``), tolerances on the
        differential components.
    newton:
        :class:`~servocon.solvers.newton.NewtonOptions`.
    progress:
        show a progress bar; default: when standard error is a terminal.
    compiled:
        run fixed-step BDF in compiled blocks of steps (default for BDF
        methods; see :mod:`servocon.solvers.compiled`); ``False`` runs the
        Python loop.  A compiled step that fails is re-run by the Python loop,
        which reports where and why.
    trust_analysis:
        act on an analysis whose rank decisions were too close to call (``Analysis.certain`` is False);
        without it such a solve raises :class:`~servocon.exceptions.UncertainAnalysisError`.
    verify:
        check the Result independently of the scheme (:func:`servocon.verification.verify`: equations of
        motion with independently computed derivatives, tracking, forward simulation of the plant) and store
        the outcome in ``result.verification``; a failed check warns with a
        :class:`~servocon.exceptions.VerificationWarning`.  ``False`` skips it.
    """
    check_solve_options(
        problem, FORMULATIONS, METHODS, formulation=formulation, method=method, dt=dt, t_end=t_end,
        partition=partition, initial_state=initial_state, adaptive=adaptive, rtol=rtol, atol=atol, newton=newton,
        progress=progress, compiled=compiled,
    )  # fmt: skip
    formulation = problem.default_formulation if formulation is None else formulation
    if formulation not in FORMULATIONS:
        raise OptionError(f"Unknown formulation '{formulation}'. Formulations: {', '.join(FORMULATIONS)}.")
    start = time.perf_counter()
    analysis = problem.analysis()
    require_certain(analysis, trust_analysis)
    if formulation == "auto":
        formulation = _automatic_formulation(analysis, method)
    # The problem solved: on a trajectory of the smoothness chosen for the method where it is "auto".
    problem, smoothness_record = smoothness.for_solve(problem, analysis, formulation, method, adaptive)
    _check_smoothness(problem, analysis)
    check_prescribed_conditions(problem)  # conditions that the outputs fix, on y~ before any work
    if formulation in ("flat", "reduced"):
        if formulation == "flat" and method is not None:
            raise OptionError("formulation='flat' is a pointwise solve of eq. (21) and takes no method.")
        if adaptive:
            raise OptionError(f"formulation='{formulation}' runs on a fixed grid; adaptive steps are not available.")
        result, terms = _solve_derivative_array(
            problem, analysis, formulation, method or "euler", dt, t_end, initial_state, start
        )
        return _verified(problem, _recorded(result, smoothness_record), verify, terms)
    method = method or "euler"
    if method == "cvodes":
        result, terms = _solve_cvodes(problem, analysis, formulation, t_end, dt, initial_state, rtol, atol, start)
        return _verified(problem, _recorded(result, smoothness_record), verify, terms)
    solver_class, solver_options = _solver_class(method)
    compilable = solver_class is BDF and not adaptive and newton is None
    if compiled and not compilable:
        raise OptionError("compiled runs fixed-step BDF methods (euler, bdf2 ... bdf6) with the built-in Newton only.")
    if formulation == "ode" and analysis.realization != "orthogonal":
        raise RealizationError(
            f"formulation='ode' (eq. 13) needs orthogonal realization (rank Y = m), but '{problem.name}' has "
            f"{analysis.realization} realization (p = {analysis.p} < m = {analysis.m}): Y = H M^-1 B is singular. "
            f"Use formulation='projection' (DAE 15) or 'coordinates' (DAE 18)."
        )
    t0, t_end = _time_span(problem, t_end, dt)
    init = _initial_state(problem, analysis, t0, initial_state)
    actuated = choose_partition(problem, init.q, partition) if formulation in ("projection", "coordinates") else ()
    check_start(problem, _needed_rank(analysis, formulation), t0, init.q, actuated)
    form = BUILDERS[formulation](problem, analysis.index, actuated)
    x0 = form.assemble(init.q, init.v, init.u, init.a)
    if form.system.index >= HIGH_INDEX:
        warnings.warn(
            f"The {formulation} system of '{problem.name}' has index {form.system.index}: rounding errors in the "
            f"step equations are amplified like dt^-{form.system.index - 1}, so every method, backward Euler "
            f"included, can return inputs that are wrong by orders of magnitude while the step residuals stay "
            f"small. Use formulation='flat' (flat problems) or 'reduced' (any index), which keep the hidden "
            f"constraints exact.",
            ServoconWarning,
            stacklevel=3,
        )
    solver = solver_class(
        form.system, t0, x0, t_end, dt, newton=newton, adaptive=adaptive, rtol=rtol, atol=atol, **solver_options
    )
    bar, update = _progress_bar(progress, t0, t_end)
    output = None
    automatic = compiled is None and compilable
    # The compiled step tests convergence on the residual, which cannot see the
    # dt^(index-1)-scaled components of index >= 4 systems: those keep the Python loop.
    if compiled or (automatic and form.system.index <= COMPILED_MAX_INDEX):
        # True: CasADi's virtual machine; "jit": machine code; None: machine code when it pays or is cached.
        output = _run_compiled(solver, update, jit={"jit": True, True: False}.get(compiled))
    try:
        if output is None:
            output = solver.run(progress=update)
    except ConvergenceError as failure:
        _explain_failure(problem, analysis, form, solver, failure)
        raise
    finally:
        if bar is not None:
            bar.close()
    t, X = output.t, output.x
    Q, V, U = form.split(X)
    Phi, H, h, A, terms = motion_terms(problem, Q, V, U, t, jit=output.compiled == "machine code")
    M, _, _, B = terms
    check_along(problem, t, Q, H, M, B, _needed_rank(analysis, form.name), form.actuated, decoupling=terms.decoupling)
    stats = dataclasses.replace(output.stats, wall_time=time.perf_counter() - start)  # setup included
    info = _provenance(problem, form, method, dt, adaptive, rtol, atol, t0, t_end)
    info["loop"] = output.compiled
    result = build_result(problem, t, Q, V, U, stats, info, batched=(Phi, H, h, A), terms=terms)
    if not all(np.all(np.isfinite(a)) for a in (result.q, result.v, result.u)):
        raise ConvergenceError("The solution contains non-finite values; reduce dt.")  # never hand out NaNs
    return _verified(problem, _recorded(result, smoothness_record), verify, terms)


def _recorded(result: Result, smoothness_record: dict) -> Result:
    """The result with the trajectory smoothness it was computed with, and why, in its provenance."""
    result.provenance["smoothness"] = smoothness_record
    return result


def _verified(problem, result: Result, verify: bool, terms) -> Result:
    """``result`` with its independent check (:mod:`servocon.verification`), warning when it fails; ``terms``
    are ``(M, k, g, B)`` along the result, as the route evaluated them."""
    if verify is False:
        return result
    if verify is not True:
        raise OptionError(f"verify must be True or False, got {verify!r}.")
    from servocon.verification import verify as check

    verification = check(problem, result, terms=terms)
    if not verification.ok:
        warnings.warn(
            f"The result of '{problem.name}' ({result.provenance.get('formulation')}, "
            f"{result.provenance.get('method')}, dt = {result.provenance.get('dt')}) failed its independent check: "
            f"{'; '.join(verification.reasons)}. {verification.advice}",
            VerificationWarning,
            stacklevel=4,  # the caller of problem.solve()
        )
    return dataclasses.replace(result, verification=verification)


def _time_span(problem, t_end: float | None, dt: float) -> tuple[float, float]:
    """``(t0, t_end)`` of a solve (``t_end`` defaults to the problem's), after checking them and ``dt``."""
    t0, t_end, _ = time_grid(problem, t_end, dt, keep_history=False, fixed_steps=False)  # solve() checked the rest
    return t0, t_end


def _output_grid(t0: float, t_end: float, dt: float) -> np.ndarray:
    """``t0 + i dt`` up to ``t_end``, and ``t_end`` itself when it is off that grid."""
    times = t0 + dt * np.arange(int(np.floor((t_end - t0) / dt + 1e-9)) + 1)
    return np.append(times, t_end) if t_end - times[-1] > 1e-9 * dt else times


def _initial_state(problem, analysis, t0: float, initial_state):
    if initial_state is None:
        return problem.consistent_start(t0, analysis.index)
    q, v = initial_state
    return consistent_initial_state(problem, t0, analysis.index, q, v)


def _solve_cvodes(problem, analysis, formulation, t_end, dt, initial_state, rtol, atol, start):
    """ODE (13) by CVODES with error control; output on the grid t0 + i dt.  Returns the Result and the terms
    ``(M, k, g, B)`` of eq. (1) along it."""
    from servocon.solvers.sundials import explain_cvodes_failure, integrate_ode, saddle_point_solution

    if formulation != "ode":
        raise OptionError("method='cvodes' integrates ODE (13): use formulation='ode' (orthogonal realization).")
    if analysis.realization != "orthogonal":
        raise RealizationError(
            f"method='cvodes' integrates ODE (13), which needs orthogonal realization; '{problem.name}' has "
            f"{analysis.realization} realization. Use formulation='projection' or 'flat'."
        )
    t0, t_end = _time_span(problem, t_end, dt)
    times = _output_grid(t0, t_end, dt)
    init = _initial_state(problem, analysis, t0, initial_state)
    check_start(problem, analysis.m, t0, init.q)  # a singular Y at t0 would make CVODES fail with a NaN
    x0 = np.concatenate([init.q, init.v])
    try:
        X, cvodes = integrate_ode(problem, times, x0, rtol, atol)
    except ConvergenceError as failure:
        explain_cvodes_failure(problem, analysis.m, analysis.internal_dynamics, times, x0, rtol, atol, failure)
        raise
    f = problem.n_coordinates
    Q, V = X[:, :f], X[:, f:]
    Phi, H, h, M, k, g, B = problem.compiled.along(Q, V, problem.parameter_vector)
    check_along(problem, times, Q, H, M, B, analysis.m, ())
    reference = problem.trajectory.derivatives(times, 2)
    A, U = saddle_point_solution(M, k, g, B, H, h, reference[2])
    if not all(np.all(np.isfinite(a)) for a in (Q, V, U)):
        raise ConvergenceError("CVODES returned non-finite values; tighten rtol/atol or check the model.")
    stats = SolverStats(
        steps=int(cvodes.get("nsteps", 0)),
        rejected_steps=int(cvodes.get("netfails", 0)),
        newton_iterations=int(cvodes.get("nniters", 0)),
        newton_failures=int(cvodes.get("nncfails", 0)),
        jacobian_evaluations=int(cvodes.get("n_call_jacF", 0)),
        wall_time=time.perf_counter() - start,
    )
    info = provenance(
        problem,
        "ode",
        "cvodes",
        dt,
        t0,
        t_end,
        adaptive=True,
        rtol=rtol,
        atol=atol,
        index=1,
        integration_seconds=cvodes["integration_seconds"],
    )
    result = build_result(problem, times, Q, V, U, stats, info, (Phi[..., 0], H, h[..., 0], A), reference)
    return result, (M, k, g, B)


def _automatic_formulation(analysis, method: str | None) -> str:
    """``flat`` for flat problems (unless a time-stepping method is asked for), ``projection`` while DAE (15)
    has a low index, ``reduced`` beyond (with BDF; Radau IIA stays on ``projection``)."""
    if analysis.flat and method is None:
        return "flat"
    if analysis.index - 2 <= AUTO_PROJECTION_MAX_INDEX:
        return "projection"
    return "projection" if method == "radau" else "reduced"


def _check_smoothness(problem, analysis) -> None:
    """The inputs depend on y~^(index - 1) (y~^(r) for flat problems): that many derivatives must be continuous."""
    smoothness = problem.trajectory.smoothness
    if smoothness is None:
        return
    required = analysis.index - 1
    if smoothness < required:
        what = f"flat of order r = {required}" if analysis.flat else f"of index {analysis.index}"
        raise TrajectoryError(
            f"The trajectory of '{problem.name}' has {smoothness} continuous derivatives, but the problem is {what}: "
            f"the inputs depend on y~^({required}), which would jump at the ends of the maneuver. Use a "
            f"trajectory with at least {required} continuous derivatives, e.g. RestToRest(..., "
            f"smoothness={required}) or smoothness='auto'."
        )


def _array_level(analysis, formulation: str) -> int:
    """The derivative-array level to solve: the flatness order r (it fixes x), or the index (it fixes x
    and x', so the BDF rows on x' constrain the internal state)."""
    if formulation == "flat":
        if not analysis.flat:
            raise RealizationError(
                f"formulation='flat' needs a differentially flat problem, but '{analysis.model}' has "
                f"{analysis.internal_dynamics_dim}-dimensional internal dynamics. Use 'reduced' or 'projection'."
            )
        return analysis.flatness_order
    return analysis.index


def _solve_derivative_array(problem, analysis, formulation, method, dt, t_end, initial_state, start):
    """The flat or reduced route; returns the Result and the terms ``(M, k, g, B)`` of eq. (1) along it."""
    from servocon.solvers.array import DerivativeArraySolver

    solver_class, options = _solver_class(method)
    if solver_class is not BDF:
        raise OptionError(f"formulation='{formulation}' integrates with BDF: use method='euler' or 'bdf2' ... 'bdf6'.")
    t0, t_end = _time_span(problem, t_end, dt)
    f, m = problem.n_coordinates, problem.n_inputs
    level = _array_level(analysis, formulation)
    d = analysis.internal_dynamics_dim if formulation == "reduced" else 0
    F, z, Y, p = problem.compiled.derivative_array.expression(level)
    F = ca.substitute(F, p, ca.DM(problem.parameter_vector))
    init = _initial_state(problem, analysis, t0, initial_state)
    check_start(problem, analysis.p, t0, init.q)
    # The level-`level` array is a prefix (rows and unknowns) of the index-level one the initial state solved.
    z0 = init.array_point[: z.numel()]
    times = _output_grid(t0, t_end, dt)
    solver = DerivativeArraySolver(
        (F, z, Y), 2 * f + m, d, exogenous_function(problem, level), z0, order=options["order"]
    )
    try:
        X, stats = solver.run(times)
    except ConvergenceError as failure:
        if hasattr(failure, "x_last"):  # Y near singular where the pointwise Newton stopped?
            times_last = np.concatenate([[t0], failure.t_failed])
            Q_last = np.vstack([init.q, failure.x_last[:, :f]])
            explain_failure(problem, analysis.p, times_last, Q_last, analysis.internal_dynamics, failure)
        raise
    Q, V, U = X[:, :f], X[:, f : 2 * f], X[:, 2 * f :]
    Phi, H, h, A, terms = motion_terms(problem, Q, V, U, times)
    # The array's structure needs rank Y = p.
    check_along(problem, times, Q, H, terms[0], terms[3], analysis.p, (), decoupling=terms.decoupling)
    stats = dataclasses.replace(stats, wall_time=time.perf_counter() - start)
    info = provenance(
        problem,
        formulation,
        "pointwise Newton" if formulation == "flat" else method,
        dt,
        t0,
        t_end,
        adaptive=False,
        index=analysis.index,
        array_level=level,
        internal_dynamics_dim=d,
    )
    return build_result(problem, times, Q, V, U, stats, info, batched=(Phi, H, h, A), terms=terms), terms


def _explain_failure(problem, analysis, form, solver, failure) -> None:
    """Turn a Newton failure at a control singularity (or where M itself is singular) into the servocon
    error it is: :class:`ControlSingularityError` or a ModelError naming the singular mass matrix."""
    q = form.split(solver.x)[0]
    if np.all(np.isfinite(q)):
        M = problem.mass_matrix(q)
        if mass_matrix_rank(M) < problem.n_coordinates:  # Newton failed where the model itself is singular
            raise singular_mass_matrix(problem, M, q, solver.t) from failure
    q_start = form.split(solver.states[0])[0]
    p = _needed_rank(analysis, form.name)
    times = [solver.times[0], *solver.times[-2:]]
    Q = [q_start, *(form.split(x)[0] for x in solver.states[-2:])]
    explain_failure(problem, p, times, Q, analysis.internal_dynamics, failure)


def _provenance(problem, form, method, dt, adaptive, rtol, atol, t0, t_end) -> dict:
    details = {"adaptive": adaptive, "index": form.system.index}
    if adaptive:
        details.update(rtol=rtol, atol=atol)
    if form.actuated:
        details["partition"] = [problem.model.coordinate_names[i] for i in form.actuated]
    return provenance(problem, form.name, method, dt, t0, t_end, **details)
