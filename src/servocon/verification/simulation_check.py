"""The forward simulation part of the independent check (:mod:`servocon.verification.checks`): the plant,
eq. (1), driven by a Result's inputs from its own states, compared with the prescribed outputs, with the bound
that tells right inputs from wrong ones; and the grid's smooth pieces between the trajectory's kinks, which the
check's derivative stencils and the simulation both respect."""

from __future__ import annotations

import numpy as np

from servocon.verification.constrained import constraint_defect
from servocon.verification.defects import loop_jit
from servocon.verification.plant import (
    MAX_COORDINATES,
    MAX_SUBSTEPS,
    RK4_CONSTANT,
    SIMULATION_CONSTANT,
    UNIFORM_RTOL,
    simulate_plant,
    step_schedule,
    stride_for,
    substeps_for,
)
from servocon.verification.scales import output_scales
from servocon.verification.tolerances import MAX_TOLERANCE, simulation_horizon

# Internal dynamics for which the open-loop plant is simulated by default (an unstable one diverges from any error).
SIMULATED_INTERNAL_DYNAMICS = ("none", "stable", "marginal")


def grid_pieces(t: np.ndarray, kinks: list[float]) -> list[slice]:
    """Index ranges of the grid between the kinks, so that no derivative stencil straddles a kink of the inputs:
    a grid point at a kink belongs to both sides; a kink between two grid points ends the left piece before it
    and starts the right one after it."""
    bounds = [(0, 0)]  # (last index of the left piece, first index of the right piece) at each cut
    h = float(np.min(np.diff(t))) if t.size > 1 else 0.0
    for kink in sorted(kinks):
        i = int(np.searchsorted(t, kink))
        if i >= t.size or i == 0:
            continue
        bounds.append((i, i) if abs(t[i] - kink) <= UNIFORM_RTOL * max(h, abs(kink)) else (i - 1, i))
    bounds.append((t.size - 1, t.size - 1))
    pieces = [slice(start, end + 1) for (_, start), (end, _) in zip(bounds[:-1], bounds[1:], strict=True)]
    return [piece for piece in pieces if piece.stop - piece.start >= 1]


def simulation_check(
    problem, result, reference, limits, analysis, simulate, scales=None, pieces=None, jit=None, grid=None
):
    """``(error, bound, note)`` of the forward simulation of the plant, or ``(None, None, why not)``
    (``pieces``: :func:`grid_pieces` of the result's grid, where the caller has them; ``jit``: how the plant's
    steps run, :func:`~servocon.verification.defects.loop_jit` of the result where None; ``grid``: the result's
    :class:`~servocon.verification.grid.GridReference`, whose uniformity it asks and where it keeps the RK4
    steps' schedules)."""

    if simulate is None:
        simulate = analysis.internal_dynamics in SIMULATED_INTERNAL_DYNAMICS
        if getattr(analysis, "fully_specified", False):
            # The outputs fix q and v, so the tracking and equation checks cover the whole motion; the open-loop
            # plant adds only its own instability (an arm above the horizontal: errors grow like exp(t sqrt(g/l))).
            return (
                None,
                None,
                "the outputs fix the configuration (fully specified): tracking and equations check it all",
            )
        if not simulate:
            why = (
                f"the internal dynamics is {analysis.internal_dynamics}, so the open-loop plant diverges from any error"
            )
            return None, None, why
    if not simulate:
        return None, None, "not asked for"
    return simulation_error(problem, result, reference, limits, scales, pieces, jit, grid)


def simulation_error(
    problem, result, reference, limits, scales=None, pieces=None, jit=None, grid=None
) -> tuple[float | None, float, str | tuple]:
    """The largest ``|Phi(q_plant) - y~|`` over the output range, its bound, and ``(substeps, length of the longest
    simulated span)`` (or None and why the simulation was skipped).  A long run is simulated in spans, each from
    the result's own state at its start: over one span the drift along the plant's free modes stays within what
    tells right inputs from wrong ones (:func:`simulation_horizon`), and every input is still simulated."""
    f = problem.n_coordinates
    if f > MAX_COORDINATES:
        return None, 0.0, f"f = {f} > {MAX_COORDINATES} coordinates (the compiled RK4 step would be too large)"
    t = result.t
    dt = float(np.max(np.diff(t))) if grid is None else grid.max_step
    stride = stride_for(t, dt * max(limits.plant_omega, limits.omega), None if grid is None else grid.whole_uniform)
    substeps = substeps_for(stride * dt, limits.plant_omega)
    if substeps > MAX_SUBSTEPS:
        return None, 0.0, f"the plant's rate {limits.plant_omega:.3g} 1/s needs {substeps} RK4 substeps at dt = {dt:g}"
    h = stride * dt / substeps
    per_unit = SIMULATION_CONSTANT * (limits.equation + limits.tracking) + RK4_CONSTANT * (h * limits.omega) ** 4
    rest_end = float(problem.default_t_end or problem.trajectory.t_end)
    span = simulation_horizon(limits, t, rest_end, 2 * MAX_TOLERANCE, per_unit)
    kinks = list(problem.trajectory.kinks)
    # Machine code where it is cached; compiled now where the solve's own loop ran as machine code asked for
    # (compiled="jit"), in the background where it ran as machine code by compiled="auto".
    jit = loop_jit(result) if jit is None else jit
    if grid is not None:
        position_scale = grid.output_scales[0]
    else:
        position_scale, _ = output_scales(*(scales if scales is not None else (reference, None)))
    error, longest, first = 0.0, 0.0, 0
    while first < t.size - 1:
        last = min(first + span, t.size)  # the points first .. last - 1; the next span starts at the last one
        piece = t[first:last]
        x0 = np.concatenate([result.q[first], result.v[first]])
        whole = first == 0 and last == t.size  # one span: the grid's own stride and pieces
        step = stride if whole else stride_for(piece, dt * max(limits.plant_omega, limits.omega))
        spans = pieces if whole and pieces is not None else grid_pieces(piece, kinks)
        U = result.solved_inputs[first:last]  # [u, lambda]: a constrained plant takes u and computes its lambda
        schedule = None
        if grid is not None:  # the same grid, pieces and steps: the schedule kept with the grid
            key = (first, last, step, substeps)
            if key not in grid.schedules:
                grid.schedules[key] = step_schedule(piece, spans, step, substeps)
            schedule = grid.schedules[key]
        nodes, Phi = simulate_plant(problem, piece, U, x0, spans, step, substeps, kinks, jit, schedule)
        # A constrained plant's rows end with the defects [c; C v] its projection removed: checked against what the
        # motion makes of the constraints (servocon.verification.constrained.constraint_defect).
        Phi, defect = Phi[:, : reference.shape[2]], Phi[:, reference.shape[2] :]
        error = max(error, constraint_defect(problem, result, defect))
        if not np.all(np.isfinite(Phi)):
            return np.inf, 0.0, (substeps, float(piece[-1] - piece[0]))
        error = max(error, float(np.max(np.abs(Phi - reference[0][first + nodes[1:]]) / position_scale)))
        longest, first = max(longest, float(piece[-1] - piece[0])), last - 1
    rk4 = RK4_CONSTANT * (h * limits.omega) ** 4 * (1.0 + limits.omega * longest)
    growth = 1.0 + limits.omega * longest
    bound = SIMULATION_CONSTANT * (limits.equation + limits.tracking) * growth + rk4
    return error, bound, (substeps, longest)
