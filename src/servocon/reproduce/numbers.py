"""servocon's value of each number the paper states, beside the paper's, with the difference.

Every comparison is a :class:`Comparison`; :func:`paper_comparisons` builds them from the case runs of
:mod:`servocon.reproduce.cases` and a few direct evaluations of the public API (``decoupling_matrix``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

import servocon
from servocon.reproduce import paper
from servocon.reproduce.closed_forms import chain_flat, eq_32_agrees_with_derivation

# A first-order scheme (backward Euler, the paper's) reaches the rest state at t = tau only up to its
# discretization error, O(dt) relative to the signal where the inputs have kinks (the ends of the maneuver):
# allowed up to this error constant times dt times the largest value of the signal over the run.
EULER_ERROR_CONSTANT = 10.0
# Positions of a flat problem are algebraic in y~ (eq. 21): exact up to rounding.
POSITION_TOLERANCE = 1e-9
# The damped two-mass system does not reach rest at tau (Sect. 4.3): its distance from rest must be at least
# this many times the error of the undamped one, which does.
NOT_AT_REST_FACTOR = 10.0
# Sect. 4.1: the undamped arm's swing of beta after tau may not grow beyond this factor (bounded); the damped
# arm's must fall below this fraction of its swing just after tau by the end of the run (settled).
NO_GROWTH = 1.05
SETTLED = 0.5


@dataclass
class Comparison:
    """One stated number: the paper's value, servocon's, their difference and whether it is within tolerance."""

    quantity: str
    source: str  # the paper's equation or section
    paper: str
    servocon: str
    difference: float | None
    tolerance: float | None
    ok: bool
    note: str = ""
    values: dict = field(default_factory=dict)  # the numbers behind the strings, for tests and tables


def _matrix(a) -> str:
    rounded = np.round(np.asarray(a, dtype=float), 5) + 0.0  # + 0.0: no "-0.00000"
    return "[" + "; ".join(" ".join(f"{x:+.5f}" for x in row) for row in rounded) + "]"


def _vector(a, digits: int = 6) -> str:
    return "[" + ", ".join(f"{x + 0.0:.{digits}g}" for x in np.asarray(a, dtype=float).ravel()) + "]"


def eq_29() -> list[Comparison]:
    """10^3 Y of the crane at l = 3 m, theta = -10, 0, 10 deg.

    servocon counts F towards +x; the printed F column corresponds to F counted towards -x (the paper does not
    state its senses; docs/paper-notes.md), so that column's sign is flipped before comparing.
    """
    crane = servocon.load("crane2d")
    flip_F = np.diag([-1.0, 1.0])
    rows = []
    for theta, printed in paper.EQ_29.items():
        Y = 1e3 * crane.decoupling_matrix([0.0, paper.EQ_29_ROPE_LENGTH, math.radians(theta)]) @ flip_F
        difference = float(np.max(np.abs(Y - np.array(printed))))
        rows.append(
            Comparison(
                f"10^3 Y, l = 3 m, theta = {theta} deg",
                "eq. (29)",
                _matrix(printed),
                _matrix(Y),
                difference,
                paper.EQ_29_TOLERANCE,
                difference <= paper.EQ_29_TOLERANCE,
                "F counted towards -x (servocon: +x); det Y = " + f"{np.linalg.det(Y):.1e}",
                {"theta": theta, "paper": np.array(printed), "servocon": Y},
            )  # fmt: skip
        )
    return rows


def arm_limit() -> list[Comparison]:
    """The 48 deg limit of eq. (25) (kappa = 0.5) and Y > 0 everywhere for kappa = 1/3."""

    def Y(kappa, beta):
        return servocon.load("arm", kappa=kappa).decoupling_matrix([0.0, beta])[0, 0]

    beta0 = math.degrees(brentq(lambda b: Y(paper.ARM_LIMIT_KAPPA, b), 0.1, 1.5, xtol=1e-14))
    difference = beta0 - paper.ARM_LIMIT_DEG
    betas = np.linspace(-math.pi, math.pi, 721)
    smallest = min(Y(1 / 3, b) for b in betas)
    return [
        Comparison(
            "|theta2 - theta1| where Y changes sign, kappa = 0.5", "eq. (25)", f"c.a. {paper.ARM_LIMIT_DEG:g} deg",
            f"{beta0:.4f} deg", difference, paper.ARM_LIMIT_TOLERANCE_DEG,
            abs(difference) <= paper.ARM_LIMIT_TOLERANCE_DEG, "arccos(2/3) = 48.1897 deg", {"servocon": beta0},
        ),
        Comparison(
            "min Y over theta2 - theta1 in [-180, 180] deg, kappa = 1/3", "eq. (25)", "> 0 (Y > 0 assured)",
            f"{smallest:.4g} 1/(kg m^2)", None, None, smallest > 0, "721 angles", {"servocon": smallest},
        ),
    ]  # fmt: skip


def _at(run, time: float) -> int:
    return int(np.argmin(np.abs(run.result.t - time)))


def final_state(run, label: str, q_f, v_f, u_f, source: str, printed_u: str = "") -> list[Comparison]:
    """q, v and u at t = tau against the rest state the paper states, within the scheme's O(dt) error
    (``printed_u``: how the paper prints ``u_f`` where that differs from what is compared)."""
    result = run.result
    i = _at(run, run.tau)
    dt = _step(result)
    closed = run.reference
    rows = []
    for name, value, stated, tolerance in (
        ("q", result.q[i], q_f, np.full(len(q_f), POSITION_TOLERANCE)),
        ("v", result.v[i], v_f, EULER_ERROR_CONSTANT * dt * np.max(np.abs(result.v), axis=0)),
        ("u", result.u[i], u_f, EULER_ERROR_CONSTANT * dt * np.max(np.abs(result.u), axis=0)),
    ):
        difference = np.abs(value - np.asarray(stated))
        exact = getattr(closed, name)[i] if closed is not None else None
        note = "" if exact is None else f"closed form at tau: {_vector(exact, 4)}"
        if name != "q":
            note += f"; tolerance {EULER_ERROR_CONSTANT:g} dt max|{name}| (backward Euler, O(dt) at the kink)"
        if name == "u" and printed_u:
            note += f"; printed as {printed_u}"
        rows.append(
            Comparison(
                f"{label}: {name}(tau = {run.tau:g} s)",
                source,
                _vector(stated),
                _vector(value),
                float(difference.max()),
                float(tolerance.min()),
                bool(np.all(difference <= tolerance)),
                note,
                {"paper": np.asarray(stated, dtype=float), "servocon": np.asarray(value, dtype=float)},
            )  # fmt: skip
        )
    return rows


def two_mass_damped_not_at_rest(runs) -> Comparison:
    """Sect. 4.3: with d = 10 N s/m the steady state is not reached at tau."""
    damped, undamped = runs["two-mass-damped"], runs["two-mass"]
    gap = float(np.abs(damped.result.q[_at(damped, damped.tau), 0] - paper.TWO_MASS_FINAL_Q[0]))
    undamped_gap = float(np.abs(undamped.result.q[_at(undamped, undamped.tau), 0] - paper.TWO_MASS_FINAL_Q[0]))
    return Comparison(
        "two-mass, d = 10: |x1(tau) - 2.5 m|", "Sect. 4.3", "> 0 (steady state not achieved)", f"{gap:.4g} m", None,
        None, gap > NOT_AT_REST_FACTOR * max(undamped_gap, POSITION_TOLERANCE), f"d = 0: {undamped_gap:.1e} m",
        {"servocon": gap},
    )  # fmt: skip


def crane_damping_independence(runs) -> Comparison:
    """Sect. 4.2: s(t), l(t), theta(t) do not depend on the damping."""
    a, b = runs["crane"].result, runs["crane-damped"].result
    difference = float(np.max(np.abs(a.q - b.q)))
    inputs = np.max(np.abs(a.u - b.u), axis=0)
    return Comparison(
        "crane: max |q(d = 50) - q(d = 0)| over the run", "Sect. 4.2", "0 (no influence of the damping)",
        f"{difference:.2e}", difference, POSITION_TOLERANCE, difference <= POSITION_TOLERANCE,
        f"the inputs do change: max |dF| = {inputs[0]:.4g} N, max |dMw| = {inputs[1]:.4g} N m",
        {"servocon": difference},
    )  # fmt: skip


def arm_internal_dynamics(runs) -> list[Comparison]:
    """Sect. 4.1: bounded internal dynamics with d = 0; with d = 0.2 it settles towards the final position."""
    rows = []
    for key, claim in (("arm", "bounded"), ("arm-damped", "settles after tau")):
        run = runs[key]
        t, q = run.result.t, run.result.q
        beta = np.degrees(q[:, 1] - q[:, 0])
        after = t >= run.tau
        early = after & (t <= run.tau + 2.0)
        late = t >= t[-1] - 2.0
        early_amplitude, late_amplitude = np.ptp(beta[early]), np.ptp(beta[late])
        text = f"swing of beta: {early_amplitude:.3g} deg just after tau, {late_amplitude:.3g} deg at the end"
        if key == "arm":
            # Marginal internal dynamics (undamped): the swing neither grows nor dies out physically (backward
            # Euler damps it a little numerically); bounded means it does not grow.
            ok = bool(np.isfinite(beta).all() and late_amplitude <= NO_GROWTH * early_amplitude)
            text = f"max |beta| = {np.max(np.abs(beta)):.3g} deg; " + text
        else:
            ok = bool(late_amplitude < SETTLED * early_amplitude)
        rows.append(
            Comparison(
                f"arm, {run.case.label}: internal dynamics beta = theta2 - theta1",
                "Sect. 4.1",
                claim,
                text,
                None,
                None,
                ok,
                f"t in [0, {t[-1]:g}] s",
                {"max_beta_deg": float(np.max(np.abs(beta))), "early": early_amplitude, "late": late_amplitude},
            )  # fmt: skip
        )
    return rows


def flatness_orders(runs) -> list[Comparison]:
    rows = []
    for key, source in (("crane", "Sect. 3.4, 5"), ("two-mass", "Sect. 5"), ("three-mass", "Sect. 5")):
        run = runs[key]
        stated = paper.FLATNESS_ORDER[run.case.model]
        found = run.analysis.flatness_order
        rows.append(
            Comparison(
                f"{run.case.model}, {run.case.label}: flatness order r",
                source,
                f"{stated}",
                f"{found}",
                None if found is None else float(found - stated),
                0.0,
                found == stated,
                f"index of DAE (11): {run.analysis.index} = r + 1",
                {"paper": stated, "servocon": found},
            )  # fmt: skip
        )
    return rows


def _step(result) -> float:
    """The fixed step a case study's solve used (the paper's where the result records none)."""
    return float(result.provenance.get("dt") or paper.PAPER_DT)


def arm_formulations(runs) -> Comparison:
    """Sect. 4.1: "the results are the same using any of the formulations described in Sects. 3.2 and 3.3":
    ODE (13), DAE (15) and DAE (18), each with backward Euler at the paper's step."""
    run = runs["arm"]
    dt = _step(run.result)
    base = run.result
    others = [run.problem.solve(formulation=f, dt=dt, progress=False) for f in ("ode", "coordinates")]
    dq = max(float(np.max(np.abs(r.q - base.q))) for r in others)
    du = max(float(np.max(np.abs(r.u - base.u))) for r in others)
    # Three discretizations of the same motion by a first-order scheme agree to its global O(dt) error.
    tolerance = EULER_ERROR_CONSTANT * dt * float(np.max(np.abs(base.q)))
    torque_tolerance = EULER_ERROR_CONSTANT * dt * float(np.max(np.abs(base.u)))
    return Comparison(
        "arm, d = 0: ODE (13), DAE (15) and DAE (18) give the same results", "Sect. 4.1", "the same",
        f"max |dq| = {dq:.2e} rad, max |dT| = {du:.2e} N m", dq, tolerance, dq <= tolerance and du <= torque_tolerance,
        f"backward Euler, dt = {dt:g} s; tolerance {EULER_ERROR_CONSTANT:g} dt max|q| (and {torque_tolerance:.1e} "
        "N m for T): the scheme's global O(dt) error", {"dq": dq, "du": du},
    )  # fmt: skip


def two_mass_scheme_20(runs) -> Comparison:
    """Sect. 4.3: with DAE (18) and scheme (20) the undamped solution "was exactly the same as" eq. (32)."""
    run = runs["two-mass"]
    dt = _step(run.result)
    result = run.problem.solve(formulation="coordinates", dt=dt, progress=False)
    closed = chain_flat(run.problem, result.t)
    dq = float(np.max(np.abs(result.q - closed.q)))
    dF = float(np.max(np.abs(result.u - closed.u)))
    tolerance = EULER_ERROR_CONSTANT * dt * float(np.max(np.abs(closed.u)))
    return Comparison(
        "two-mass, d = 0: DAE (18), scheme (20) against eq. (32)", "Sect. 4.3", "exactly the same",
        f"max |dq| = {dq:.2e} m, max |dF| = {dF:.2e} N", dF, tolerance, dq <= POSITION_TOLERANCE and dF <= tolerance,
        f"positions exact; F within {EULER_ERROR_CONSTANT:g} dt max|F|: backward Euler's O(dt) error at the kinks "
        "of F at t = 0 and tau", {"dq": dq, "dF": dF},
    )  # fmt: skip


def eq_32() -> Comparison:
    agrees = eq_32_agrees_with_derivation()
    return Comparison(
        "two-mass flat solution x1, x1', F", "eq. (32)", "printed formulas", "derived from Newton's laws (sympy)",
        None, None, agrees, "identical: the differences simplify to 0" if agrees else "the expressions differ",
    )  # fmt: skip


def paper_comparisons(runs) -> list[Comparison]:
    """Every number the paper states, with servocon's value (``runs``: :func:`~servocon.reproduce.cases.run_cases`)."""
    crane_u = paper.CRANE_FINAL_U
    rows = [*eq_29(), *arm_limit(), *arm_internal_dynamics(runs), arm_formulations(runs)]
    for key in ("crane", "crane-damped"):
        run = runs[key]
        rows += final_state(run, f"crane, {run.case.label}", paper.CRANE_FINAL_Q, paper.CRANE_FINAL_V, crane_u,
                            "Sect. 4.2", paper.CRANE_FINAL_U_PRINTED)  # fmt: skip
    rows.append(crane_damping_independence(runs))
    rows += final_state(runs["two-mass"], "two-mass, d = 0", paper.TWO_MASS_FINAL_Q, paper.TWO_MASS_FINAL_V,
                        paper.TWO_MASS_FINAL_U, "Sect. 4.3")  # fmt: skip
    rows += [two_mass_damped_not_at_rest(runs), two_mass_scheme_20(runs), eq_32(), *flatness_orders(runs)]
    return rows


@dataclass
class Classification:
    """Realization, flatness and index of one case: the paper's statement and servocon's analysis."""

    case: str
    paper: tuple[str, bool, str]
    servocon: tuple[str, bool, int, int | None, str]  # realization, flat, index, r, internal dynamics
    ok: bool


def classifications(runs) -> list[Classification]:
    rows = []
    for key, run in runs.items():
        realization, flat, index = paper.CLASSIFICATION[key]
        a = run.analysis
        index_ok = a.index == 3 if index == "3" else a.index > 3
        ok = a.realization == realization and a.flat == flat and index_ok
        rows.append(
            Classification(
                f"{run.case.model}, {run.case.label}",
                (realization, flat, index),
                (a.realization, a.flat, a.index, a.flatness_order, a.internal_dynamics),
                ok,
            )  # fmt: skip
        )
    return rows
