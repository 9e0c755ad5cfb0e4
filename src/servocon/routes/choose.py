"""``problem.prepare(...)`` and ``problem.solve(...)``: choose the route of a solve and build its plan.

A route is a :class:`~servocon.routes.base.Plan` (compiled fixed-step BDF, the Python loop, CVODES, the
derivative array); this module only chooses one from the options and the analysis, and keeps the plans of a
problem so that a second solve with the same options, or with other parameter values or another maneuver of
the same structure, reuses everything built for the first.
"""

from __future__ import annotations

import functools
import warnings

from servocon.analysis.certainty import require_certain
from servocon.checks import check_initial_state, flag, keyword_options
from servocon.exceptions import OptionError, RealizationError
from servocon.formulations import BUILDERS
from servocon.model.conditions import check_prescribed_conditions
from servocon.results.result import Result
from servocon.routes.base import Plan, SolveOptions, _caller_level, zero_pattern
from servocon.routes.compiled_bdf import CompiledPlan
from servocon.routes.cvodes import CvodesPlan
from servocon.routes.derivative_array import DerivativeArrayPlan
from servocon.routes.options import check_solve_options
from servocon.routes.python_steps import PythonStepPlan
from servocon.routes.stable_inversion.plan import StableInversionPlan
from servocon.solvers.newton import NewtonOptions

METHODS = ["euler", "bdf2", "bdf3", "bdf4", "bdf5", "bdf6", "radau", "cvodes"]
FORMULATIONS = [*BUILDERS, "flat", "reduced", "stable-inversion", "auto"]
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


@keyword_options
def prepare(
    problem,
    formulation: str | None = None,
    method: str | None = None,
    dt: float = 1e-3,
    t_end: float | None = None,
    partition=None,
    adaptive: bool = False,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    newton: NewtonOptions | None = None,
    compiled: bool | str | None = None,
    trust_analysis: bool = False,
    verify: bool = True,
    pre: float | None = None,
    post: float | None = None,
    tolerance: float | None = None,
) -> Plan:
    """The plan of a solve: everything that does not depend on the data (parameter values, maneuver, initial
    state), built once; ``plan.run(parameters=..., trajectory=..., initial_state=...)`` solves for data and
    ``plan.run_many(...)`` for many.  The options are those of :func:`solve`.  Plans are kept per problem and
    options: preparing again returns the same plan."""
    check_solve_options(
        problem, FORMULATIONS, METHODS, formulation=formulation, method=method, dt=dt, t_end=t_end,
        partition=partition, initial_state=None, adaptive=adaptive, rtol=rtol, atol=atol, newton=newton,
        progress=None, compiled=compiled,
    )  # fmt: skip
    inversion = check_stable_inversion_options(formulation or problem.default_formulation, pre, post, tolerance)
    return _prepare(
        problem, formulation, method, dt, t_end, partition, adaptive, rtol, atol, newton, compiled, trust_analysis,
        verify, inversion,
    )  # fmt: skip


def _prepare(
    problem, formulation, method, dt, t_end, partition, adaptive, rtol, atol, newton, compiled, trust_analysis, verify,
    inversion=(None, None, None),
) -> Plan:  # fmt: skip
    """:func:`prepare` after the option checks."""
    if verify is not True and verify is not False:
        raise OptionError(f"verify must be True or False, got {verify!r}.")
    requested = formulation  # "auto" and None choose again for another structure (see Plan.replan)
    formulation = problem.default_formulation if formulation is None else formulation
    partition = None if partition is None else tuple(partition)
    key = (formulation, method, float(dt), t_end, partition, adaptive, rtol, atol, newton, compiled, trust_analysis,
           zero_pattern(problem), inversion)  # fmt: skip
    plans = problem._plans
    if key in plans:
        plan = plans[key]
        if plan.options.verify != verify:  # the same plan with the other default, kept too
            plan = plans.setdefault(("verify", verify, key), plan.with_verify(verify))
        return plan.on(problem)  # built for a problem of this structure: this problem's data
    analysis = problem.analysis()
    require_certain(analysis, trust_analysis)
    automatic = formulation == "auto"
    if automatic:
        formulation = _automatic_formulation(analysis, method)
    options = SolveOptions(
        formulation, method, float(dt), t_end, partition, adaptive, rtol, atol, newton, compiled, verify
    )
    plan = _plan(problem, analysis, options, inversion)
    if automatic and formulation == "stable-inversion":
        plan.note = AUTO_STABLE_INVERSION_NOTE
    plan.replan = functools.partial(
        _prepare, formulation=requested, method=method, dt=dt, t_end=t_end, partition=partition, adaptive=adaptive,
        rtol=rtol, atol=atol, newton=newton, compiled=compiled, trust_analysis=trust_analysis, verify=verify,
        inversion=inversion,
    )  # fmt: skip
    if len(plans) >= MAX_PLANS:
        plans.pop(next(iter(plans)))
    plans[key] = plan
    return plan


def _plan(problem, analysis, options: SolveOptions, inversion=(None, None, None)) -> Plan:
    """The route for these options: stable inversion, the derivative array, CVODES, compiled blocks or the
    Python loop."""
    # Before a route solves anything at t0 (the compiled one takes its consistent start while it is built):
    # a prescribed motion outside the model's declared conditions is that error, not a singular M there.
    check_prescribed_conditions(problem)
    formulation, method = options.formulation, options.method
    if formulation == "stable-inversion":
        if method is not None or options.adaptive or options.newton is not None or options.compiled:
            raise OptionError(
                "formulation='stable-inversion' solves its boundary value problem by the trapezoidal rule and its "
                "own sparse Newton: it takes no method, adaptive, newton or compiled option."
            )
        if options.t_end is not None:
            raise OptionError(
                "formulation='stable-inversion' solves on the maneuver extended by the pre- and post-actuation: give "
                "pre= and post= (seconds before and after it) instead of t_end."
            )
        return StableInversionPlan(problem, analysis, options, *inversion)
    if formulation in ("flat", "reduced"):
        return DerivativeArrayPlan(problem, analysis, options)
    if method == "cvodes":
        return CvodesPlan(problem, analysis, options)
    if formulation == "ode" and analysis.realization != "orthogonal":
        raise RealizationError(
            f"formulation='ode' (eq. 13) needs orthogonal realization (rank Y = m), but '{problem.name}' has "
            f"{analysis.realization} realization (p = {analysis.p} < m = {analysis.m}): Y = H M^-1 B is singular. "
            f"Use formulation='projection' (DAE 15) or 'coordinates' (DAE 18)."
        )
    bdf = (method or "euler") == "euler" or (method or "").startswith("bdf")
    compilable = bdf and not options.adaptive and options.newton is None
    if options.compiled and not compilable:
        raise OptionError("compiled runs fixed-step BDF methods (euler, bdf2 ... bdf6) with the built-in Newton only.")
    python = PythonStepPlan(problem, analysis, options)
    # The compiled step tests convergence on the residual, which cannot see the dt^(index-1)-scaled
    # components of index >= 4 systems: those keep the Python loop.
    automatic = options.compiled is None and compilable and _system_index(formulation, analysis) <= COMPILED_MAX_INDEX
    if options.compiled or automatic:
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
    dt: float = 1e-3,
    t_end: float | None = None,
    partition=None,
    initial_state=None,
    adaptive: bool = False,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    newton: NewtonOptions | None = None,
    progress: bool | None = None,
    compiled: bool | str | None = None,
    trust_analysis: bool = False,
    verify: bool = True,
    pre: float | None = None,
    post: float | None = None,
    tolerance: float | None = None,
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
    dt : float, default 1e-3
        the step (the initial step if ``adaptive``).
    t_end : float, optional
        end time; default: the problem's ``default_t_end``.
    partition : sequence of str, optional
        names of the ``m`` actuated coordinates ``q_a`` for ``projection``
        and ``coordinates``; chosen automatically if None.
    initial_state : (q0, v0), optional
        ``(q0, v0)`` of a non-flat problem's internal state; default: rest.
    adaptive : bool, default False
        error-controlled steps (``method="radau"``).
    rtol, atol : float, default 1e-6, 1e-8
        tolerances on the differential components (adaptive steps, ``cvodes``).
    newton : NewtonOptions, optional
        :class:`~servocon.solvers.newton.NewtonOptions`.
    progress : bool, optional
        show a progress bar; default: when standard error is a terminal.
    compiled : bool or "jit", optional
        run fixed-step BDF in compiled blocks of steps (default for BDF
        methods; see :mod:`servocon.solvers.compiled`); ``False`` runs the
        Python loop; ``"jit"`` compiles the blocks to machine code.  A compiled
        step that fails is re-run by the Python loop, which reports where and why.
    trust_analysis : bool, default False
        act on an analysis whose rank decisions were too close to call (``Analysis.certain`` is False);
        without it such a solve raises :class:`~servocon.exceptions.UncertainAnalysisError`.
    verify : bool, default True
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
        the extended interval, relative to their size during the maneuver; default 1e-8.

    Returns
    -------
    Result
        States, velocities, inputs, outputs and residuals at every time point, with provenance and units.
    """
    options = (formulation, method, dt, t_end, partition, adaptive, rtol, atol, newton, compiled)
    if not _validated(problem, options):
        check_solve_options(
            problem, FORMULATIONS, METHODS, formulation=formulation, method=method, dt=dt, t_end=t_end,
            partition=partition, initial_state=initial_state, adaptive=adaptive, rtol=rtol, atol=atol,
            newton=newton, progress=progress, compiled=compiled,
        )  # fmt: skip
        try:
            problem.data_cache.get(("checked options", _hashable(options)), lambda: True)
        except TypeError:
            pass  # an unhashable option that passed the checks is checked again next time
    else:
        flag("progress", progress, allow_none=True)
        if initial_state is not None:
            check_initial_state(problem, initial_state)
    inversion = check_stable_inversion_options(formulation or problem.default_formulation, pre, post, tolerance)
    plan = _prepare(
        problem, formulation, method, dt, t_end, partition, adaptive, rtol, atol, newton, compiled, trust_analysis,
        verify, inversion,
    )  # fmt: skip
    if plan.note == AUTO_STABLE_INVERSION_NOTE:
        warnings.warn(f"'{problem.name}': {AUTO_STABLE_INVERSION_NOTE}.", UserWarning, stacklevel=_caller_level())
    return plan.run_on(plan.adopt(problem), initial_state, verify, progress)


def _hashable(options: tuple):
    """The options as a set key: exact types and values (``1`` and ``True`` are different options here)."""
    return tuple((type(value).__name__, tuple(value) if isinstance(value, list) else value) for value in options)


def _validated(problem, options: tuple) -> bool:
    """These options were checked for this problem already (a warm solve skips the checks: ~1 ms)."""
    try:
        return ("checked options", _hashable(options)) in problem.data_cache
    except TypeError:  # unhashable: not seen; the checks explain what is wrong with it
        return False


def check_stable_inversion_options(formulation, pre, post, tolerance) -> tuple:
    """``(pre, post, tolerance)`` as floats (or None), after checking them; only stable inversion takes them."""
    from servocon.checks import real

    options = (("pre", pre), ("post", post), ("tolerance", tolerance))
    given = {name: value for name, value in options if value is not None}
    if given and formulation not in ("stable-inversion", "auto"):
        raise OptionError(
            f"{', '.join(given)} {'is an option' if len(given) == 1 else 'are options'} of "
            f"formulation='stable-inversion' only; got formulation={formulation!r}."
        )
    pre = None if pre is None else real("pre", pre)
    post = None if post is None else real("post", post)
    for name, value in (("pre", pre), ("post", post)):
        if value is not None and value < 0:
            raise OptionError(f"{name} must be a time >= 0 [s], got {value!r}.")
    if tolerance is not None and not 0 < real("tolerance", tolerance, positive=True) < 1:
        raise OptionError(f"tolerance must be between 0 and 1 (e.g. 1e-8), got {tolerance!r}.")
    return pre, post, None if tolerance is None else float(tolerance)
