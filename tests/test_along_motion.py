"""The analysis follows Y = H M^-1 B along the whole prescribed motion (servocon.analysis.along).

The case: the 3-joint arm of examples/robots/elastic_arm3.urdf with j1, j2 driven, an elastic, damped passive
j3 and the tool position as output, moved so that its start rest is non-minimum phase, its end rest stable and
det Y changes sign between the samples of the rank test (at t ~ 1.545 s of 2 s, between 1.5 and 1.75 s).  The
reference is derived here from the Lagrangian with sympy (not servocon's model): the static equilibria along
y~(t) by scipy's fsolve, det Y by numpy, its root by brentq, and the zero dynamics at the rests from the
linearised equation of the passive joint on the kernel of H.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
import scipy.optimize
import sympy as sp

from servocon import RestToRest
from servocon.exceptions import ControlSingularityError
from servocon.models.urdf import from_urdf
from test_urdf import ROBOTS

MASS, LENGTH, GRAVITY = 1.0, 0.5, 9.81
STIFFNESS, DAMPING = 1.0, 0.2
CONFIGURATION = {"j1": 0.185, "j2": -0.245, "j3": 2.286}  # the nominal configuration: the start's branch
END = np.array([-0.102, -0.48])  # the tool's end point [m]
DURATION = 2.0


def _lagrangian_arm():
    """M(q), V(q), Phi(q) of three uniform links (centre at l/2, J_C = m l^2 / 12) turning about y, hanging
    along -z: a point at (0, 0, -r) of a link at absolute angle theta is at (-r sin theta, -r cos theta)."""
    q = sp.symbols("q1:4", real=True)
    angles = [q[0], q[0] + q[1], q[0] + q[1] + q[2]]
    joint_x, joint_z, T, V = 0, 0, 0, 0
    qd = sp.symbols("qd1:4", real=True)
    for theta in angles:
        cx, cz = joint_x - LENGTH / 2 * sp.sin(theta), joint_z - LENGTH / 2 * sp.cos(theta)
        vx = sum(sp.diff(cx, qi) * di for qi, di in zip(q, qd, strict=True))
        vz = sum(sp.diff(cz, qi) * di for qi, di in zip(q, qd, strict=True))
        omega = sum(sp.diff(theta, qi) * di for qi, di in zip(q, qd, strict=True))
        T += MASS * (vx**2 + vz**2) / 2 + MASS * LENGTH**2 / 12 * omega**2 / 2
        V += MASS * GRAVITY * cz
        joint_x, joint_z = joint_x - LENGTH * sp.sin(theta), joint_z - LENGTH * sp.cos(theta)
    V += STIFFNESS * q[2] ** 2 / 2
    M = sp.hessian(T, qd)
    Phi = sp.Matrix([joint_x, joint_z])
    functions = {
        "M": sp.lambdify([q], M),
        "H": sp.lambdify([q], Phi.jacobian(q)),
        "Phi": sp.lambdify([q], Phi),
        "dV": sp.lambdify([q], sp.Matrix([V]).jacobian(q)),
        "K": sp.lambdify([q], sp.hessian(V, q)),
    }
    return {name: (lambda x, f=f: np.array(f(x), dtype=float)) for name, f in functions.items()}


ARM = _lagrangian_arm()
B = np.eye(3)[:, :2]  # torques at j1 and j2


def _equilibrium(y, guess, unbalanced=0.0):
    """Phi(q) = y with the passive joint balanced (dV/dq3 = 0: no input acts there; ``unbalanced``: that torque
    left, for the homotopy from the nominal configuration)."""

    def equations(q):
        return np.concatenate([ARM["Phi"](q).ravel() - y, ARM["dV"](q).ravel()[2:] - unbalanced])

    q = scipy.optimize.fsolve(equations, guess, xtol=1e-12)
    assert np.max(np.abs(equations(q))) < 1e-12  # solved to rounding (lengths ~ 1 m, torques ~ 10 N m)
    return q


def _det_Y(q):
    return float(np.linalg.det(ARM["H"](q) @ np.linalg.solve(ARM["M"](q), B)))


def _zero_dynamics(q):
    """Roots of (e3' M n) s^2 + (e3' D n) s + (e3' K n) = 0, n spanning ker H: the passive joint's equation on
    the motions that hold the tool (B du has no e3 component)."""
    n = scipy.linalg.null_space(ARM["H"](q))[:, 0]
    return np.roots([(ARM["M"](q) @ n)[2], DAMPING * n[2], (ARM["K"](q) @ n)[2]])


@pytest.fixture(scope="module")
def arm():
    problem = from_urdf(
        ROBOTS / "elastic_arm3.urdf",
        passive=["j3"],
        springs={"j3": (STIFFNESS, 0.0)},
        dampers={"j3": DAMPING},
        outputs=["tool0.x", "tool0.z"],
        configuration=CONFIGURATION,
    )
    return problem.with_trajectory(RestToRest(problem.trajectory.start, END, DURATION))


@pytest.fixture(scope="module")
def reference(arm):
    """The time where det Y of the static equilibria along y~(t) changes sign, and the rests' equilibria."""
    # The test's kinematics is the file's: the tool at the nominal configuration is where the maneuver starts.
    np.testing.assert_allclose(ARM["Phi"](list(CONFIGURATION.values())).ravel(), arm.trajectory.start, atol=1e-12)
    t = np.linspace(0.0, DURATION, 201)  # steps of 10 ms: each equilibrium continues the previous one
    # The start rest on the branch of the nominal configuration: its passive torque released in 100 steps.
    q = np.array(list(CONFIGURATION.values()))
    torque = ARM["dV"](q).ravel()[2]
    for fraction in np.linspace(1.0, 0.0, 101)[1:]:
        q = _equilibrium(arm.trajectory(0.0), q, fraction * torque)
    path = [q]
    for time in t[1:]:
        path.append(_equilibrium(arm.trajectory(time), path[-1]))
    det = np.array([_det_Y(q) for q in path])
    change = np.flatnonzero(det[:-1] * det[1:] < 0)
    assert change.size == 1
    i = int(change[0])
    root = scipy.optimize.brentq(lambda x: _det_Y(_equilibrium(arm.trajectory(x), path[i])), t[i], t[i + 1], xtol=1e-13)
    return root, path[0], path[-1]


@pytest.fixture(scope="module")
def analysis(arm):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return arm.analyze()


def test_the_reference_case_is_non_minimum_phase_at_the_start_and_stable_at_the_end(reference):
    _, start, end = reference
    assert np.max(_zero_dynamics(start).real) > 1.0  # a real zero in the right half plane (~ +18 1/s)
    assert np.max(_zero_dynamics(end).real) < -1.0  # both in the left one (~ -2 and -17 1/s)
    # Between two of the rank test's 9 samples (every 0.25 s), at neither of them.
    assert 1.5 < reference[0] < 1.75


def test_the_analysis_reports_the_unstable_start_and_the_sign_change_of_det_Y(arm, analysis, reference):
    root = reference[0]

    def arm_output(t):
        return arm.trajectory(t)

    assert analysis.stability_at["start"] == "unstable" and analysis.stability_at["end"] == "stable"
    assert analysis.internal_dynamics == "unstable"  # the worst verdict where examined
    assert any("unstable at start" in w for w in analysis.warnings)
    assert [c.kind for c in analysis.crossings] == ["sign change"]
    crossing = analysis.crossings[0]
    # Both brentq roots of the same function of t, each evaluation an equilibrium solved to rounding.
    assert abs(crossing.time - root) < 1e-6
    # The configuration there: the test's own equilibrium, continued from the reference path, at that time.
    q = _equilibrium(arm_output(crossing.time), np.array(crossing.configuration) + 1e-3)
    np.testing.assert_allclose(crossing.configuration, q, atol=1e-7)  # fsolve to 1e-13 on a regular system
    assert f"t = {crossing.time:.6g} s" in str(analysis) and "changes sign" in analysis._repr_html_()


def test_the_solve_refuses_the_crossing_up_front_naming_its_time(arm, reference):
    root = reference[0]
    with pytest.raises(ControlSingularityError, match="crosses a control singularity") as error:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            arm.solve(formulation="projection")
    named = float(re.search(r"changes sign at t = ([0-9.eE+-]+) s", str(error.value)).group(1))
    assert abs(named - root) < 1e-6  # the message prints 9 significant digits


def test_a_constant_Y_has_no_dips_to_refine():
    """The cart-pendulum's Y is constant along its static path: no crossing, and nothing refined."""
    import servocon

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        analysis = servocon.load("cart-pendulum").analyze()
    assert analysis.crossings == [] and set(analysis.stability_at) == {"start", "end"}


def _structure(problem):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        analysis = problem.analyze()
    return analysis.p, analysis.internal_dynamics_dim, analysis.flat


@pytest.mark.parametrize(
    "model, name, prepared, value",
    [("cart-pendulum", "a", 0.5, 0.6), ("cart-pendulum", "a", 0.5, 0.9), ("cart-pendulum", "a", 0.9, 0.5),
     ("crane2d", "mL", 100.0, 1000.0), ("arm", "kappa", 0.3, 0.45)],
)  # fmt: skip
def test_the_quick_check_of_other_values_gives_the_full_examinations_verdicts(model, name, prepared, value):
    """A second way to the same verdicts: one batched Newton from the prepared values' samples (recheck) against
    the continuation from the nominal configuration (examine), across the cart-pendulum's and the arm's change
    of stability (marginal <-> unstable) and a tenfold load on the crane."""
    import servocon
    from servocon.analysis.along import examine, quick_route_key

    base = servocon.load(model, **{name: prepared})
    structure = _structure(base)
    other = base.with_parameters(**{name: value})
    quick = quick_route_key(other, *structure, examine(base, *structure))
    assert quick is not None  # decided without the continuation: nothing along the motion to bracket
    assert quick == examine(other, *structure).route_key


def test_the_quick_check_leaves_a_sign_change_between_samples_to_the_examination(arm, analysis):
    from servocon.analysis.along import examine, quick_route_key

    structure = (analysis.p, analysis.internal_dynamics_dim, analysis.flat)
    # Its own samples (followed exactly): det Y changes sign between two of them, so only brentq can say where.
    assert quick_route_key(arm, *structure, examine(arm, *structure)) is None


def test_the_batched_check_of_many_runs_gives_each_runs_examination_verdicts():
    """run_many's check (decide_route_keys: one batched Newton and one mapped Y for a chunk of runs) against the
    continuation from the nominal configuration of each run alone (examine), on cart-pendulums on both sides of
    the change of stability (marginal <-> unstable), one chunk of runs."""
    import servocon
    from servocon.analysis.along import decide_route_keys, examine, quick_route_key

    base = servocon.load("cart-pendulum", a=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        analysis = base.analyze()
    structure = (analysis.p, analysis.internal_dynamics_dim, analysis.flat)
    reference = examine(base, *structure)
    values = [0.3, 0.45, 0.5, 0.6, 0.9, 1.2, 5.0]
    runs = [base.with_parameters(a=value) for value in values]
    decide_route_keys(runs, analysis, reference)
    key = ("route key", *structure)
    decided = {value: run.data_cache.get(key, lambda: None) for value, run in zip(values, runs, strict=True)}
    for value in values:
        alone = quick_route_key(base.with_parameters(a=value), *structure, reference)
        assert decided[value] == alone  # exactly the single run's quick check, None where that is undecided
        if alone is not None:
            assert alone == examine(base.with_parameters(a=value), *structure).route_key
    verdicts = {key[0] for key in decided.values() if key is not None}
    assert len(verdicts) >= 2  # both sides of the change of stability are in the batch


def test_the_batched_check_leaves_a_sign_change_between_samples_to_the_runs_own_check(arm, analysis):
    """As the quick check of one run: where det Y changes sign between two samples, the batch decides nothing,
    and the run's own check (route_key) examines it and finds the crossing."""
    from servocon.analysis.along import decide_route_keys, examine, route_key

    structure = (analysis.p, analysis.internal_dynamics_dim, analysis.flat)
    run = arm.with_trajectory(arm.trajectory)  # the same data, nothing decided yet
    decide_route_keys([run, run], analysis, examine(arm, *structure))
    assert ("route key", *structure) not in run.data_cache
    assert route_key(run, analysis, examine(arm, *structure))[1] is True  # the crossing, found by examine
