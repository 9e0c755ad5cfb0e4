"""The independent check of every Result (servocon.verification.checks): wrong results are flagged, correct ones pass,
and the check depends on the returned motion, not on the scheme."""

import dataclasses
import warnings

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, Phase, assume, example, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import servocon
from servocon import MechanicalModel, RestToRest, ServoConstraintProblem
from servocon.cli.app import EXIT_VERIFICATION_FAILED, app
from servocon.exceptions import ConvergenceError, OptionError, RealizationError, ServoconWarning, VerificationWarning
from servocon.model.mechanical import make_symbols
from servocon.verification.checks import verify
from servocon.verification.tolerances import order_constant, trajectory_rate


def _solve_flagged(problem, **options):
    """Solve, asserting that the check fails with a VerificationWarning; returns the Result."""
    with pytest.warns(VerificationWarning, match="failed its independent check"):
        result = problem.solve(**options)
    assert result.verification is not None and result.verification.ok is False
    assert result.verification.advice.startswith("Do not use these inputs")
    return result


@pytest.fixture(scope="module")
def chain4():
    return servocon.load("chain", n=4)


def test_chain_projection_euler_is_flagged_and_warned_as_high_index(chain4):
    """Index 9: backward Euler on DAE (15) returns F wrong by ~354 N with residuals <= 6e-4."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = chain4.solve(formulation="projection", method="euler")
    categories = [w.category for w in caught]
    assert VerificationWarning in categories
    high_index = [str(w.message) for w in caught if w.category is ServoconWarning]
    assert high_index and "backward Euler included" in high_index[0] and "'flat'" in high_index[0]
    check = result.verification
    assert not check.ok
    # The exact (flat) inputs are independent evidence that this result is wrong.
    exact = chain4.solve(formulation="flat")
    assert np.max(np.abs(result.u - exact.u)) > 100 * np.max(np.abs(exact.u))
    # The scheme's own residuals are small; the check's defect is of order one (measured 0.86).
    assert max(result.max_residuals().values()) < 1e-3 and check.equation_defect > 0.3
    assert "verification FAILED" in repr(result)


def test_chain_projection_euler_small_step_is_flagged(chain4):
    # dt = 1e-4 amplifies the rounding further (|F| reaches 1e9 N over the full run); 1 s of it suffices.
    _solve_flagged(chain4, formulation="projection", method="euler", dt=1e-4, t_end=1.0)


def test_chain_index3_bdf5_is_flagged(chain4):
    result = _solve_flagged(chain4, formulation="index3", method="bdf5", t_end=3.0)
    assert result.verification.equation_defect > 0.3  # measured 0.99


def test_maneuver_shorter_than_a_few_steps_is_flagged():
    problem = servocon.load("two-mass").with_trajectory(RestToRest([0.5], [3.0], duration=1e-6))
    result = _solve_flagged(problem, dt=1e-7)
    assert result.verification.tracking_error > 1.0  # the position residual reaches 8.7e7


def test_a_run_of_a_few_steps_from_rest_is_not_verified_and_not_called_wrong():
    """The crane to t = 3 ms (3 steps of backward Euler): from rest, y~ grows like t^k, so on that window the ratio
    of its derivatives is ~k / 3 ms = 1.3e3 1/s, not a rate of the motion (5.2 1/s over the maneuver).  Backward
    Euler's velocity there is first-order wrong relative to the window's own tiny size (|q' - v| 0.42 of it) and,
    as the scheme's error relative to the motion, tiny.  The check says it cannot tell, not "do not use these
    inputs": the same steps are the start of the full run, which verifies."""
    crane = servocon.load("crane2d")
    short, full = crane.solve(t_end=0.003), crane.solve()
    # Causal fixed steps: the short run is the full run's first steps, exactly (self-consistency).
    assert np.array_equal(short.u, full.u[: short.t.size]) and np.array_equal(short.q, full.q[: short.t.size])
    assert full.verification.ok, full.verification
    check = short.verification
    assert not check.ok
    assert any("cannot tell the scheme's error from a wrong answer" in reason for reason in check.reasons)
    assert check.advice.startswith("These inputs are not shown wrong") and "Do not use" not in check.advice
    # A wrong input on the same short window is still not called fine: it is caught as a miss of the outputs.
    wrong = dataclasses.replace(short, u=short.u * 1.5)
    assert not verify(crane, wrong).ok


def test_a_long_run_is_simulated_where_the_simulation_can_judge_and_checked_everywhere():
    """The crane held for 400 s after its 3 s maneuver (40,000 steps of 10 ms).  Open loop, the trolley and the
    load's swing integrate any state error for ever (the simulation's miss grew to 0.7 of the output range, over
    its 0.2 cap, and failed the run); a simulation bound that grows like 1 + omega T judges the inputs only over a
    span where it stays below the cap.  The run is simulated in spans of the maneuver and its rest, each from the
    result's state at its start: a wrong input late in the hold is still caught."""
    crane = servocon.load("crane2d")
    run = crane.solve(dt=1e-2, t_end=400.0)
    check = run.verification
    assert check.ok, check
    assert any("forward simulation runs in spans of up to 4.5 s" in reason for reason in check.reasons)
    late = run.t > 300.0
    u = run.u.copy()
    # Half the peak trolley force, long after the maneuver: caught by the simulation of its span (0.38 of the
    # output range in a run that ends with its rest; the equation defect, 0.09, stays under its capped 0.1).
    u[late, 0] += 0.5 * np.max(np.abs(run.u[:, 0]))
    assert not verify(crane, dataclasses.replace(run, u=u)).ok


def _cart_with_hanging_bob():
    """Cart (mass mc, force F) with a pendulum of length L and bob mass mb; output: the bob's abscissa."""
    (x, phi), (vx, vphi) = make_symbols(["x", "phi"])
    mc, mb, L, g, F = sp.symbols("mc mb L g F", real=True)
    kinetic = mc * vx**2 / 2 + mb * ((vx + L * sp.cos(phi) * vphi) ** 2 + (L * sp.sin(phi) * vphi) ** 2) / 2
    model = MechanicalModel.from_lagrangian(
        [x, phi],
        [vx, vphi],
        [F],
        kinetic_energy=kinetic,
        potential_energy=-mb * g * L * sp.cos(phi),
        input_forces=[F, 0],
        parameters={"mc": 2.0, "mb": 1.0, "L": 1.0, "g": 9.81},
    )
    return ServoConstraintProblem(model, [x + L * sp.sin(phi)], RestToRest([0.0], [1.0], duration=3.0), name="bob")


def test_cart_pendulum_bob_output_is_refused_or_flagged():
    """Y = H M^-1 B = mb L^2 sin^2(phi) / det M vanishes at rest: Radau returns an input spike (measured 626 N)
    that drives the plant off the prescribed motion (measured 0.84 of the output range)."""
    problem = _cart_with_hanging_bob()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = problem.solve(formulation="projection", method="radau")
    except (RealizationError, ConvergenceError):
        return  # refused: as good as flagged
    assert any(w.category is VerificationWarning for w in caught)
    check = result.verification
    assert not check.ok
    assert check.simulation_error is None or check.simulation_error > check.tolerance["simulation"]


PAPER_RUNS = [("arm", {}), ("arm", {"d": 0.2}), ("crane2d", {}), ("crane2d", {"ds": 50, "dl": 50})]
PAPER_RUNS += [("two-mass", {}), ("two-mass", {"d": 10})]


@pytest.mark.parametrize("name, parameters", PAPER_RUNS)
def test_paper_backward_euler_runs_pass(name, parameters):
    problem = servocon.load(name, **parameters)
    with warnings.catch_warnings():
        warnings.simplefilter("error", VerificationWarning)
        result = problem.solve()  # DAE (15), backward Euler, dt = 1 ms
    check = result.verification
    assert check.ok, check.reasons
    # Measured defects 3.5e-4 .. 1.6e-3 against bounds 2.6e-2 .. 5.2e-2: the check is not vacuous.
    assert check.equation_defect > 1e-5 and check.tolerance["equation"] < 0.1
    assert check.simulation_error is not None  # stable, marginal or no internal dynamics: simulated
    assert check.seconds > 0 and "verification ok" in repr(result)


@pytest.mark.parametrize(
    "name, parameters, options",
    [
        ("two-mass", {}, {"formulation": "flat"}),
        ("crane2d", {}, {"formulation": "flat"}),
        ("two-mass", {"d": 10}, {"formulation": "reduced", "method": "bdf2"}),
        ("arm", {}, {"formulation": "ode", "method": "cvodes"}),
        ("chain", {"n": 3, "d": 0.1}, {"formulation": "reduced", "method": "bdf2", "t_end": 4.0}),
    ],
)
def test_other_routes_pass(name, parameters, options):
    result = servocon.load(name, **parameters).solve(**options)
    assert result.verification.ok, result.verification.reasons
    if options["formulation"] == "flat":
        # Pointwise routes are exact up to rounding: measured 5e-12 .. 2e-10.
        assert result.verification.equation_defect < 1e-8


@pytest.fixture(scope="module")
def two_mass_exact():
    problem = servocon.load("two-mass")
    return problem, problem.solve(formulation="flat")


def test_a_small_bump_in_the_inputs_is_caught(two_mass_exact):
    """+1 % of max |u| over 50 ms in the middle of the maneuver: the scheme's residuals do not see it (they
    are computed from q and v), the check does."""
    problem, result = two_mass_exact
    assert result.verification.ok
    u = result.u.copy()
    window = (result.t > 2.0) & (result.t < 2.05)
    u[window] += 0.01 * np.max(np.abs(u))
    corrupted = dataclasses.replace(result, u=u, verification=None)
    check = verify(problem, corrupted)
    assert not check.ok
    # The defect is the bump over the force scale of its row (the row's terms sum to several |u|).
    assert 1e-3 < check.equation_defect < 1e-2


def test_a_perturbation_of_q_below_the_tolerance_passes(two_mass_exact):
    problem, result = two_mass_exact
    tolerance = result.verification.tolerance["equation"]
    duration = result.t[-1] - result.t[0]
    velocity_scale = np.max(np.abs(result.v), axis=0)
    for fraction, expected in ((0.1, True), (10.0, False)):
        # delta q_j = eps_j sin^2(pi t / T): |delta q_j'| <= eps_j pi / T, i.e. `fraction` of the tolerance in
        # q' - v relative to max |v_j|; the outputs move by eps_j too (far below the tracking tolerance).
        amplitude = fraction * tolerance * velocity_scale * duration / np.pi
        bump = np.sin(np.pi * (result.t - result.t[0]) / duration)[:, None] ** 2 * amplitude
        check = verify(problem, dataclasses.replace(result, q=result.q + bump, verification=None))
        assert check.ok is expected, (fraction, check.reasons)


def test_verify_false_skips_the_check():
    result = servocon.load("two-mass").solve(formulation="flat", verify=False)
    assert result.verification is None and "verification" not in repr(result)


def test_cli_strict_exits_11_on_a_failed_check():
    runner = CliRunner()
    args = ["solve", "chain", "--set", "n=4", "--formulation", "projection", "--method", "euler", "--t-end", "2"]
    result = runner.invoke(app, [*args, "--no-progress", "--strict"])
    assert result.exit_code == EXIT_VERIFICATION_FAILED, result.output
    assert "verification FAILED" in result.output
    relaxed = runner.invoke(app, [*args, "--no-progress"])
    assert relaxed.exit_code == 0 and "verification FAILED" in relaxed.output


# -- property test: random well-posed linear systems -------------------------------------------------------------

SHAPES = [(2, 1), (3, 1), (3, 2), (4, 1), (4, 2)]
# Projection and coordinates are compared only while DAE (15)/(18) stays below the index at which rounding
# dominates (solve.HIGH_INDEX = 5, i.e. DAE (11) of index <= 6).
LOW_INDEX = 6
# Each example is a whole solve and its verification (~0.8 s).  Derandomized, so that CI runs the same examples
# every time: in the suite, SHAPE_EXAMPLES of each shape, one test per shape (so that the workers share them);
# 500 of all shapes together as a slow study (`pytest -m slow`).  This keeps the suite well under its 10
# minutes on 2 cores.
PROPERTY_EXAMPLES = 500
SHAPE_EXAMPLES = 12


def _integer_matrix(draw, shape, low=-2, high=2):
    return np.array(draw(st.lists(st.integers(low, high), min_size=shape[0] * shape[1], max_size=shape[0] * shape[1])))


@st.composite
def linear_systems(draw, shapes=tuple(SHAPES)):
    """M = A A^T + I, K = S S^T + I (SPD), D = R R^T (PSD, zero in about half the cases), B and C of full
    rank, y = C q, with (f, m) drawn from ``shapes``; integer entries keep the symbolic rank test of the
    analysis fast."""
    f, m = draw(st.sampled_from(shapes))
    A, S = (_integer_matrix(draw, (f * f, 1)).reshape(f, f) for _ in range(2))
    R = _integer_matrix(draw, (f * f, 1), -1, 1).reshape(f, f) * draw(st.integers(0, 1))
    B = _integer_matrix(draw, (f * m, 1)).reshape(f, m)
    C = _integer_matrix(draw, (m * f, 1)).reshape(m, f)
    assume(np.linalg.matrix_rank(B) == m and np.linalg.matrix_rank(C) == m)
    M, K, D = A @ A.T + np.eye(f, dtype=int), S @ S.T + np.eye(f, dtype=int), R @ R.T
    return M, K, D, B, C


def _problem(M, K, D, B, C):
    f, m = B.shape
    names = [f"x{i + 1}" for i in range(f)]
    q, v = (sp.Matrix(s) for s in make_symbols(names))
    model = MechanicalModel.from_matrices(
        names,
        [f"u{j + 1}" for j in range(m)],
        sp.Matrix(M),
        sp.zeros(f, 1),
        -sp.Matrix(K) * q - sp.Matrix(D) * v,
        sp.Matrix(B),
    )
    return ServoConstraintProblem(model, list(sp.Matrix(C) * q), RestToRest([0.0] * m, [1.0] * m, duration=1.0))


def _check_linear_system(system):
    """The check passes on every route the analysis allows, and the routes agree."""
    M, K, D, B, C = system
    problem = _problem(M, K, D, B, C)
    try:
        analysis = problem.analysis()
    except RealizationError:
        assume(False)  # not realizable with these outputs
    assume(analysis.internal_dynamics not in ("unstable", "undetermined"))  # non-minimum phase: not simulated
    # One y~ for every route: an "auto" trajectory would get its smoothness per method (flat needs index - 1,
    # BDF2 up to index + 1), and the inputs of different y~ differ.
    start, end = problem.trajectory(np.array([0.0, 1.0]))
    problem = problem.with_trajectory(RestToRest(start, end, duration=1.0, smoothness=analysis.index + 1))
    problem._analysis = analysis  # the same model, outputs and maneuver: the analysis holds
    # A grid that divides the run (1.5 s) with dt omega <= 0.005 for the check's rate omega (the plant's fastest
    # free frequency or the prescribed motion's rate, whichever is larger): tolerances ~ 0.05.
    plant = np.sqrt(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M, K)))))
    omega = max(plant, trajectory_rate(problem.trajectory.derivatives(np.linspace(0.0, 1.5, 301), 3)))
    dt = 1.5 / int(np.ceil(1.5 * omega / 0.005))
    routes = [("projection", "bdf2"), ("coordinates", "bdf2")] if analysis.index <= LOW_INDEX else []
    routes += [("flat", None)] if analysis.flat else []
    assume(routes)
    results = {}
    for formulation, method in routes:
        with warnings.catch_warnings():
            warnings.simplefilter("error", VerificationWarning)
            try:
                results[formulation] = problem.solve(formulation=formulation, method=method, dt=dt)
            except ConvergenceError:
                # A refusal, not a wrong result: seen once in 500 examples (Radau IIA starting BDF2 reported no
                # convergence at a residual of 4e-14; a solver matter, outside this check).
                assume(False)
        assert results[formulation].verification.ok, results[formulation].verification.reasons
    # Agreement: each BDF2 result is within order_constant(k) (dt omega)^k of the truth, k its check order (1 where
    # the trajectory's kinks cap it, else 2) and omega the check's rate; flat is exact.
    reference = results.get("flat", results.get("projection"))
    scale = np.max(np.abs(reference.u))
    for formulation, result in results.items():
        details = result.verification.details
        k = int(details.get("order", 1))
        bound = 2 * order_constant(k) * details.get("dt_omega", 0.0) ** k + 1e-8
        assert np.max(np.abs(result.u - reference.u)) <= bound * scale, formulation


# Two systems that failed earlier versions: a coordinate the input does not excite (x1 stays 0), and an undamped
# 4-mass system whose first-order inputs missed open-loop by 0.4 of the range.
DECOUPLED = (
    np.eye(2, dtype=int),
    np.eye(2, dtype=int),
    np.zeros((2, 2), int),
    np.array([[0], [1]]),
    np.array([[1, 1]]),
)
UNDAMPED = (
    np.array([[8, -5, -4, -2], [-5, 8, 2, -2], [-4, 2, 7, 3], [-2, -2, 3, 7]]),
    np.array([[5, 0, 0, 0], [0, 9, 0, 2], [0, 0, 1, 0], [0, 2, 0, 2]]),
    np.zeros((4, 4), int),
    np.array([[-2, 0], [0, 1], [-2, 1], [0, 2]]),
    np.array([[1, -2, 2, -2], [2, -2, -2, 1]]),
)


@pytest.mark.parametrize("shape", SHAPES, ids=[f"f{f}-m{m}" for f, m in SHAPES])
@settings(max_examples=SHAPE_EXAMPLES, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_linear_systems_pass_and_formulations_agree(shape, data):
    _check_linear_system(data.draw(linear_systems((shape,)), label="system"))


@settings(phases=[Phase.explicit], deadline=None)
@example(DECOUPLED)
@example(UNDAMPED)
@given(linear_systems())
def test_linear_systems_that_failed_earlier_versions_pass_and_formulations_agree(system):
    _check_linear_system(system)


@pytest.mark.slow
@settings(max_examples=PROPERTY_EXAMPLES, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(linear_systems())
def test_five_hundred_random_linear_systems_pass_and_formulations_agree(system):
    _check_linear_system(system)


def test_unstable_internal_dynamics_is_not_simulated_and_says_so():
    """Two-mass system with a damper and the output x1 - 2 x2: zeros of m2 s^2 - d s - c, one in the right
    half plane.  The open-loop plant diverges from any error, so the check skips the simulation and says why."""
    base = servocon.load("two-mass", d=10.0)
    x1, x2 = base.model.coordinates
    trajectory = servocon.RestToRest([-5.5], [-5.0], duration=2.0)
    problem = servocon.ServoConstraintProblem(base.model, [x1 - 2 * x2], trajectory, default_t_end=2.0)
    assert problem.analyze().internal_dynamics == "unstable"
    check = problem.solve().verification
    assert check.simulation_error is None
    assert any("no forward simulation: the internal dynamics is unstable" in reason for reason in check.reasons)


def test_verify_must_be_a_bool():
    with pytest.raises(OptionError, match="verify must be True or False"):
        servocon.load("two-mass").solve(verify="yes", t_end=1.0)


def test_long_chain_beyond_double_precision_is_flagged():
    """The 12-mass chain is analysed exactly (flat, r = 24), but its flat solve at level 24 of the derivative
    array loses the inputs to rounding (|F| ~ 7e6 N for a 2.5 m move); the check says so."""
    problem = servocon.load("chain", n=12)
    with pytest.warns(VerificationWarning, match="failed its independent check"):
        result = problem.solve()
    assert result.provenance["formulation"] == "flat" and not result.verification.ok


@pytest.mark.parametrize("name", ["two-mass", "crane2d"])
def test_a_maneuver_that_does_not_move_verifies_and_a_wrong_input_at_rest_is_still_caught(name):
    """Start = end: the motion is a rest, every velocity is zero, and the check's scales of the coordinates
    are their own sizes over the maneuver (a zero velocity as its own scale once gave a defect of 6.9e+294)."""
    nominal = servocon.load(name)
    trajectory = nominal.trajectory
    still = nominal.with_trajectory(RestToRest(trajectory.start, trajectory.start, trajectory.duration))
    result = still.solve(progress=False)
    check = result.verification
    assert check.ok, check.reasons
    # A constant q differentiated by order-6 stencils leaves rounding only: ~eps |q| / dt over SCALE_FLOOR
    # |q| / tau, i.e. 2e-16 * 50 (stencil gain) * 6 s / 1 ms / 1e-3 ~ 1e-7 at most.
    assert check.equation_defect < 1e-6 and check.tracking_error < 1e-9
    # The inputs of a rest balance the static forces: B u = k(q, 0) - g(q, 0) (two-mass: no force at all;
    # crane: the winch holds the load's weight).
    q0 = result.q[0]
    rest = np.zeros_like(q0)
    static = still.dynamic_forces(q0, rest) - still.applied_forces(q0, rest)
    # Newton's tolerance on the rest (1e-10 relative) is the only error here.
    assert np.allclose(still.input_matrix(q0) @ result.u[0], static, atol=1e-9 * max(1.0, np.abs(static).max()))
    wrong = result.u + 0.01 * max(1.0, float(np.abs(result.u).max()))  # 1 % of the input's size, all along
    assert not verify(still, dataclasses.replace(result, u=wrong, verification=None)).ok


def test_an_output_at_rest_beside_a_moving_one_is_measured_in_its_own_units():
    """The crane's rope length stays at its start while the trolley moves: the still output's velocity error
    is measured against its own size over the maneuver, not against a thousandth of the trolley's speed."""
    crane = servocon.load("crane2d")
    trajectory = crane.trajectory
    end = np.array(trajectory.end, dtype=float)
    end[1] = trajectory.start[1]
    result = crane.with_trajectory(RestToRest(trajectory.start, end, trajectory.duration)).solve(progress=False)
    assert result.verification.ok, result.verification.reasons
    # BE at dt = 1 ms: the tracking error is O(dt omega), well inside the bound of order 1 (10 dt omega).
    assert result.verification.tracking_error < result.verification.tolerance["tracking"]


@pytest.mark.parametrize("method", ["euler", "bdf2"])
def test_verify_checks_against_the_smoothness_the_solve_chose(method):
    base = servocon.load("crane2d")
    problem = base.with_trajectory(base.trajectory.with_smoothness("auto"))
    result = problem.solve(method=method, dt=0.001)
    """``servocon.verify(problem, result)`` judges the result against the y~ its solve followed: on a trajectory
    of smoothness "auto" that is the smoothness the solve chose (BDF2 takes C^5 where the trajectory's nominal
    smoothness is 4), recorded in the provenance; against the nominal one, BDF2's tracking error read 2e3 times
    too large."""
    assert result.provenance["smoothness"]["chosen"] == "auto"
    again = servocon.verify(problem, result)
    # The same check of the same numbers: only the model terms the solve passed in may round differently.
    assert again.tracking_error == pytest.approx(result.verification.tracking_error, rel=1e-9)
    assert again.equation_defect == pytest.approx(result.verification.equation_defect, rel=1e-9)
    assert result.verification.ok and again.ok
