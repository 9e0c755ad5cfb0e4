"""The options of a solve, checked before the analysis or any allocation: the route's names, tolerances, the
partition, and the time grid (its step, its span, its number of steps) with the memory its arrays will take.
A bad option raises :class:`~servocon.exceptions.OptionError`; a request too large for the limits or for the
machine raises :class:`~servocon.exceptions.ResourceLimitError`, both naming the value and the fix.
"""

from __future__ import annotations

import math
import os

import numpy as np

from servocon.checks import _items, check_initial_state, choice, flag, real
from servocon.exceptions import OptionError, ResourceLimitError
from servocon.solvers.newton import check_newton_options

# At most this many steps in one solve: 1e8 steps are ~40 s of the fastest compiled loop (0.4 us/step),
# ~1.5 h of the Python loop, and ~100 GB of result arrays for the smallest model (~1 kB/step measured).
MAX_STEPS = 10**8


# Smallest step relative to the time scale max(maneuver duration, |t0|, |t_end|).  Measured with backward
# Euler on DAE (15): Newton stagnates at rounding from dt = 3.3e-10 tau (crane2d, two-mass: 1.7e-10) and
# converges at 1.7e-9 tau; 1e-8 keeps a factor ~6 from the first failure.  Below it the differences of
# states over a step are dominated by rounding, and t + dt loses the digits of dt.
MIN_DT_RELATIVE = 1e-8


# Error tolerances below ~100 ulps cannot be met in double precision (CVODES and the step control would
# only shrink the step until they fail).
MIN_TOLERANCE = 100 * np.finfo(float).eps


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
    steps = math.ceil(span / dt - 1e-9)
    if fixed_steps and steps > MAX_STEPS:
        raise ResourceLimitError(
            f"t_end - t0 = {span:g} s with dt = {dt:g} s is {steps:.3g} steps, more than servocon's limit of "
            f"{MAX_STEPS:.0e} ({steps * bytes_per_step(problem.n_coordinates, problem.n_inputs):.3g} bytes of "
            f"arrays). Use dt >= {span / MAX_STEPS:.3g} s or a shorter t_end."
        )
    scale = max(problem.trajectory.t_end - t0, abs(t0), abs(t_end))
    if dt < MIN_DT_RELATIVE * scale:
        raise OptionError(
            f"dt = {dt:g} s is below {MIN_DT_RELATIVE:g} of the problem's time scale ({scale:g} s: the maneuver "
            f"duration or the times themselves): the change of the states over such a step is lost in "
            f"rounding, and Newton stagnates without converging. Use dt >= {MIN_DT_RELATIVE * scale:.3g} s."
        )
    if fixed_steps and keep_history:
        check_memory(steps, problem.n_coordinates, problem.n_inputs, dt, span)
    return t0, t_end, steps


def check_solve_options(
    problem,
    formulations,
    methods,
    *,
    formulation,
    method,
    dt,
    t_end,
    partition,
    initial_state,
    adaptive,
    rtol,
    atol,
    newton,
    progress,
    compiled,
) -> None:
    """Every option of :func:`servocon.routes.choose.solve`, checked before the analysis or any allocation."""
    choice("formulation", formulation, formulations)
    choice("method", method, methods)
    adaptive = flag("adaptive", adaptive)
    flag("progress", progress, allow_none=True)
    if (
        compiled is not None
        and not isinstance(compiled, (bool, np.bool_))
        and not (isinstance(compiled, str) and compiled == "jit")
    ):
        raise OptionError(f"compiled must be None, True, False or 'jit', got {compiled!r}.")
    real("atol", atol, positive=True)
    if not MIN_TOLERANCE <= real("rtol", rtol, positive=True) < 1:
        raise OptionError(
            f"rtol = {rtol:g} must be from {MIN_TOLERANCE:.1e} (100 ulps: below, double precision cannot meet it) "
            f"to less than 1 (a relative error of 100 %), e.g. 1e-6."
        )
    check_newton_options(newton)
    check_partition(problem, partition)
    if initial_state is not None:
        check_initial_state(problem, initial_state)
    time_grid(problem, t_end, dt, fixed_steps=not (adaptive and method == "radau"))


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
