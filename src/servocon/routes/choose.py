"""``problem.prepare(...)`` and ``problem.solve(...)``: choose the route of a solve and build its plan.

A route is a :class:`~servocon.routes.base.Plan` (compiled fixed-step BDF, the Python loop, CVODES, the
derivative array); this module only chooses one from the options and the analysis, and keeps the plans of a
problem so that a second solve with the same options, or with other parameter values or another maneuver of
the same structure, reuses everything built for the first.
"""

from __future__ import annotations

import dataclasses
import inspect
import warnings

import numpy as np

from servocon.analysis.along import examine, own_analysis, refuse_crossings, route_key, structure_of
from servocon.analysis.certainty import require_certain
from servocon.checks import check_initial_state, flag, keyword_options
from servocon.exceptions import OptionError, RealizationError
from servocon.model.conditions import check_prescribed_conditions
from servocon.results.result import Result
from servocon.routes.actuated import FullySpecifiedPlan
from servocon.routes.base import Plan, _caller_level, zero_pattern
from servocon.routes.compiled_bdf import CompiledPlan
from servocon.routes.cvodes import CvodesPlan
from servocon.routes.derivative_array import DerivativeArrayPlan
from servocon.routes.options import FORMULATIONS, METHODS, SolveOptions
from servocon.routes.python_steps import PythonStepPlan
from servocon.routes.stable_inversion.dichotomy import DEFAULT_TOLERANCE
from servocon.routes.stable_inversion.plan import StableInversionPlan
from servocon.solvers.error_control import ErrorControl
from servocon.solvers.newton import NewtonOptions

__all__ = ["FORMULATIONS", "METHODS", "prepare", "solve"]

# "auto" uses DAE (15) while its index (that of DAE 11 minus two) is at most
# this: BDF and Radau keep (or nearly keep) their orders there.
AUTO_PROJECTION_MAX_INDEX = 2
# Largest index of a system that runs in compiled blocks by default.
COMPILED_MAX_INDEX = 3
# What "auto" says when it chooses stable inversion (warning and provenance).
AUTO_STABLE_INVERSION_NOTE = (
    "formulation='auto' chose 'stable-inversion': the internal dynamics is unstable, so a causal inverse grows "
    "without bound; the result spans the maneuver extended by pre- and post-actuation"
)
# Plans kept per problem (and the problems derived from it by with_parameters / with_trajectory).
MAX_PLANS = 32


def _plan(problem, analysis, options: SolveOptions) -> Plan:
    """The route for these options: stable inversion, the derivative array, CVODES, compiled blocks or the
    Python loop."""
    # Before a route solves anything at t0 (the compiled one takes its consistent start while it is built):
    # a prescribed motion outside the model's declared conditions is that error, not a singular M there.
    check_prescribed_conditions(problem)
    formulation, method = options.formulation, options.method
    automatic = options.compiled in (None, "auto")
    explicit = not automatic and bool(options.compiled)  # True or "jit": compiled blocks asked for
    if formulation == "stable-inversion":
        if method is not None or options.error_control.adaptive or options.newton is not None or explicit:
            raise OptionError(
                "formulation='stable-inversion' solves its boundary value problem by the trapezoidal rule and its "
                "own sparse Newton: it takes no method, adaptive, newton or compiled option."
            )
        if options.t_end is not None:
            raise OptionError(
                "formulation='stable-inversion' solves on the maneuver extended by the pre- and post-actuation: give "
                "pre= and post= (seconds before and after it) instead of t_end."
            )
        return StableInversionPlan(problem, analysis, options)
    if formulation in ("flat", "reduced"):
        return DerivativeArrayPlan(problem, analysis, options)
    if method == "cvodes":
        return CvodesPlan(problem, analysis, options)
    if formulation == "ode" and analysis.realization != "orthogonal":
        raise RealizationError(
            f"formulation='ode' (eq. 13) needs orthogonal realization (rank Y = m), but '{problem.name}' has "
            f"{analysis.realization} realization (p = {analysis.p} < m = {analysis.m}): Y = H "
            f"{'P ' if analysis.n_constraints else ''}M^-1 B is singular. "
            f"Use formulation='projection' (DAE 15) or 'coordinates' (DAE 18)."
        )
    bdf = (method or "euler") == "euler" or (method or "").startswith("bdf")
    compilable = bdf and not options.error_control.adaptive and options.newton is None
    if explicit and not compilable:
        raise OptionError("compiled runs fixed-step BDF methods (euler, bdf2 ... bdf6) with the built-in Newton only.")
    python = PythonStepPlan(problem, analysis, options)
    # The compiled step tests convergence on the residual, which cannot see the dt^(index-1)-scaled
    # components of index >= 4 systems: those keep the Python loop.
    automatic = automatic and compilable and _system_index(formulation, analysis) <= COMPILED_MAX_INDEX
    if explicit or automatic:
        return CompiledPlan(problem, analysis, options, fallback=python)
    return python


def _system_index(formulation: str, analysis) -> int:
    """The index of the system a formulation steps: 0 for ODE (13), that of DAE (11) for ``index3``, two less
    for DAE (15) and (18)."""
    if formulation == "ode":
        return 0
    if formulation == "index3":
        return analysis.index
    return max(analysis.index - 2, 0)


def _automatic_formulation(analysis, method: str | None) -> str:
    """``flat`` for flat problems (unless a time-stepping method is asked for), ``stable-inversion`` for unstable
    internal dynamics (unless a method is asked for), ``projection`` while DAE (15) has a low index, ``reduced``
    beyond (with BDF; Radau IIA stays on ``projection``)."""
    if analysis.flat and method is None:
        return "flat"
    if analysis.internal_dynamics == "unstable" and method is None:
        return "stable-inversion"
    if analysis.index - 2 <= AUTO_PROJECTION_MAX_INDEX:
        return "projection"
    return "projection" if method == "radau" else "reduced"


@keyword_options
def solve(
    problem,
    formulation: str | None = None,
    method: str | None = None,
    dt: float = SolveOptions.dt,
    t_end: float | None = None,
    partition=None,
    initial_state=None,
    adaptive: bool = ErrorControl.adaptive,
    rtol: float = ErrorControl.rtol,
    atol: float = ErrorControl.atol,
    newton: NewtonOptions | None = None,
    progress: bool | None = None,
    compiled: bool | str | None = SolveOptions.compiled,
    trust_analysis: bool = SolveOptions.trust_analysis,
    verify: bool = SolveOptions.verify,
    pre: float | None = None,
    post: float | None = None,
    tolerance: float | None = None,
    allocation=SolveOptions.allocation,
    weights=SolveOptions.weights,
) -> Result:
    """Compute ``q(t)``, ``v(t)`` and the feedforward ``u(t)`` realizing the servo-constraints.

    ``solve(**options)`` is ``prepare(**options).run(initial_state=...)``: the plan is kept, so the next
    solve with the same options (also on a problem made by ``with_parameters`` or ``with_trajectory``)
    builds nothing again.

    Parameters
    ----------
    formulation : str, optional
        ``"projection"`` (DAE 15, any realization), ``"coordinates"``
        (DAE 18), ``"ode"`` (eq. 13, orthogonal realization only),
        ``"index3"`` (the initial DAE 11, for comparison), ``"flat"`` (the
        flat parametrisation (21), computed pointwise from the derivative
        array; flat problems), ``"reduced"`` (the reduced derivative array:
        hidden constraints exact, internal dynamics by BDF; any index) or
        ``"stable-inversion"`` (DAE 15 as a boundary value problem on the
        interval extended by ``pre`` and ``post``: the bounded, non-causal
        inverse of unstable internal dynamics; see
        :mod:`servocon.routes.stable_inversion`) or ``"auto"``: ``flat`` for flat
        problems, ``stable-inversion`` for unstable internal dynamics,
        ``projection`` when DAE (15) has index <= 2, ``reduced`` otherwise.  Default: the problem's
        ``default_formulation`` (``projection`` for the paper's case studies,
        ``auto`` otherwise).
    method : str, optional
        ``"euler"`` (backward Euler, schemes 19/20; default), ``"bdf2"`` ...
        ``"bdf6"``, ``"radau"`` (Radau IIA, order 5; not for ``reduced``),
        ``"cvodes"`` (``formulation="ode"`` only: SUNDIALS CVODES with error
        control at ``rtol``/``atol``, output every ``dt``).
        ``flat`` takes no method: it is a pointwise solve.
    dt : float, default {dt}
        the step (the initial step if ``adaptive``).
    t_end : float, optional
        end time; default: the problem's ``default_t_end``.
    partition : sequence of str, optional
        names of the ``m`` actuated coordinates ``q_a`` for ``projection``
        and ``coordinates``; chosen automatically if None.
    initial_state : (q0, v0), optional
        ``(q0, v0)`` of a non-flat problem's internal state; default: rest.
    adaptive : bool, default {adaptive}
        error-controlled steps (``method="radau"``).
    rtol, atol : float, default {rtol}, {atol}
        tolerances on the differential components (adaptive steps, ``cvodes``).
    newton : NewtonOptions, optional
        :class:`~servocon.solvers.newton.NewtonOptions`.
    progress : bool, optional
        show a progress bar; default: when standard error is a terminal.
    compiled : bool, "auto" or "jit", default "auto"
        run fixed-step BDF in compiled blocks of steps (see :mod:`servocon.solvers.compiled`).  ``"auto"`` (None
        means the same): where the method allows, in machine code where it is cached, else in CasADi's virtual
        machine while the same block is compiled to machine code in a background process, which later runs
        use; ``True``: the virtual machine only; ``"jit"``: machine code, compiled before the run; ``False``:
        the Python loop.  A compiled step that fails is re-run by the Python loop, which reports where and why.
    trust_analysis : bool, default {trust_analysis}
        act on an analysis whose rank decisions were too close to call (``Analysis.certain`` is False);
        without it such a solve raises :class:`~servocon.exceptions.UncertainAnalysisError`.
    verify : bool, default {verify}
        check the Result independently of the scheme (:func:`servocon.verification.checks.verify`: equations of
        motion with independently computed derivatives, tracking, forward simulation of the plant) and store
        the outcome in ``result.verification``; a failed check warns with a
        :class:`~servocon.exceptions.VerificationWarning`.  ``False`` skips it.
    pre, post : float, optional
        ``formulation="stable-inversion"``: the pre- and post-actuation times [s] before and after the
        maneuver; default: ``ln(1 / tolerance) / min |Re lambda|`` over the unstable (pre) and the stable
        (post) zero-dynamics eigenvalues at the rests.
    tolerance : float, optional
        ``formulation="stable-inversion"``: how far the free internal modes may be from rest at the ends of
        the extended interval, relative to their size during the maneuver; default {tolerance}.
    allocation : str or Allocation, optional
        an overactuated model (m > f, f outputs): how its inputs are chosen among the many that realize the
        motion: ``"minimum-norm"`` (default; the least ``sum w_i u_i^2``, the pseudo-inverse solution) or a
        :class:`~servocon.routes.allocation.Allocation` ``(weights=, bounds={{input: (lo, hi)}}, preferred=)``
        solved at each point by :func:`scipy.optimize.lsq_linear`; see :mod:`servocon.routes.allocation`.
    weights : dict, optional
        ``allocation="minimum-norm"``: the weight ``w_i > 0`` of each input by name (default 1).

    Returns
    -------
    Result
        States, velocities, inputs, outputs and residuals at every time point, with provenance and units.
    """
    options = _checked_for_solve(
        problem,
        initial_state,
        progress,
        dict(
            formulation=formulation,
            method=method,
            dt=dt,
            t_end=t_end,
            partition=partition,
            adaptive=adaptive,
            rtol=rtol,
            atol=atol,
            newton=newton,
            compiled=compiled,
            trust_analysis=trust_analysis,
            verify=verify,
            pre=pre,
            post=post,
            tolerance=tolerance,
            allocation=allocation,
            weights=weights,
        ),
    )
    plan = _prepare(problem, options)
    if plan.note == AUTO_STABLE_INVERSION_NOTE:
        warnings.warn(f"'{problem.name}': {AUTO_STABLE_INVERSION_NOTE}.", UserWarning, stacklevel=_caller_level())
    return plan.run_on(plan.adopt(problem), initial_state, options.verify, progress)


def _short(number: float) -> str:
    """``1e-3`` for 0.001: a default as the documentation writes it."""
    return np.format_float_scientific(number, trim="-", exp_digits=1)


# The documented defaults are the options' own.
solve.__doc__ = solve.__doc__.format(
    dt=_short(SolveOptions.dt),
    adaptive=ErrorControl.adaptive,
    rtol=_short(ErrorControl.rtol),
    atol=_short(ErrorControl.atol),
    trust_analysis=SolveOptions.trust_analysis,
    verify=SolveOptions.verify,
    tolerance=_short(DEFAULT_TOLERANCE),
)

# The keywords of solve that are the data of one run, not options of the plan.
RUN_DATA = ("initial_state", "progress")


def _takes_the_options_of_solve(function):
    """``function(problem, **options)`` with the signature of :func:`solve` without the run's data: the options
    are declared once, in ``solve``, and ``help`` and the keyword checks see every one of them."""
    signature = inspect.signature(solve)
    options = [p for p in signature.parameters.values() if p.name not in RUN_DATA]
    function.__signature__ = signature.replace(parameters=options, return_annotation="Plan")
    return function


@keyword_options
@_takes_the_options_of_solve
def prepare(problem, **options) -> Plan:
    """The plan of a solve: everything that does not depend on the data (parameter values, maneuver, initial
    state), built once; ``plan.run(parameters=..., trajectory=..., initial_state=...)`` solves for data and
    ``plan.run_many(...)`` for many.  The options are those of :func:`solve`.  Plans are kept per problem and
    options: preparing again returns the same plan."""
    return _prepare(problem, SolveOptions.from_keywords(problem, **options))


def _prepare(problem, options: SolveOptions) -> Plan:
    """The plan for checked ``options``: kept per problem structure, options and the verdicts of this problem's
    own values that a route rests on (:func:`servocon.analysis.along.route_key`), else built (and kept)."""
    base = (dataclasses.replace(options, verify=True), zero_pattern(problem))  # run(verify=...) has its default
    if problem.n_inputs >= problem.n_coordinates:  # fully specified: pointwise, no verdicts along the motion
        return _fully_specified(problem, options, base)
    plans = problem._plans
    structure = plans.get(("structure", base))  # the analysis of a problem of this structure, if one was made
    if structure is None:
        structure = own_analysis(problem)
        plans[("structure", base)] = structure
        # Its examination along the motion: the samples from which other values' verdicts are checked cheaply.
        plans[("along", base)] = examine(problem, *structure_of(structure))
    key = (*base, route_key(problem, structure, plans[("along", base)]))
    if key in plans:
        plan = plans[key]
        if plan.options.verify != options.verify:  # the same plan with the other default, kept too
            plan = plans.setdefault(("verify", options.verify, key), plan.with_verify(options.verify))
        return plan.on(problem)  # built for a problem of this structure and these verdicts: this problem's data
    analysis = own_analysis(problem)  # a new route rests on this problem's own analysis, never another's
    require_certain(analysis, options.trust_analysis)
    formulation = options.formulation
    automatic = formulation == "auto"
    if automatic:
        formulation = _automatic_formulation(analysis, options.method)
    if formulation != "stable-inversion":  # stable inversion checks its own solution for Y = 0 (off the branch)
        refuse_crossings(problem, analysis.crossings)
    plan = _plan(problem, analysis, dataclasses.replace(options, formulation=formulation))
    if automatic and formulation == "stable-inversion":
        plan.note = AUTO_STABLE_INVERSION_NOTE
    # "auto" chooses again for another structure: the plan keeps the options as asked (see Plan.replan).
    plan.requested, plan.replan = options, _prepare
    plan.route_key = key[2]
    plan.along = examine(problem, *structure_of(analysis))
    if len(plans) >= MAX_PLANS:
        plans.pop(next(k for k in plans if k[0] not in ("structure", "along")))
    plans[key] = plan
    return plan


def _fully_specified(problem, options: SolveOptions, base: tuple) -> Plan:
    """The pointwise plan of a fully specified problem (:mod:`servocon.routes.actuated`), kept per options: its
    route needs no verdicts (no internal dynamics), and each run checks its own kinematic singularities."""
    plans = problem._plans
    key = ("fully specified", *base)
    if key not in plans:
        plan = FullySpecifiedPlan(problem, own_analysis(problem), dataclasses.replace(options, verify=True))
        plan.requested, plan.replan = options, _prepare
        plans[key] = plan
    plan = plans[key]
    if options.verify is not True:
        plan = plans.setdefault(("verify", options.verify, key), plan.with_verify(options.verify))
    return plan.on(problem)


def _checked_for_solve(problem, initial_state, progress, keywords: dict) -> SolveOptions:
    """:meth:`SolveOptions.from_keywords` for a solve, remembered in the problem's own cache by the keywords of
    the solve, so that a warm solve skips the checks (the run's data are checked on every call)."""
    try:
        key = ("checked options", _hashable(keywords))
        known = key in problem.data_cache
    except TypeError:  # an unhashable option that passes the checks is checked again next time
        key, known = None, False
    if known:
        flag("progress", progress, allow_none=True)
        if initial_state is not None:
            check_initial_state(problem, initial_state)
        return problem.data_cache.get(key, None)
    options = SolveOptions.from_keywords(problem, initial_state, progress, **keywords)
    if key is not None:
        problem.data_cache.get(key, lambda: options)
    return options


def _hashable(keywords: dict) -> tuple:
    """The keywords as a dict key: exact types and values (``1`` and ``True`` are different options here)."""
    return tuple(
        (name, type(value).__name__, tuple(value) if isinstance(value, list) else value)
        for name, value in keywords.items()
    )
