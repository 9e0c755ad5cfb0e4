"""What accuracy a route promises: the bounds :mod:`servocon.verification.checks` holds a Result to.

A fixed-step method of order ``k`` approximates derivatives with a local error ``~ C_k dt^k x^(k+1)``, so the
defect of its solution in the equations of motion (with exact derivatives of a smooth interpolant), relative to
the size of the terms, is ``~ C_k (dt omega)^k`` where ``omega`` is the fastest rate in the motion.  ``omega``
is taken from the problem, not from the returned data (noise in a wrong result must not loosen its own
tolerance): the prescribed motion's ``max |y~''| / max |y~'|`` and the plant's linearised frequencies and
damping rates at the returned initial state.  The inputs of a rest-to-rest maneuver have kinks at its ends,
which caps the order near them (``DESIGN.md``: the smoothness caps the method's order).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from servocon.solvers.buffered import BufferedFunction
from servocon.solvers.error_control import ErrorControl

# Bound on the defect of a fixed-step solution of (check) order k, in units of (dt omega)^k:
# ORDER_CONSTANT * ORDER_GROWTH^(k - 1).  Largest ratios measured on correct runs: the paper's (arm, crane2d,
# two-mass, three-mass, chains n = 2 and damped n = 3; projection; dt = 1 and 4 ms) 0.35 at k = 1, 1.04 at
# k = 2, 2.3 at k = 3 (the ratio grows by at most 3 per order); 40 random linear systems (f = 2..4, BE on
# DAEs 15 and 18, dt omega ~ 0.01) 2.1 at k = 1.  The constant leaves a factor ~5 above the largest for models
# not seen; the failures this check exists for are 1e2-1e15 above the bound.  The tracking errors measured are
# below the same bound (0.32 at k = 1, 0.04 at k = 2), so it serves both.
ORDER_CONSTANT = 10.0
ORDER_GROWTH = 3.0
# Adaptive routes (CVODES, adaptive Radau IIA) control the local error to rtol: largest equation defect
# measured 68 rtol (arm, serial-arm n = 3, rtol 1e-4 .. 1e-8, output every 1 or 10 ms), tracking 9 rtol.
ADAPTIVE_EQUATION_CONSTANT = 1000.0
ADAPTIVE_TRACKING_CONSTANT = 100.0
# What any converged solution meets anyway (rounding of the model functions and of the defect itself).
ROUNDING = 1e-9
# Order of Radau IIA's solution as the check sees it: its inputs converge at order 2 at index 3 (measured,
# README), below its order 5.
RADAU_CHECK_ORDER = 2
# The reduced derivative array's q' = v holds to order 2 with BDF3-5 on the arm (the defect falls 4x when dt
# halves) and only to first order with BDF2 on random orthogonal linear systems: the internal states'
# derivatives come from the BDF rows.
REDUCED_CHECK_ORDER = 1
# A tolerance above this (10 % of the scale) cannot tell a correct result from a wrong one: where the step is
# too coarse for the motion, the bounds are capped here (and the reasons say so) rather than pass anything.
MAX_TOLERANCE = 0.1
# Smallest rate accepted for omega: a problem with no dynamics would give omega = 0.
RATE_FLOOR = 1e-300
PLANT_RATES_KEPT = 16  # initial states whose plant rate a problem keeps


def order_constant(k: int) -> float:
    """The bound's constant at (check) order ``k`` (see ORDER_CONSTANT)."""
    return ORDER_CONSTANT * ORDER_GROWTH ** (k - 1)


@dataclass(frozen=True)
class Limits:
    """The bounds of one Result, and where they come from."""

    equation: float
    tracking: float
    description: str
    order: int | None
    omega: float
    plant_omega: float
    details: dict[str, float] = field(default_factory=dict)


def _linearisation(compiled) -> ca.Function:
    """``(q, v, u, p) -> (M, dF/dq, dF/dv)`` with ``F = g - k + B u``, built once per compiled problem."""

    def build():
        q, v, p = compiled.q, compiled.v, compiled.p
        M, k, g, B = compiled.dynamics(q, v, p)
        u = ca.SX.sym("u", B.shape[1])
        F = g - k + ca.mtimes(B, u)
        function = ca.Function("linearisation", [q, v, u, p], [M, ca.jacobian(F, q), ca.jacobian(F, v)])
        return BufferedFunction(function)  # called without conversions of its arguments and results

    return compiled.functions.get(("verification linearisation",), build)


def plant_rate(problem, q0, v0, u0) -> float:
    """The plant's fastest free frequency [1/s] linearised at ``(q0, v0, u0)``: ``sqrt|lambda|`` of
    ``M^-1 dF/dq`` (the damping rates are left out: a damper slows a motion, it does not make it faster)."""
    state = [np.ascontiguousarray(x, dtype=float) for x in (q0, v0, u0, problem.parameter_vector)]

    def computed() -> float:
        M, Fq, _ = _linearisation(problem.compiled)(*state)
        rates = np.sqrt(np.abs(np.linalg.eigvals(np.linalg.solve(M, Fq))))
        return float(np.max(rates[np.isfinite(rates)], initial=0.0))

    # Kept per state (a plan's runs from one start check against the same rate): the key is the state's values.
    kept = getattr(problem, "data_cache", None)
    if kept is None:
        return computed()
    return kept.get(("verification plant rate", *(x.tobytes() for x in state)), computed, keep=PLANT_RATES_KEPT)


def trajectory_rate(reference: np.ndarray) -> float:
    """The prescribed motion's rate [1/s]: the largest ``max |y~^(j+1)| / max |y~^(j)|`` over the levels
    ``j >= 1`` given and the outputs that move (a BDF-k defect scales with ``x^(k+1) / x'``, and the ratio grows
    with the level for a rest-to-rest polynomial)."""
    # (levels, outputs), reduced along contiguous memory (numpy's reduction over the rows of a narrow array is
    # ~10x slower; the maxima are the same).
    peaks = np.ascontiguousarray(np.abs(reference).transpose(0, 2, 1)).max(axis=2)
    rates = [peaks[j + 1][peaks[j] > 0] / peaks[j][peaks[j] > 0] for j in range(1, peaks.shape[0] - 1)]
    return float(max((np.max(r, initial=0.0) for r in rates), default=0.0))


def method_order(provenance: dict) -> int | None:
    """Order of the fixed-step method that produced a Result as the check sees it; None for pointwise
    (exact) and adaptive routes."""
    method = provenance.get("method")
    if provenance.get("adaptive") or method in ("cvodes", "pointwise Newton", None):
        return None
    if method == "euler":
        return 1
    if method == "trapezoid":  # stable inversion's boundary value problem (servocon.routes.stable_inversion)
        return 2
    if method == "radau":
        return RADAU_CHECK_ORDER
    if isinstance(method, str) and method.startswith("bdf") and method[3:].isdigit():
        order = int(method[3:])
        return min(order, REDUCED_CHECK_ORDER) if provenance.get("formulation") == "reduced" else order
    return None


def effective_order(order: int, smoothness: int | None, index: int) -> int:
    """The method's order, capped by the trajectory: the inputs have ``smoothness - (index - 1)`` continuous
    derivatives, so the velocities ``1 + that`` and a k-step derivative formula is that accurate near a kink."""
    if smoothness is None:
        return order
    return max(1, min(order, 1 + smoothness - (index - 1)))


def method_tolerances(
    problem, analysis, result, reference: np.ndarray, rate: float | None = None, dt: float | None = None
) -> Limits:
    """The bounds on the equation defect and the tracking error that ``result``'s route promises
    (``reference``: y~, y~', y~'', ... on the result's grid; ``rate``: its :func:`trajectory_rate` and ``dt``:
    the grid's largest step, where the caller has them)."""
    info = result.provenance
    omega_plant = plant_rate(problem, result.q[0], result.v[0], result.solved_inputs[0])
    omega = max(trajectory_rate(reference) if rate is None else rate, omega_plant, RATE_FLOOR)
    duration = float(result.t[-1] - result.t[0])
    # ODE (13) meets only the acceleration-level servo-constraint: its position error is a global error, which
    # can grow like omega T.  The DAEs and derivative arrays meet the position level to Newton's tolerance.
    growth = 1.0 + omega * duration if info.get("formulation") == "ode" else 1.0
    order = method_order(info)
    details = {"omega": omega, "plant_omega": omega_plant}
    if info.get("formulation") == "flat":
        description = "a pointwise solve (exact up to rounding)"
        return Limits(ROUNDING, ROUNDING, description, None, omega, omega_plant, details)
    if order is None:
        rtol = float(info.get("rtol", ErrorControl.rtol))
        equation = ADAPTIVE_EQUATION_CONSTANT * rtol + ROUNDING
        tracking = ADAPTIVE_TRACKING_CONSTANT * rtol * growth + ROUNDING
        return Limits(equation, tracking, f"error control at rtol = {rtol:g}", None, omega, omega_plant, details)
    if dt is None:
        dt = float(np.max(np.diff(result.t))) if result.t.size > 1 else float(info.get("dt", 0.0))
    k = effective_order(order, problem.trajectory.smoothness, analysis.index)
    bound = order_constant(k) * (dt * omega) ** k
    details.update(order=float(k), dt_omega=dt * omega)
    description = f"order {k} at dt = {dt:g} s (dt omega = {dt * omega:.1e})"
    return Limits(bound + ROUNDING, bound * growth + ROUNDING, description, k, omega, omega_plant, details)


def oscillation_rate(analysis) -> float:
    """The fastest oscillation [1/s] of the internal dynamics (the largest imaginary part of its eigenvalues), 0
    without one."""
    rates = [abs(complex(z).imag) for z in getattr(analysis, "zero_dynamics_eigenvalues", None) or ()]
    return max((r for r in rates if np.isfinite(r)), default=0.0)


def free_oscillation(t: np.ndarray, analysis, levels: int) -> np.ndarray:
    """``sin(w t)``, ``cos(w t)`` and their derivatives up to ``levels`` on the grid (shaped like a reference y~,
    y~', ...), at the fastest oscillation ``w`` of the internal dynamics (:func:`oscillation_rate`); zeros
    without one."""
    w = oscillation_rate(analysis)
    signals = np.zeros((levels + 1, t.size, 2))
    if w > 0:
        for j in range(levels + 1):  # d^j/dt^j sin(w t) = w^j sin(w t + j pi/2), and cos likewise
            signals[j, :, 0] = w**j * np.sin(w * t + j * np.pi / 2)
            signals[j, :, 1] = w**j * np.cos(w * t + j * np.pi / 2)
    return signals


def short_window(limits: Limits, maneuver: np.ndarray, t: np.ndarray, trajectory) -> str | None:
    """Why the check cannot confirm a run that ends early in its maneuver, or None.  Starting from rest, y~ grows
    like a power of ``t - t0``: on a window of a few steps its derivatives' ratios (``limits.omega``) are ~k / the
    window, not a rate of the motion, and the check would measure the scheme's error against the window's own
    tiny size.  Such a run is not shown wrong (its values are those of the longer run), and not shown right."""
    k = limits.order
    if k is None or t[-1] >= float(trajectory.t_end) or t.size < 2:
        return None
    dt = float(np.max(np.diff(t)))
    omega = max(trajectory_rate(maneuver), limits.plant_omega, RATE_FLOOR)  # over the whole maneuver
    window_bound, maneuver_bound = order_constant(k) * (dt * limits.omega) ** k, order_constant(k) * (dt * omega) ** k
    if window_bound <= MAX_TOLERANCE or maneuver_bound > MAX_TOLERANCE:
        return None
    return (
        f"the run covers {t.size - 1} steps ({t[-1] - t[0]:.3g} s) of a maneuver to t = {float(trajectory.t_end):.6g} "
        f"s: on that window the prescribed motion changes at {limits.omega:.3g} 1/s (over the whole maneuver at "
        f"{omega:.3g} 1/s), which the step does not resolve, so the check cannot tell the scheme's error from a "
        f"wrong answer. These inputs are not shown wrong: solve to t = {float(trajectory.t_end):.6g} s to have "
        "them checked"
    )


def simulation_horizon(limits: Limits, t: np.ndarray, rest_end: float, cap: float, per_unit_growth: float) -> int:
    """How many points of ``t`` one span of the forward simulation covers.  Its bound grows like ``1 + omega T``
    (an error in the state drifts along the plant's free modes: a trolley or a free rotation integrates a velocity
    error for ever), so past the time where ``per_unit_growth (1 + omega T)`` exceeds ``cap`` a simulation could
    not tell a right answer from a wrong one.  A span covers at least the maneuver and its rest (``rest_end``, the
    problem's default end), and the whole run where the bound allows."""
    omega = max(limits.omega, RATE_FLOOR)
    reach = (cap / per_unit_growth - 1.0) / omega if per_unit_growth > 0 else np.inf
    end = max(float(t[0]) + reach, rest_end)
    return max(int(np.searchsorted(t, end, side="right")), 2)
