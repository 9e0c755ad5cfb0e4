"""The options of a solve (:class:`SolveOptions`), checked once before the analysis or any allocation: the
route's names, tolerances, the partition, and the time grid (its step, its span, its number of steps) with the
memory its arrays will take.
A bad option raises :class:`~servocon.exceptions.OptionError`; a request too large for the limits or for the
machine raises :class:`~servocon.exceptions.ResourceLimitError`, both naming the value and the fix.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields, replace

import numpy as np

from servocon.checks import _items, check_initial_state, choice, flag, real
from servocon.exceptions import OptionError, ResourceLimitError
from servocon.formulations import BUILDERS
from servocon.routes.allocation import Allocation, check_allocation
from servocon.routes.stable_inversion.options import StableInversionOptions
from servocon.solvers.error_control import ErrorControl
from servocon.solvers.newton import NewtonOptions, check_newton_options

# At most this many steps in one solve: 1e8 steps are a long run even for the fastest compiled loop, hours of
# the Python loop, and ~100 GB of result arrays for the smallest model (~1 kB/step measured).
MAX_STEPS = 10**8


# Smallest step relative to the time scale max(maneuver duration, |t0|, |t_end|).  Measured with backward
# Euler on DAE (15): Newton stagnates at rounding from dt = 3.3e-10 tau (crane2d, two-mass: 1.7e-10) and
# converges at 1.7e-9 tau; 1e-8 keeps a factor ~6 from the first failure.  Below it the differences of
# states over a step are dominated by rounding, and t + dt loses the digits of dt.
MIN_DT_RELATIVE = 1e-8


# Doubles kept per step, beyond the state [q, v, u, a]: M (f x f), H and B (m x f each) of the batched
# check, and y, y~ and the three residual levels (m each) of the Result.
# Copies and temporaries of these arrays while a Result is assembled (the vstack of the states, the
# batched model evaluation, the residuals): measured peak RSS growth per step is 4.8 (crane2d) to 7.2
# (two-mass, Python loop) times the count above; 8 errs on the safe side.
ARRAY_COPIES = 8


# A solve may use at most this fraction of the memory available when it starts (the rest is for the
# process itself, the compiled functions and the other programs on the machine).
MEMORY_FRACTION = 0.8


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (MemAvailable of /proc/meminfo, else free pages), or
    None where the system does not say."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def bytes_per_step(f: int, m: int) -> int:
    """Estimated peak bytes a solve holds per step of its grid (see ARRAY_COPIES)."""
    doubles = (3 * f + m) + f * f + 2 * m * f + 5 * m + 1  # state, M, H and B, y, y~, residuals, t
    return 8 * ARRAY_COPIES * doubles


def check_memory(steps: int, f: int, m: int, dt: float, span: float) -> None:
    """Refuse a grid whose arrays would not fit in the memory available now."""
    available = available_memory()
    if available is None:
        return
    per_step = bytes_per_step(f, m)
    needed = steps * per_step
    allowed = int(MEMORY_FRACTION * available)
    if needed > allowed:
        largest = max(1, allowed // per_step)
        raise ResourceLimitError(
            f"A solve of {steps:,} steps (t_end - t0 = {span:g} s, dt = {dt:g} s) would need about "
            f"{needed / 1e9:.3g} GB ({needed:,} bytes: {per_step} bytes per step for f = {f}, m = {m}); "
            f"{available / 1e9:.3g} GB ({available:,} bytes) are available and a solve may use "
            f"{MEMORY_FRACTION:.0%} of it. Use dt >= {span / largest:.3g} s or a shorter t_end "
            f"(at most {largest:,} steps)."
        )


def time_grid(problem, t_end, dt, *, keep_history: bool = True, fixed_steps: bool = True) -> tuple[float, float, int]:
    """``(t0, t_end, steps)`` of a run from the trajectory's start, after checking ``t_end`` and ``dt``:
    finite, ``t0 < t_end``, ``0 < dt <= t_end - t0``, not below MIN_DT_RELATIVE of the time scale, at most
    MAX_STEPS steps and (``keep_history``) arrays that fit in memory.  ``fixed_steps=False`` (adaptive
    steps, ``dt`` the first): the count of steps is not known in advance and is not checked."""
    t0 = problem.trajectory.t_start
    dt = real("dt", dt, positive=True)
    t_end = problem.default_t_end if t_end is None else real("t_end", t_end)
    if not t_end > t0:
        raise OptionError(f"t_end = {t_end:g} s must be after the start of the trajectory, t0 = {t0:g} s.")
    span = t_end - t0
    if dt > span * (1 + 1e-12):
        raise OptionError(
            f"dt = {dt:g} s is longer than the time span t_end - t0 = {span:g} s: not even one step fits. "
            f"Use dt <= {span:g} s, or a later t_end."
        )
    # The count as a float until it is known to be small: span / dt overflows to inf (t_end = 1e300, dt = 1e-300),
    # and an integer count beyond the double range cannot be printed in the message.
    ratio = span / dt - 1e-9
    if fixed_steps and not ratio <= MAX_STEPS:
        raise ResourceLimitError(
            f"t_end - t0 = {span:g} s with dt = {dt:g} s is {ratio:.3g} steps, more than servocon's limit of "
            f"{MAX_STEPS:.0e} ({ratio * bytes_per_step(problem.n_coordinates, problem.n_inputs):.3g} bytes of "
            f"arrays). Use dt >= {span / MAX_STEPS:.3g} s or a shorter t_end."
        )
    scale = max(problem.trajectory.t_end - t0, abs(t0), abs(t_end))
    if dt < MIN_DT_RELATIVE * scale:
        raise OptionError(
            f"dt = {dt:g} s is below {MIN_DT_RELATIVE:g} of the problem's time scale ({scale:g} s: the maneuver "
            f"duration or the times themselves): the change of the states over such a step is lost in "
            f"rounding, and Newton stagnates without converging. Use dt >= {MIN_DT_RELATIVE * scale:.3g} s."
        )
    if not math.isfinite(ratio):  # adaptive steps over a span beyond the double range
        raise OptionError(f"t_end - t0 = {span:g} s is not a finite time span: give times within the double range.")
    steps = math.ceil(ratio)
    if fixed_steps and keep_history:
        check_memory(steps, problem.n_coordinates, problem.n_inputs, dt, span)
    return t0, t_end, steps


METHODS = ["euler", "bdf2", "bdf3", "bdf4", "bdf5", "bdf6", "radau", "cvodes"]
FORMULATIONS = [*BUILDERS, "flat", "reduced", "stable-inversion", "auto"]


@dataclass(frozen=True)
class SolveOptions:
    """The options of one solve, as :func:`servocon.routes.choose.solve` and ``prepare`` take them: one frozen
    object, checked once, that the plan keeps and its route reads.  The field defaults are the defaults of
    ``solve``; options of one method live in that method's own object.

    Parameters
    ----------
    formulation : str, optional
        The formulation asked for (``"auto"`` included); None: the problem's default.  A plan's own options
        hold the formulation its route solves.
    method : str, optional
        The time-stepping method; None: the route's default.
    dt : float
        The step (the initial step of adaptive methods) and the output interval.
    t_end : float, optional
        The end time; None: the problem's default.
    partition : tuple of str, optional
        The actuated coordinates; None: chosen automatically.
    error_control : ErrorControl
        Fixed or error-controlled steps and their tolerances (:class:`~servocon.solvers.error_control.ErrorControl`).
    newton : NewtonOptions, optional
        The step Newton's options (:class:`~servocon.solvers.newton.NewtonOptions`).
    compiled : bool, "auto" or "jit"
        Run fixed-step BDF in compiled blocks: ``"auto"`` (default, None the same) where it serves, in machine code
        where it is cached, else in CasADi's virtual machine while machine code is compiled in the background;
        ``True`` the virtual machine; ``"jit"`` machine code compiled first; ``False`` the Python loop.
    trust_analysis : bool
        Act on an analysis whose rank decisions were too close to call.
    verify : bool
        The default of ``run(verify=...)``: check every Result independently.
    inversion : StableInversionOptions
        The options of stable inversion (:class:`~servocon.routes.stable_inversion.options.StableInversionOptions`).
    allocation : str or Allocation, optional
        How an overactuated model's inputs are chosen (:mod:`servocon.routes.allocation`); checked, it is an
        :class:`~servocon.routes.allocation.Allocation` of tuples (None where the inputs are unique).
    weights : dict, optional
        The weights of ``allocation="minimum-norm"`` by input name (folded into ``allocation`` when checked).
    """

    formulation: str | None = None
    method: str | None = None
    dt: float = 1e-3
    t_end: float | None = None
    partition: tuple[str, ...] | None = None
    error_control: ErrorControl = field(default_factory=ErrorControl)
    newton: NewtonOptions | None = None
    compiled: bool | str | None = "auto"
    trust_analysis: bool = False
    verify: bool = True
    inversion: StableInversionOptions = field(default_factory=StableInversionOptions)
    allocation: str | Allocation | None = None
    weights: dict | None = None

    @classmethod
    def from_keywords(cls, problem, initial_state=None, progress=None, **keywords) -> SolveOptions:
        """The options of one call of ``solve(problem, **keywords)`` or ``prepare``, checked for ``problem``.

        Parameters
        ----------
        problem : ServoConstraintProblem
            The problem the options are for (its coordinates, inputs and time span).
        initial_state, progress : optional
            The run's data of a solve, checked with the options (in the order of ``solve``'s signature) but
            not kept: a plan serves any of them.
        **keywords
            The keywords of :func:`~servocon.routes.choose.solve`; those of a method's own options
            (``adaptive``, ``rtol``, ``atol``; ``pre``, ``post``, ``tolerance``) go into that object.

        Returns
        -------
        SolveOptions
            Checked, with ``dt`` a float, ``partition`` a tuple and the formulation resolved to the problem's
            default where None.

        Raises
        ------
        OptionError, ResourceLimitError
            See :meth:`checked`.
        """
        nested = {}
        for name, kind in (("error_control", ErrorControl), ("inversion", StableInversionOptions)):
            nested[name] = kind(**{f.name: keywords.pop(f.name) for f in fields(kind) if f.name in keywords})
        return cls(**keywords, **nested).checked(problem, initial_state, progress)

    def checked(self, problem, initial_state=None, progress=None) -> SolveOptions:
        """These options after checking every one of them for ``problem``, before the analysis or any allocation.

        Parameters
        ----------
        problem : ServoConstraintProblem
            The problem the options are for.
        initial_state, progress : optional
            A solve's run data, checked with the options.

        Returns
        -------
        SolveOptions
            These options with ``dt`` a float, ``partition`` a tuple, the stable-inversion options as floats
            and the formulation resolved to the problem's default where None.

        Raises
        ------
        OptionError
            A bad option, naming its value and what it must be.
        ResourceLimitError
            A time grid too large for servocon's limits or for the memory available.
        """
        choice("formulation", self.formulation, FORMULATIONS)
        choice("method", self.method, METHODS)
        adaptive = self.error_control.check_adaptive()
        if adaptive and self.method is not None and (self.method == "euler" or self.method.startswith("bdf")):
            # Only Radau IIA carries an embedded error estimate (servocon.solvers.radau); refused before any work.
            raise OptionError(
                f"method={self.method!r} has fixed steps and no error estimate: adaptive=True needs method='radau' "
                f"(or method='cvodes' on an orthogonal problem); or drop adaptive=True and choose dt."
            )
        flag("progress", progress, allow_none=True)
        compiled = self.compiled
        if (
            compiled is not None
            and not isinstance(compiled, (bool, np.bool_))
            and not (isinstance(compiled, str) and compiled in ("jit", "auto"))
        ):
            raise OptionError(f"compiled must be 'auto' (or None), True, False or 'jit', got {compiled!r}.")
        self.error_control.check_tolerances()
        check_newton_options(self.newton)
        check_partition(problem, self.partition)
        if initial_state is not None:
            check_initial_state(problem, initial_state)
        time_grid(problem, self.t_end, self.dt, fixed_steps=not (adaptive and self.method == "radau"))
        formulation = problem.default_formulation if self.formulation is None else self.formulation
        inversion = self.inversion.checked(formulation)
        if self.verify is not True and self.verify is not False:
            raise OptionError(f"verify must be True or False, got {self.verify!r}.")
        partition = None if self.partition is None else tuple(self.partition)
        allocation = check_allocation(problem, self.allocation, self.weights)
        return replace(
            self,
            formulation=formulation,
            dt=float(self.dt),
            partition=partition,
            inversion=inversion,
            allocation=allocation,
            weights=None,
        )


def check_partition(problem, partition) -> None:
    """``partition``: None, or the names of m distinct coordinates."""
    if partition is None:
        return
    names, m = problem.model.coordinate_names, problem.n_inputs
    items = _items(partition)
    if isinstance(partition, str) or items is None or not all(isinstance(p, str) for p in items):
        raise OptionError(
            f"partition must be a list of {m} coordinate names out of {', '.join(names)}, got {partition!r}."
        )
    given = items
    if len(given) != m or len(set(given)) != m or not set(given) <= set(names):
        raise OptionError(f"partition must name {m} distinct coordinates out of {', '.join(names)}; got {given}.")
