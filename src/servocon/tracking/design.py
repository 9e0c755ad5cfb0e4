"""Which controller a problem admits, the order of its error dynamics, and the default poles."""

from __future__ import annotations

import numpy as np

from servocon.exceptions import OptionError, RealizationError
from servocon.tracking.gains import error_dynamics
from servocon.tracking.state_feedback import butterworth_poles

CONTROLLERS = ("feedforward", "computed-input", "dae", "flat-feedback", "state-feedback")
# Default error dynamics: an order-fold pole at -BANDWIDTH_PER_MANEUVER / duration: about two periods of the
# closed-loop error per maneuver, fast against the maneuver, slow against a 1 kHz sample rate.
BANDWIDTH_PER_MANEUVER = 4 * np.pi
# Largest |pole| x sample interval for which the sampled loop behaves as the continuous design (the zero-order
# hold delays by h / 2: a phase lag of |p| h / 2 rad at the pole).
MAX_POLE_INTERVAL = 0.2


def choose_controller(analysis) -> str:
    """``"auto"``: state feedback around the stable inverse for unstable internal dynamics, computed input (8)
    for orthogonal realization, flat feedback (33) for flat problems, else the DAE controller."""
    if analysis.internal_dynamics == "unstable":
        return "state-feedback"
    if analysis.p == analysis.m:
        return "computed-input"
    return "flat-feedback" if analysis.flat else "dae"


def check_admissible(name: str, analysis) -> None:
    """Refuse a controller the problem's structure does not admit, saying which one does."""
    if name not in CONTROLLERS:
        raise OptionError(f"Unknown controller '{name}'. Choose one of: {', '.join(CONTROLLERS)} (or 'auto').")
    if name not in ("feedforward", "state-feedback") and analysis.internal_dynamics == "unstable":
        raise RealizationError(
            f"'{analysis.model}' has unstable internal dynamics (zero-dynamics eigenvalues with positive real "
            f"part): a causal controller that makes the outputs follow y~ drives the unobserved motion away, so "
            f"the closed loop diverges whatever the poles. Use controller='state-feedback' around the stable inverse "
            f"(formulation='stable-inversion'), choose another output (for the arm, kappa < 0.5) or "
            f"redesign the system; servocon refuses to return a diverging result."
        )
    if name == "computed-input" and analysis.p < analysis.m:
        raise RealizationError(
            f"controller='computed-input' is law (12), which needs orthogonal realization (p = m); "
            f"'{analysis.model}' has {analysis.realization} realization (p = {analysis.p} < m = {analysis.m}). "
            f"Use controller='dae' or, for a flat problem, 'flat-feedback'."
        )
    if name == "flat-feedback" and not analysis.flat:
        raise RealizationError(
            f"controller='flat-feedback' needs a differentially flat problem; '{analysis.model}' has "
            f"{analysis.internal_dynamics_dim}-dimensional internal dynamics. Use controller='dae'"
            + (" or 'computed-input'." if analysis.p == analysis.m else ".")
        )


def error_order(name: str, analysis) -> int:
    """The order of the error dynamics: 2 for (8) (orthogonal realization), the flatness order r for (33),
    else the index of DAE (11) minus one (the highest output derivative the inputs reach)."""
    if name == "feedforward":
        return 0
    if name == "state-feedback":
        return 2 * analysis.f  # the whole state (q, v)
    if name == "computed-input" or analysis.p == analysis.m and name == "dae":
        return 2
    return analysis.flatness_order if analysis.flat else analysis.index - 1


def design(name: str, analysis, trajectory, poles=None, bandwidth=None, interval: float | None = None, integral=False):
    """The :class:`~servocon.tracking.gains.ErrorDynamics` of controller ``name`` (None for feedforward)."""
    order = error_order(name, analysis)
    if order == 0:
        if poles is not None or bandwidth is not None or integral:
            raise OptionError("controller='feedforward' has no feedback: poles, bandwidth and integral do not apply.")
        return None
    if poles is None and bandwidth is None:
        bandwidth = BANDWIDTH_PER_MANEUVER / (trajectory.t_end - trajectory.t_start)
    if name == "state-feedback":
        if integral:
            raise OptionError("controller='state-feedback' has no integral action; use an output controller for it.")
        if poles is None:
            poles = butterworth_poles(order, float(bandwidth)) if np.isfinite(bandwidth) and bandwidth > 0 else [-1.0]
            bandwidth = None
    dynamics = error_dynamics(order, poles, bandwidth, integral=bool(integral))
    fastest = max(abs(p) for p in dynamics.poles)
    if interval is not None and fastest * interval > MAX_POLE_INTERVAL:
        raise OptionError(
            f"The fastest requested pole, |p| = {fastest:.4g} 1/s, is too fast for the sample interval "
            f"{interval:.4g} s (|p| h = {fastest * interval:.3g} > {MAX_POLE_INTERVAL}): the held input lags the "
            f"law by half an interval. Raise the rate to at least {fastest / MAX_POLE_INTERVAL:.4g} Hz or use "
            "slower poles."
        )
    return dynamics
