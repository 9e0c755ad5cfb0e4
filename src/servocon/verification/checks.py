"""The independent check of a Result: does the returned motion satisfy the equations of motion and the
servo-constraints to the accuracy the method promises?

A scheme can satisfy its own discrete equations and still return inputs that are wrong by orders of magnitude
(backward Euler on the index-9 chain: residuals <= 6e-4, F wrong by 354 N).  So the check shares nothing with
the scheme but the model functions:

- **equations of motion**: ``q' = v`` and ``M(q) v' + k(q, v) - g(q, v) - B(q) u = 0``, with ``q'`` and ``v'``
  from quintic interpolating splines of the returned ``q`` and ``v``, built on each smooth piece of the motion
  (the grid is split at the trajectory's kinks, where the inputs' derivatives jump);
- **tracking**: ``Phi(q) - y~`` and ``H v - y~'`` against the prescribed motion;
- **plant**: for stable, marginal or absent internal dynamics, a forward simulation of eq. (1) driven by the
  returned inputs (:mod:`servocon.verification.plant`), whose outputs are compared with ``y~``; not for fully
  specified problems (``m >= f``, f outputs), whose open-loop plant may be unstable on its own: their outputs
  ``Phi(q)`` and ``H v`` are evaluated by the model at the returned ``q, v`` instead (the outputs fix them).

Every defect is dimensionless (relative to the size of the terms it is a defect of), and every tolerance is
derived from the method's order and step and from the check's own error (see :func:`tolerances`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from servocon.results.along import copy_rows, joined_motion, zero_subnormals
from servocon.verification.defects import defect_maxima, loop_jit
from servocon.verification.differences import derivative, noise_gain
from servocon.verification.grid import REFERENCE_LEVELS, grid_reference
from servocon.verification.riding import applies
from servocon.verification.scales import column_max, mass_weighted_scales, output_scales, rest_floors
from servocon.verification.simulation_check import simulation_check
from servocon.verification.tolerances import MAX_TOLERANCE, method_tolerances, short_window

__all__ = ["Verification", "verify"]

# Index of the stepped system from which rounding is amplified like dt^-(index - 1) (solve.HIGH_INDEX).
HIGH_INDEX_ADVICE = 5
# Relative noise the solvers leave in q and v: Newton stops at an increment of 1e-10 relative (README).
CONVERGENCE_NOISE = 1e-10


@dataclass(frozen=True)
class Verification:
    """Outcome of :func:`verify`.  Defects are dimensionless maxima over the returned interval:

    - ``equation_defect``: ``|M a + k - g - B u|_j`` over the force scale ``max_t (|M| |a| + |k| + |g| +
      |B u|)_j`` of each coordinate (the size of the terms of its equation), and ``|q' - v|_j`` over
      ``max_t |v_j|``, the larger of the two;
    - ``tracking_error``: ``|Phi(q) - y~|`` over the range of ``y~``, and ``|H v - y~'|`` over ``max |y~'|``;
    - ``simulation_error``: ``|y_plant - y~|`` over the range of ``y~`` when the plant, eq. (1), is driven by
      the returned inputs from the returned initial state (None where not computed: see ``reasons``).

    ``tolerance`` holds the bound of each; ``ok`` is True when every defect is within its bound.
    """

    ok: bool
    equation_defect: float
    tracking_error: float
    simulation_error: float | None
    tolerance: dict[str, float]
    reasons: list[str] = field(default_factory=list)
    seconds: float = 0.0
    details: dict[str, float] = field(default_factory=dict)
    # What to do when the check fails ("" when it passed).
    advice: str = ""

    def __str__(self) -> str:
        simulation = "-" if self.simulation_error is None else f"{self.simulation_error:.1e}"
        simulation_tol = self.tolerance.get("simulation")
        simulation += "" if simulation_tol is None else f" (tol {simulation_tol:.1e})"
        return (
            f"verification {'ok' if self.ok else 'FAILED'}: equation defect {self.equation_defect:.1e} "
            f"(tol {self.tolerance['equation']:.1e}), tracking {self.tracking_error:.1e} "
            f"(tol {self.tolerance['tracking']:.1e}), simulation {simulation}, {self.seconds * 1e3:.1f} ms"
        )


def _equation_defects(
    problem, t, Q, V, U, pieces, terms=None, duration=None, jit=None, grid=None, motion=None, peak=None
):
    """Dimensionless defects of ``q' = v`` and of eq. (1), with derivatives of the returned ``q, v`` from finite
    differences or splines, and the part of them that the solvers' convergence tolerance alone can cause.
    ``terms``: ``(M, k, g, B)`` at the returned ``(q, v)`` where the solve has them already; ``duration``: the
    maneuver's, for the floors of the scales of coordinates that do not move (:func:`rest_floors`); ``jit``: how
    the row-wise pass runs (:func:`~servocon.verification.defects.defect_maxima`); ``grid``: the
    :class:`~servocon.verification.grid.GridReference` of ``t``, where the caller has it; ``motion``: ``([q, v]``
    as one C-contiguous array, the column maxima of its magnitudes``)`` where the caller has them
    (:func:`_motion`); ``peak``: the row terms' maxima (:func:`~servocon.verification.defects.defect_maxima`)
    where the solve's own pass evaluated them (:mod:`servocon.verification.riding`)."""
    if motion is None:
        f = Q.shape[1]
        motion = np.empty((Q.shape[0], 2 * f))
        motion[:, :f], motion[:, f:] = Q, V
        motion = (motion, None)
    motion, sizes = motion
    f = motion.shape[1] // 2
    # Each row relative to the size of its terms (a componentwise backward error): a coordinate whose inertial
    # terms cancel to a small net force must not magnify the truncation error of the accelerations.  The
    # maxima over the rows of |defect| / scale are max |defect| / scale (division by a positive number is
    # monotone in floating point): the pass returns the column maxima only.
    if peak is None:
        if terms is None:
            terms = problem.compiled.along(motion[:, :f], motion[:, f:], problem.parameter_vector)[3:]
        differentiated = derivative(t, motion, pieces, None if grid is None else grid.uniform)
        peak = defect_maxima(terms[:4], motion, U, differentiated, jit, sizes)
    force_scale, velocity_scale = mass_weighted_scales(peak["terms"], peak["velocity"], peak["diagonal"])
    force_floor, velocity_floor = rest_floors(peak["position"], peak["rest"], duration or float(t[-1] - t[0]))
    force_scale, velocity_scale = np.maximum(force_scale, force_floor), np.maximum(velocity_scale, velocity_floor)
    # Noise of CONVERGENCE_NOISE relative in q and v, differentiated on the finest step.
    amplification = CONVERGENCE_NOISE * noise_gain() / (float(np.min(np.diff(t))) if grid is None else grid.min_step)
    kinematic_noise = amplification * peak["position"] / velocity_scale
    dynamic_noise = amplification * peak["noise"] / force_scale  # |M| max|v|, row by row
    return {
        "kinematic_defect": float(np.max(peak["kinematic"] / velocity_scale)),
        "dynamic_defect": float(np.max(peak["defect"] / force_scale)),
        "noise": float(max(kinematic_noise.max(), dynamic_noise.max())),
    }


def _tracking_errors(
    result, reference, scales=None, recomputed=None, output=None, difference=None
) -> tuple[float, float]:
    """Position and velocity tracking errors over their scales: from the Result's outputs and velocity residual,
    or from ``recomputed`` ``(y, H v - y~')`` that the model gave at the returned ``q, v``; ``output``: the
    :func:`output_scales` of ``scales``, where the caller has them; ``difference``: ``y - y~`` of the Result's
    outputs against ``reference``, where the caller knows it is computed already."""
    if output is None:
        output = output_scales(*(scales if scales is not None else (reference, None)))
    position_scale, velocity_scale = output
    y, residual = recomputed if recomputed is not None else (result.y, result.velocity_residual)
    if recomputed is not None or difference is None:
        difference = y - reference[0]
    # The largest of each column over its scale (the division is monotone: the same numbers as row by row).
    position = np.max(column_max(np.abs(difference)) / position_scale)
    velocity = np.max(column_max(np.abs(residual)) / velocity_scale)
    return float(position), float(velocity)


def _motion(result, terms=None) -> tuple[np.ndarray, np.ndarray]:
    """``[q, v]`` of ``result`` as one C-contiguous array with its subnormal numbers zero
    (:func:`~servocon.results.along.joined_motion`), and the column maxima of its magnitudes (``max |q_j|``,
    ``max |v_j|``: NaN where a column has one).  The array the solve's post-processing joined where ``terms``
    (its :class:`~servocon.results.postprocess.ModelTerms`) were evaluated at the result's own ``q`` and ``v``
    arrays (a model evaluation's input, not a product of the scheme), else a copy of the check's own."""
    kept = getattr(terms, "motion", None)
    if kept is not None and kept[0] is result.q and kept[1] is result.v:
        motion = kept[2]
    else:
        motion = joined_motion(result.q, result.v)
    # Subnormal numbers (the ~1e-320 velocities a BDF loop leaves at rest) cost ~100 cycles per operation and
    # change no defect: they are zeros here, and a column's largest magnitude is zero where it was subnormal.
    return motion, column_max(np.abs(motion))


def _inputs(result) -> tuple[np.ndarray, float]:
    """``[u, lambda]`` of ``result`` (a constrained model's reactions after its inputs) as a C-contiguous array
    of the check's own, with its subnormal numbers zero (as the motion's, :func:`_motion`), and its largest
    magnitude (NaN where it has one)."""
    solved = result.solved_inputs
    U = np.empty(solved.shape)
    if solved.ndim != 2 or not copy_rows(solved, U):
        U[...] = solved
    magnitude = zero_subnormals(U)
    return U, float(np.max(magnitude)) if U.size else 0.0


def _all_finite(*arrays: np.ndarray) -> bool:
    """Whether every value of the ``arrays`` is finite: their smallest and largest are (a NaN makes both NaN, an
    infinity one of them; two reductions and no temporary array, fast on contiguous arrays)."""
    return all(np.isfinite(np.min(a)) and np.isfinite(np.max(a)) for a in arrays)


def _advice(result, analysis, coarse: bool) -> str:
    """What to try instead of the route that produced a failed ``result``."""
    info = result.provenance
    formulation, method = info.get("formulation"), info.get("method")
    # The index of the system the method stepped (provenance), or of DAE (11) for the array routes.
    high_index = int(info.get("index", analysis.index)) >= HIGH_INDEX_ADVICE
    steps = []
    if formulation not in ("flat", "reduced"):
        steps.append(
            "formulation='flat' (pointwise, exact)"
            if analysis.flat
            else "formulation='reduced' (hidden constraints exact)"
        )
        if method not in ("euler", "cvodes") and high_index:
            steps.append("method='euler' (higher orders amplify rounding at this index)")
    if coarse or not high_index:  # at a high index a smaller dt amplifies the rounding further
        steps.append(f"a smaller dt (now {info.get('dt')} s)")
    steps = steps or ["another formulation"]
    return "Do not use these inputs. Try " + ", or ".join(steps) + "; see result.verification.reasons."


def followed_problem(problem, result):
    """The problem with the trajectory ``result`` followed: a solve on an ``"auto"`` trajectory chooses its
    smoothness (``result.provenance["smoothness"]``), and the simulation must be compared with that y~."""
    value = (result.provenance.get("smoothness") or {}).get("value")
    trajectory = problem.trajectory
    if getattr(trajectory, "auto_smoothness", False) and value is not None and value != trajectory.smoothness:
        return problem._with_smoothness(value)
    return problem


def verify(problem, result, simulate: bool | None = None, terms=None) -> Verification:
    """Check ``result`` (a solution of ``problem``) independently of the scheme that produced it.

    ``simulate``: run the forward simulation of the plant (default: where the internal dynamics is stable,
    marginal or absent; an unstable one diverges from any error and is skipped).  ``terms``: the model's
    ``(M, k, g, B)`` evaluated at the result's ``(q, v)``, where the caller has them (a model evaluation,
    not a product of the scheme: they do not weaken the check).
    """
    start = time.perf_counter()
    problem = followed_problem(problem, result)  # the y~ the solve followed, not the trajectory's nominal one
    t = result.t
    riding = getattr(terms, "check", None)
    riding = riding if applies(riding, problem, result, terms) else None
    if riding is None:
        motion, sizes = _motion(result, terms)
        U, largest_input = _inputs(result)
        finite = np.isfinite(largest_input)
    else:  # the row terms are evaluated: the motion and inputs are read, not copied
        motion, sizes, U = terms.motion[2], riding.sizes, None
        read = terms.inputs[1]  # the result's inputs, as the pass read them (riding.applies)
        finite = not read.size or _all_finite(read)
    if not (np.all(np.isfinite(sizes)) and finite and _all_finite(result.y)):
        tolerance = {"equation": 0.0, "tracking": 0.0}
        return Verification(False, np.inf, np.inf, None, tolerance, ["the result has non-finite values"])
    trajectory = problem.trajectory
    reference = getattr(terms, "reference", None)  # as the solve evaluated it on this grid
    if reference is None or reference.shape[:2] != (REFERENCE_LEVELS + 1, t.size):
        reference = trajectory.derivatives(t, REFERENCE_LEVELS)
    f = motion.shape[1] // 2
    Q, V = motion[:, :f], motion[:, f:]
    jit = loop_jit(result, terms)
    analysis = problem.analysis()
    # The grid's pieces, the sizes of y~ and the check's own error: kept per grid (verification/grid.py).
    grid = grid_reference(problem, t, reference, analysis, jit) if riding is None else riding.grid
    pieces, scales, check_error = grid.pieces, grid.scales, grid.check_error
    peak = None if riding is None else riding.maxima
    defects = _equation_defects(problem, t, Q, V, U, pieces, terms, scales[1], jit, grid, (motion, sizes), peak)
    recomputed = None
    if getattr(analysis, "fully_specified", False):  # no plant simulation: the outputs from q and v, by the model
        Phi, H, *_ = problem.compiled.along(Q, V, problem.parameter_vector)
        recomputed = (Phi[..., 0], (H @ V[..., None])[..., 0] - reference[1])
    # Where the solve's residuals are the Result's own, against this very y~: its position residual is y - y~.
    residuals = getattr(terms, "residuals", None)
    own = residuals is not None and residuals[0] is result.position_residual and reference is terms.reference
    difference = result.position_residual if own else None
    position, velocity = _tracking_errors(result, reference, scales, recomputed, grid.output_scales, difference)
    limits = method_tolerances(problem, analysis, result, reference, grid.rate, grid.max_step)
    details = {**defects, "position_error": position, "velocity_error": velocity, "check_error": check_error}
    details.update(limits.details)
    equation_defect = max(defects["kinematic_defect"], defects["dynamic_defect"])
    tracking = max(position, velocity)
    bounds = {"equation": limits.equation + check_error + defects["noise"], "tracking": limits.tracking}
    # A bound above MAX_TOLERANCE cannot tell a correct result from a wrong one: it is capped (a coarse step
    # then fails only what is wrong by more than that).
    tolerance = {name: min(bound, MAX_TOLERANCE) for name, bound in bounds.items()}
    coarse = max(bounds.values()) > MAX_TOLERANCE
    failures, notes = [], []
    if coarse:
        notes.append(
            f"the step is coarse for the motion ({limits.description}): the bounds "
            f"{', '.join(f'{b:.1e}' for b in bounds.values())} are capped at {MAX_TOLERANCE:g}"
        )
    # "not within", not "above": a NaN defect (a model term undefined along the motion) fails the check.
    if not equation_defect <= tolerance["equation"]:
        which = "M a + k - g - B u" if defects["dynamic_defect"] >= defects["kinematic_defect"] else "q' - v"
        failures.append(
            f"the equations of motion are violated: |{which}| reaches {equation_defect:.2e} of its scale "
            f"(tolerance {tolerance['equation']:.1e} for {limits.description})"
        )
    if not tracking <= tolerance["tracking"]:
        failures.append(
            f"the outputs miss the prescribed motion: position {position:.2e} of the output range, velocity "
            f"{velocity:.2e} of max |y~'| (tolerance {tolerance['tracking']:.1e})"
        )
    simulated, bound, note = simulation_check(
        problem, result, reference, limits, analysis, simulate, scales, pieces, jit, grid
    )
    if simulated is None:
        notes.append(f"no forward simulation: {note}")
    else:
        tolerance["simulation"] = bound = min(bound, 2 * MAX_TOLERANCE)  # equation + tracking, each capped
        details["simulation_substeps"], longest = float(note[0]), note[1]
        if longest < t[-1] - t[0]:
            notes.append(
                f"the forward simulation runs in spans of up to {longest:.6g} s, each from the result's state at "
                "its start: over a longer span the open-loop plant's drift along its free modes (its bound grows "
                "like 1 + omega T) could not tell right inputs from wrong ones"
            )
        if not simulated <= bound:
            failures.append(
                f"the plant driven by these inputs misses the prescribed motion by {simulated:.2e} of the "
                f"output range (tolerance {bound:.1e})"
            )
    seconds = time.perf_counter() - start
    advice = _advice(result, analysis, coarse) if failures else ""
    window = short_window(limits, scales[0], t, trajectory) if failures else None
    if window is not None:  # not verified, and not "do not use these inputs": the check cannot resolve the run
        notes.insert(0, window)
        advice = window[window.index("These inputs") :] + "."
    reasons = failures + notes
    return Verification(
        not failures, equation_defect, tracking, simulated, tolerance, reasons, seconds, details, advice
    )
