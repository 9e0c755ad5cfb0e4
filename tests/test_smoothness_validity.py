"""Trajectory smoothness chosen for the method; physical validity conditions declared by models."""

import re
import warnings

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

import servocon
from servocon import RestToRest, ServoConstraintProblem
from servocon.exceptions import ModelError, PhysicalValidityError, PhysicalValidityWarning, ServoconWarning
from servocon.model.conditions import Condition, check_conditions, condition_values
from servocon.results.postprocess import motion_terms as _batched

# The three-mass chain with the middle mass as output: m3 hangs on it through c2, d2 (internal dynamics, 2
# states), m1 follows algebraically.  d2 > 0 so that the internal dynamics is driven by y~ and y~'.
DAMPING = {"d2": 0.8}
START, END, TAU, T_END = 1.5, 4.0, 6.0, 8.0


def middle_mass_problem(smoothness="auto") -> ServoConstraintProblem:
    base = servocon.load("three-mass", **DAMPING)
    model = base.model
    return ServoConstraintProblem(
        model,
        [model.coordinates[1]],
        RestToRest([START], [END], TAU, smoothness=smoothness),
        parameters=base.parameters,
        default_t_end=T_END,
    )


def middle_mass_inverse(problem, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x1, x3 and F of the middle-mass problem, derived here from the chain's equations (d1 = 0), with
    s1 = x2 - x1 - l0 and s2 = x3 - x2 - l0:

        m1 x1'' = F + c1 s1,   m2 x2'' = -c1 s1 + c2 s2 + d2 s2',   m3 x3'' = -c2 s2 - d2 s2'.

    The last is a linear ODE in x3 driven by x2 = y~ (integrated by DOP853 at rtol 1e-12); the second gives s1,
    hence x1 = x2 - l0 - s1, and twice differentiated x1''; the first gives F.
    """
    p = problem.parameters
    m1, m2, m3, c1, c2, d2, l0 = (p[k] for k in ("m1", "m2", "m3", "c1", "c2", "d2", "l0"))
    assert p["d1"] == 0.0
    trajectory = problem.trajectory.with_smoothness(problem.trajectory.smoothness)

    def y(tt, order):
        return trajectory.derivatives(np.atleast_1d(tt), order)[:, :, 0]

    def rhs(tt, state):
        x3, v3 = state
        x2, v2 = y(tt, 1)[:, 0]
        return [v3, (-c2 * (x3 - x2 - l0) - d2 * (v3 - v2)) / m3]

    ode = solve_ivp(rhs, (t[0], t[-1]), [START + l0, 0.0], method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True)
    x3, v3 = ode.sol(t)
    Y = y(t, 4)
    s2, s2d = x3 - Y[0] - l0, v3 - Y[1]
    a3 = (-c2 * s2 - d2 * s2d) / m3
    s2dd = a3 - Y[2]
    j3 = (-c2 * s2d - d2 * s2dd) / m3  # x3'''
    s2ddd = j3 - Y[3]
    s1 = (c2 * s2 + d2 * s2d - m2 * Y[2]) / c1
    s1dd = (c2 * s2dd + d2 * s2ddd - m2 * Y[4]) / c1
    x1 = Y[0] - l0 - s1
    F = m1 * (Y[2] - s1dd) - c1 * s1
    return np.column_stack([x1, Y[0], x3]), F


def _max_errors(problem, results):
    """Largest |F - F_ref| and |q - q_ref| of each result, the reference on the result's own trajectory."""
    errors = []
    for r in results:
        solved = problem.with_trajectory(problem.trajectory.with_smoothness(r.provenance["smoothness"]["value"]))
        X, F = middle_mass_inverse(solved, r.t)
        errors.append(max(np.max(np.abs(r.u[:, 0] - F)), np.max(np.abs(r.q - X))))
    return np.array(errors)


def test_default_smoothness_keeps_bdf4_at_order_4_on_the_middle_mass_chain():
    """Index 5, not flat: BDF4 with the default trajectory ("auto") converges at order 4 against the inverse
    computed in this test; with eq. (26) (smoothness 4) it is first order, and says so."""
    problem = middle_mass_problem()
    analysis = problem.analyze()
    assert (analysis.index, analysis.flat, analysis.internal_dynamics_dim) == (5, False, 2)
    dts = np.array([0.04, 0.02, 0.01])
    results = [problem.solve(method="bdf4", dt=dt) for dt in dts]
    assert results[0].provenance["formulation"] == "reduced"
    record = results[0].provenance["smoothness"]
    assert record["value"] == 8 and record["chosen"] == "auto" and "internal dynamics" in record["reason"]
    errors = _max_errors(problem, results)
    order = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    # Measured 4.00 (errors 1.9e-4, 1.2e-5, 7.4e-7); the reference is exact to ~1e-11 (DOP853 at rtol 1e-12).
    assert order >= 3.8, (order, errors)
    # Eq. (26): the kinks of the inputs at the ends of the maneuver make BDF4 first order (measured 0.98, 0.022
    # and 0.011 at dt = 20 and 10 ms), and the solve warns naming the order and the smoothness that keeps it.
    rough = middle_mass_problem(smoothness=4)
    with pytest.warns(ServoconWarning, match=r"smoothness 4.*BDF4 \(order 4\) is not guaranteed.*Smoothness 8 keeps"):
        coarse = [rough.solve(method="bdf4", dt=dt) for dt in dts[1:]]
    rough_errors = _max_errors(rough, coarse)
    assert coarse[0].provenance["smoothness"] == {
        "value": 4,
        "chosen": "fixed by the trajectory",
        "needed for the nominal order": 8,
        "guaranteed order": 0,
    }
    assert np.log2(rough_errors[0] / rough_errors[1]) < 1.5  # first order, not fourth
    assert rough_errors[1] > 1e3 * errors[2]


def test_analyze_and_solve_leave_the_trajectory_alone():
    problem = middle_mass_problem()
    trajectory = problem.trajectory
    problem.analyze()
    assert problem.trajectory is trajectory and trajectory.smoothness == 4 and trajectory.auto_smoothness
    r = problem.solve(method="euler", dt=0.05, t_end=1.0)
    assert problem.trajectory is trajectory and trajectory.smoothness == 4
    # Backward Euler with internal dynamics needs y~ in C^index (index 5); the solve's view is kept for the
    # next solve and shares the compiled functions.
    assert r.provenance["smoothness"]["value"] == 5
    view = problem._with_smoothness(5)
    assert view is problem._with_smoothness(5) and view.compiled is problem.compiled
    assert view.trajectory.smoothness == 5 and view.analysis() is problem.analysis()
    # A new view builds nothing: it shares the compiled functions and plans (counted: no CompiledProblem is
    # built, where a new one would derive and compile the model again).
    from servocon.problem import compiled as compiled_module

    def no_build(*args, **kwargs):
        raise AssertionError("a view of another smoothness compiled the model again")

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(compiled_module.CompiledProblem, "build", no_build)
        other = problem.with_trajectory(trajectory.with_smoothness(6))._replace()
        assert other.compiled is problem.compiled and other._plans is problem._plans


@pytest.mark.parametrize(
    "name, method, formulation, expected",
    [
        ("three-mass-user", None, "auto", 6),  # flat (r = 6): pointwise, y~ in C^r
        ("two-mass-user", "bdf3", "projection", 6),  # flat, index 5: index + k - 2
        ("two-mass-user", "euler", "projection", 4),  # continuity, eq. (26) itself
        ("two-mass-user", "radau", "projection", 8),  # Radau IIA order 5: index + 5 - 2
        ("arm-user", "bdf4", "projection", 4),  # orthogonal, index 3: k
        ("arm-user", "bdf2", "ode", 2),
    ],
)
def test_provenance_records_the_chosen_smoothness(name, method, formulation, expected):
    base = servocon.load(name.removesuffix("-user"))
    problem = base.with_trajectory(base.trajectory.with_smoothness("auto"))
    r = problem.solve(formulation=formulation, method=method, dt=0.05, t_end=1.0)
    assert r.provenance["smoothness"]["value"] == expected and r.provenance["smoothness"]["chosen"] == "auto"


@pytest.mark.parametrize("name", ["arm", "crane2d", "two-mass"])
def test_the_papers_default_runs_are_unchanged(name):
    """Eq. (26), smoothness 4, scheme (19): no order to lose, nothing to warn, the trajectory's own smoothness."""
    problem = servocon.load(name)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = problem.solve(t_end=0.5)
    assert r.provenance["smoothness"]["value"] == 4 and r.provenance["smoothness"]["guaranteed order"] == 1
    assert problem.trajectory.smoothness == 4 and not problem.trajectory.auto_smoothness


# -- physical validity -------------------------------------------------------------------------------------------


def crane_with(start, end, duration, t_end):
    return servocon.load("crane2d").with_trajectory(RestToRest(start, end, duration, smoothness=4), default_t_end=t_end)


def winch_tension(problem, r) -> np.ndarray:
    """The rope tension from the winch's equation of motion, independent of the load's:
    JW/rW^2 l'' = T - Mw/rW - dl l'  (Mw hoists), so  T = Mw/rW + JW/rW^2 l'' + dl l'."""
    p = problem.parameters
    A = _batched(problem, r.q, r.v, r.u)[3]
    return r.u[:, 1] / p["rW"] + p["JW"] / p["rW"] ** 2 * A[:, 1] + p["dl"] * r.v[:, 1]


def test_crane_tension_is_the_winch_tension_and_mL_g_at_rest():
    crane = servocon.load("crane2d", dl=50.0)  # a damped winch, so that the dl term is checked too
    names = [c.name for c in crane.model.conditions]
    assert names == ["load depth below the trolley", "rope length", "cable tension"]
    static = condition_values(crane, np.array([[0.3, 4.0, 0.0]]), np.zeros((1, 3)), np.zeros((1, 2)), np.zeros((1, 3)))
    # At rest, hanging straight: T = mL g = 981 N (exact up to rounding).
    assert static[0, 2] == pytest.approx(100.0 * 9.81, rel=1e-14)
    r = crane.solve()
    tension = condition_values(crane, r.q, r.v, r.u, _batched(crane, r.q, r.v, r.u)[3])[:, 2]
    reference = winch_tension(crane, r)
    # Two equations of the same motion; they agree to the rounding of the index-3 inputs (~1e-9 relative).
    assert np.max(np.abs(tension - reference)) < 1e-7 * np.max(np.abs(reference))


def test_the_papers_maneuver_keeps_the_rope_taut():
    crane = servocon.load("crane2d")
    with warnings.catch_warnings():
        warnings.simplefilter("error", PhysicalValidityWarning)
        r = crane.solve()
    minimum = r.provenance["conditions"]["cable tension"]["minimum"]
    # Measured 877 N at t = 2.345 s (hoisting decelerates the load); the winch equation gives the same.
    assert minimum > 0 and np.min(winch_tension(crane, r)) == pytest.approx(minimum, rel=1e-6)
    assert r.provenance["conditions"]["rope length"]["minimum"] == pytest.approx(1.5, rel=1e-9)


def test_lowering_faster_than_gravity_reports_negative_tension():
    """z from 1.5 m to 4 m in 0.5 s: the load must accelerate downward at up to ~70 m/s^2 > g, which the rope
    would have to push: PhysicalValidityWarning with the first time and the value."""
    crane = crane_with([0.0, 1.5], [0.0, 4.0], 0.5, 1.0)
    # A purely vertical maneuver keeps the rope vertical (theta = 0), which is a regular point of the derivative
    # array: there T sin(theta) = -mL x'' and T cos(theta) = mL (g - z''), whose Jacobian in (theta, T) has
    # determinant -T, vanishes only where z'' = g (t = 0.042 s), and the test point t = 0.2 s has z'' = 69.7 m/s^2.
    # The verdict is therefore certain and is the crane's structure for any maneuver (mixed, index 5, flat, r = 4).
    analysis = crane.analysis()
    assert analysis.certain, analysis.uncertainty
    assert (analysis.p, analysis.index, analysis.flat, analysis.flatness_order) == (1, 5, True, 4)
    with pytest.warns(PhysicalValidityWarning, match=r"'cable tension > 0' first at t = 0\.0\d+ s \(cable tension = -"):
        r = crane.solve()
    tension = winch_tension(crane, r)
    first = np.flatnonzero(tension <= 0)[0]
    # The time and the minimum agree with the winch equation's tension (computed independently above).
    assert 0.0 < r.t[first] < 0.25 and r.provenance["conditions"]["cable tension"]["minimum"] == pytest.approx(
        np.min(tension), rel=1e-6
    )
    # Free fall needs T = 0 exactly when z'' = g: the violation starts where y~'' (downward) first exceeds g.
    zdd = crane.trajectory.derivatives(r.t, 2)[2, :, 1]
    assert abs(r.t[first] - r.t[np.flatnonzero(zdd > 9.81)[0]]) <= 1.5e-3  # within a step or so (dt = 1 ms)


def test_hoisting_the_load_through_the_trolley_is_refused_before_solving():
    crane = crane_with([0.0, 1.5], [0.0, -1.5], 3.0, 4.0)
    with pytest.raises(
        PhysicalValidityError,
        match=r"prescribed motion .* 'load depth below the trolley > 0' first "
        r"at t = 1\.5 s",
    ):
        crane.solve()


def test_a_negative_rope_length_after_the_solve_is_an_error_with_its_time():
    crane = servocon.load("crane2d")
    t = np.linspace(0.0, 1.0, 11)
    # The rope shrinks through zero and the angle flips to pi there: the load stays below the trolley (z > 0),
    # so only the rope length tells.
    Q = np.column_stack([np.zeros(11), 1.0 - 1.5 * t, np.where(t < 0.65, 0.0, np.pi)])
    zeros = np.zeros((11, 3))
    with pytest.raises(PhysicalValidityError, match=r"'rope length > 0' first at t = 0\.7 s \(rope length = -0\.05 m"):
        check_conditions(crane, t, Q, zeros, np.zeros((11, 2)), zeros)


def test_conditions_are_checked_when_declared():
    model = servocon.load("two-mass").model
    x1, x2 = model.coordinates
    with pytest.raises(ModelError, match="severity must be 'error' or 'warning'"):
        Condition("gap", x2 - x1, "fatal")
    with pytest.raises(ModelError, match="must be a sympy expression"):
        Condition("gap", "x2 - x1")
    with pytest.raises(ModelError, match="uses w, which are not coordinates"):
        model.with_conditions(Condition("gap", x2 - sp.Symbol("w", real=True)))
    # A user model's conditions: the spring may stretch by 5 cm at most, and (with an acceleration) x2 may
    # accelerate at most 0.45 m/s^2.  Both hold from y~ alone here: m2 x2'' = c (x1 - x2 + l0) - ... so the
    # stretch is x2 - x1 - l0 = -m2 x2'' / c (undamped).
    l0, x2_ddot = sp.Symbol("l0", real=True), sp.Symbol("x2_ddot", real=True)
    strained = model.with_conditions(
        Condition("spring reserve", 0.05 + (x2 - x1 - l0), "warning", "m", "the spring is overstretched"),
        Condition("acceleration reserve", 0.45 - x2_ddot, "warning", "m/s^2"),
    )
    problem = ServoConstraintProblem(strained, [x2], RestToRest([0.5], [3.0], 6.0, smoothness=4))
    with pytest.warns(PhysicalValidityWarning) as record:
        r = problem.solve(formulation="projection")
    messages = [str(w.message) for w in record if issubclass(w.category, PhysicalValidityWarning)]
    assert len(messages) == 2
    ydd = problem.trajectory.derivatives(r.t, 2)[2, :, 0]
    first_stretch = r.t[np.flatnonzero(0.05 - 2.0 * ydd / 10.0 <= 0)[0]]  # m2 = 2, c = 10
    first_acceleration = r.t[np.flatnonzero(0.45 - ydd <= 0)[0]]
    for message, name, expected in zip(
        messages, ["spring reserve", "acceleration reserve"], [first_stretch, first_acceleration], strict=True
    ):
        reported = float(re.search(rf"'{name} > 0' first at t = ([0-9.]+) s", message).group(1))
        # Within two steps (dt = 1 ms): the solved x1 carries the O(dt) error of scheme (19).
        assert abs(reported - expected) <= 2e-3


# -- the study behind servocon.routes.smoothness (slow: run in benchmarks) ---------------------------------------------


def _study_problem(name):
    if name == "three-mass-x2":
        base = servocon.load("three-mass")
        model = base.model
        return ServoConstraintProblem(model, [model.coordinates[1]], RestToRest([1.5], [4.0], 6.0), default_t_end=8.0)
    if name == "chain3-damped":
        return servocon.load("chain", n=3, d=1.0)
    if name == "chain4-damped":
        return servocon.load("chain", n=4, d=1.0)
    return servocon.load(name)


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, formulation",
    [
        ("arm", "projection"),
        ("two-mass", "projection"),
        ("crane2d", "projection"),
        ("three-mass-x2", "reduced"),
        ("chain3-damped", "reduced"),
        ("chain4-damped", "reduced"),
    ],
)
@pytest.mark.parametrize("k", [2, 4])
def test_the_smoothness_rule_keeps_the_order(name, formulation, k):
    """Self-convergence of u and q (dt = 40 ... 5 ms) at the smoothness the rule picks: order k (within 0.35,
    the pre-asymptotic spread measured: 3.7-4.3 for BDF4)."""
    from servocon.routes.smoothness import required_smoothness

    base = _study_problem(name)
    analysis = base.analyze()
    s, _ = required_smoothness(analysis, formulation, f"bdf{k}", False)
    trajectory = base.trajectory
    problem = base.with_trajectory(trajectory.with_smoothness(s), default_t_end=trajectory.t_end + 1.0)
    dts = [0.04, 0.02, 0.01, 0.005]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # high-index warnings: the orders are what is measured here
        runs = [problem.solve(formulation=formulation, method=f"bdf{k}", dt=dt) for dt in dts]
    for part in ("u", "q"):
        pairs = zip(runs[:-1], runs[1:], strict=True)
        differences = [np.max(np.abs(getattr(a, part) - getattr(b, part)[::2])) for a, b in pairs]
        if max(differences) < 1e-9:
            continue  # exact to rounding (two-mass and crane positions: 1e-13 ... 3e-11): no order to measure
        slope = np.polyfit(np.log(dts[:-1]), np.log(differences), 1)[0]
        assert slope >= k - 0.35, (part, slope, differences)


def test_higher_order_methods_on_the_papers_trajectory_warn():
    """Eq. (26) on the crane (flat, index 5) with BDF3: guaranteed first order only (measured 1.0 in the study:
    the README's 'largest error O(dt) for every method'); smoothness 6 keeps order 3 (measured 3.0)."""
    crane = servocon.load("crane2d")
    with pytest.warns(
        ServoconWarning, match=r"BDF3 \(order 3\) is guaranteed order 1 only.*Smoothness 6 keeps order 3"
    ):
        r = crane.solve(method="bdf3", t_end=0.2)
    assert r.provenance["smoothness"]["guaranteed order"] == 1
