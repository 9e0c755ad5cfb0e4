"""Inverse dynamics solutions against the paper's stated results and closed forms."""

import warnings

import numpy as np
import pytest

import servocon
from servocon import ConvergenceError, ModelError, OptionError, RealizationError, RestToRest, ServoconWarning
from servocon.solvers.newton import NewtonOptions
from servocon.verification.simulate import simulate

METHODS = ["euler", "bdf2", "bdf3", "bdf4", "bdf5", "bdf6", "radau"]


def two_mass_closed_form(problem, t):
    """Eq. (32) with the problem's parameters (d = 0)."""
    par = problem.parameters
    m1, m2, c, l0 = par["m1"], par["m2"], par["c"], par["l0"]
    s = problem.trajectory.derivatives(t, 4)[:, :, 0]
    x1 = m2 / c * s[2] + s[0] - l0
    v1 = m2 / c * s[3] + s[1]
    F = m1 * m2 / c * s[4] + (m1 + m2) * s[2]
    return np.column_stack([x1, s[0]]), np.column_stack([v1, s[1]]), F


@pytest.fixture(scope="module")
def two_mass():
    return servocon.load("two-mass")


@pytest.mark.parametrize("formulation", ["projection", "coordinates"])
@pytest.mark.parametrize("method", METHODS)
def test_two_mass_against_eq_32_whole_run(two_mass, formulation, method):
    """Every formulation and method, dt = 1 ms, against the flat solution (32).

    The rest-to-rest polynomial (26) has smoothness 4 and the flatness order is
    r = 4, so F = m1 m2/c s'''' + ... is only C^0 at t = 0 and t = tau (s^(5)
    jumps): at those two kinks every method commits an O(dt) error in F, which
    bounds the maximum over the run by ~1 * dt (measured: 0.6e-3 to 1e-3 for
    BDF 1-6, 4e-7 for Radau, whose stages straddle the kink).  The positions
    are fixed algebraically by y~ and y~'' in the index-3 system, hence exact.
    """
    r = two_mass.solve(formulation=formulation, method=method, dt=1e-3)
    q, v, F = two_mass_closed_form(two_mass, r.t)
    assert np.max(np.abs(r.q - q)) < 1e-12
    # Velocities: the same O(dt) kink error (measured 1.8e-3 for backward Euler).
    assert np.max(np.abs(r.v - v)) < 2.5e-3
    # The error constant at the kink grows with the BDF order (measured 4.2e-3 for BDF6).
    assert np.max(np.abs(r.u[:, 0] - F)) < (5e-3 if method in ("bdf5", "bdf6") else 1.5e-3)
    end = np.argmin(np.abs(r.t - 6.0))
    assert r.t[end] == pytest.approx(6.0)
    # q_f = [2.5 m, 3 m] exactly, v_f = 0 and F_f = 0 up to the O(dt) kink error.
    assert np.allclose(r.q[end], [2.5, 3.0], atol=1e-12)
    assert np.max(np.abs(r.v[end])) < 2.5e-3
    assert abs(r.u[end, 0]) < 5e-3
    # At rest after the maneuver: static up to rounding amplified by dt^-2 in the
    # index-3 system and the decaying parasitic modes of BDF4-6 (measured 5e-9).
    assert np.max(np.abs(r.u[r.t > 6.1])) < 1e-7


def test_index3_formulation_euler_matches_eq_32(two_mass):
    """DAE (11) has index 5 here: backward Euler still converges at O(dt)."""
    r = two_mass.solve(formulation="index3", method="euler", dt=1e-3)
    q, v, F = two_mass_closed_form(two_mass, r.t)
    # Backward Euler on an index-5 DAE: O(dt) in all components (measured 1.8e-4, 3.1e-3).
    assert np.max(np.abs(r.q - q)) < 5e-4
    assert np.max(np.abs(r.u[:, 0] - F)) < 5e-3


def test_index3_formulation_warns_for_higher_order_methods(two_mass):
    with pytest.warns(ServoconWarning, match="index 5.*amplified like dt\\^-4"):
        two_mass.solve(formulation="index3", method="bdf2", dt=1e-2, t_end=1.0)


def test_crane_final_state_and_damping_independence():
    crane = servocon.load("crane2d")
    damped = servocon.load("crane2d", ds=50.0, dl=50.0)
    r = crane.solve(method="bdf3")
    rd = damped.solve(method="bdf3")
    end = np.argmin(np.abs(r.t - 3.0))
    # q_f = [5 m, 1.5 m, 0] exactly at t = tau = 3 s: the crane is flat (Sect. 4.2).
    assert np.allclose(r.q[end], [5.0, 1.5, 0.0], atol=1e-12)
    # BDF3 with the C^0 kink of the inputs at tau: O(dt) velocity error there (measured 8e-8).
    assert np.max(np.abs(r.v[end])) < 1e-6
    # The kink of the inputs at tau excites BDF3's parasitic roots for a few steps (F(3.001) ~ 0.3 N).
    after = r.t > 3.01
    mL, g, rW = (crane.parameters[k] for k in ("mL", "g", "rW"))
    # Static inputs after the maneuver: F = 0, Mw = mL g rW (winch torque holding the load), up to
    # rounding amplified by dt^-2 in the index-3 system: eps * 1e6 * |Mw| ~ 1e-8 (measured 1.3e-9).
    assert np.max(np.abs(r.u[after, 0])) < 1e-8
    assert np.allclose(r.u[after, 1], mL * g * rW, atol=1e-8)
    # s, l, theta do not depend on the damping; F and Mw do (they compensate it).
    assert np.max(np.abs(r.q - rd.q)) < 1e-12
    assert np.max(np.abs(r.u - rd.u)) > 100.0


def test_projection_and_coordinates_give_the_same_solution():
    """Sect. 3.3: DAEs (15) and (18) are equivalent (crane, mixed realization)."""
    crane = servocon.load("crane2d")
    a = crane.solve(formulation="projection", method="radau")
    b = crane.solve(formulation="coordinates", method="radau")
    # Both converge to the flat solution; Radau's errors near the input kinks are ~1e-4 N
    # of inputs of ~500 N (measured difference 2.3e-4 N).
    assert np.max(np.abs(a.q - b.q)) < 1e-12
    assert np.max(np.abs(a.u - b.u)) < 1e-3
    # Backward Euler, schemes (19) and (20): identical positions, inputs within O(dt).
    a = crane.solve(formulation="projection", method="euler", t_end=3.5)
    b = crane.solve(formulation="coordinates", method="euler", t_end=3.5)
    assert np.max(np.abs(a.q - b.q)) < 1e-12
    assert np.max(np.abs(a.u - b.u)) < 1e-2 * np.max(np.abs(a.u))


def test_arm_formulations_agree_and_internal_dynamics():
    """kappa = 1/3: ODE (13) and both DAEs agree; bounded for d = 0, settling for d = 0.2."""
    arm = servocon.load("arm")
    results = [arm.solve(formulation=f, method="bdf3") for f in ("ode", "projection", "coordinates")]
    for other in results[1:]:
        # Index 1: all three are the same BDF3 discretisation up to the Newton tolerance
        # (1e-10 relative per step) carried by a marginally stable motion over 12000 steps.
        assert np.max(np.abs(other.q - results[0].q)) < 1e-7
        assert np.max(np.abs(other.u - results[0].u)) < 1e-7
    r = results[0]
    beta = r.q[:, 1] - r.q[:, 0]
    late, later = (r.t > 6) & (r.t <= 9), r.t > 9
    # d = 0: the internal dynamics is marginal; the oscillation neither grows nor decays.
    assert np.max(np.abs(beta)) < 1.5
    assert np.max(np.abs(beta[later])) == pytest.approx(np.max(np.abs(beta[late])), rel=0.05)
    # d = 0.2: zero-dynamics eigenvalues -0.9 +- 2.86j, the arm settles at gamma_f = 180 deg.
    damped = servocon.load("arm", d=0.2).solve(method="bdf3")
    beta_d = damped.q[:, 1] - damped.q[:, 0]
    # Amplitudes decay like exp(-0.9 t): from t ~ 6 to t ~ 10 by ~0.027 (measured 0.023).
    assert np.max(np.abs(beta_d[damped.t > 10])) < 0.04 * np.max(np.abs(beta_d[(damped.t > 6) & (damped.t < 8)]))
    assert np.allclose(damped.q[-1], np.pi, atol=1e-3)


def _slope(dts, errors):
    return np.polyfit(np.log(dts), np.log(errors), 1)[0]


@pytest.fixture(scope="module")
def smooth_arm_reference():
    """The damped arm on a smoother maneuver (smoothness 8), and ODE (13) integrated
    independently by scipy's DOP853 at rtol = atol = 1e-13 (error ~1e-12)."""
    from scipy.integrate import solve_ivp

    arm = servocon.load("arm", d=0.2).with_trajectory(
        RestToRest([0.0], [np.pi], duration=6.0, smoothness=8), default_t_end=6.0
    )

    def rhs(t, x):
        q, v = x[:2], x[2:]
        M, B, H = arm.mass_matrix(q), arm.input_matrix(q), arm.output_jacobian(q)
        force = arm.applied_forces(q, v) - arm.dynamic_forces(q, v)
        ydd = arm.trajectory.derivatives(t, 2)[2, 0]
        # [M -B; H 0] [a; u] = [g - k; y~'' - h]: eq. (12) and (13) solved numerically.
        K = np.block([[M, -B], [H, np.zeros((1, 1))]])
        a = np.linalg.solve(K, np.concatenate([force, ydd - arm.output_bias(q, v)]))[:2]
        return np.concatenate([v, a])

    ref = solve_ivp(rhs, (0.0, 6.0), np.zeros(4), method="DOP853", rtol=1e-13, atol=1e-13)
    return arm, ref.y[:, -1]


# Step ranges in the asymptotic regime, errors between ~1e-3 and ~1e-11.
ORDER_WINDOWS = {
    "euler": (1, [0.01, 0.005, 0.0025]),
    "bdf2": (2, [0.02, 0.01, 0.005]),
    "bdf3": (3, [0.01, 0.005, 0.0025]),
    "bdf4": (4, [0.01, 0.005, 0.0025]),
    "bdf5": (5, [0.01, 0.005, 0.0025]),
    "bdf6": (6, [0.01, 0.005, 0.0025]),
    "radau": (5, [0.04, 0.02, 0.01]),
}


@pytest.mark.parametrize("formulation", ["ode", "projection"])
@pytest.mark.parametrize("method", METHODS)
def test_convergence_order_index_1(smooth_arm_reference, formulation, method):
    """Orthogonal realization: DAE (15) has index 1, so every method keeps its nominal order."""
    arm, reference = smooth_arm_reference
    order, dts = ORDER_WINDOWS[method]
    errors = []
    # BDF6's finest step would reach the compiled loop's Newton floor (its steps stop at a backward error
    # of 1e-13: 1.7e-11 here, against 3.6e-12 with the Python loop's exact Newton), so BDF6 runs on the
    # Python loop; the compiled loop's agreement with it is tested by
    # test_compiled_loop_reuses_the_jacobian_and_matches_the_python_loop.
    compiled = False if method == "bdf6" else None
    for dt in dts:
        r = arm.solve(formulation=formulation, method=method, dt=dt, t_end=6.0, compiled=compiled)
        errors.append(np.max(np.abs(np.concatenate([r.q[-1], r.v[-1]]) - reference)))
    # Fitted slopes measured 0.98-6.7.  BDF6's local slopes wobble (6.5, 5.8-6.9) between a
    # pre-asymptotic range and the reference's own error (~1e-12 at the finest step): +-0.8.
    assert _slope(dts, errors) == pytest.approx(order, abs=0.8 if method == "bdf6" else 0.25)


# Index 3 (two-mass, tangential): BDF-k keeps order k up to k = 4 for v and F;
# beyond, and for Radau IIA, the order drops.  Measured slopes (v1, F):
# BDF5 (5.0, 4.7), BDF6 (5.6, 5.0; 4.6 when its first steps were Radau IIA steps:
# from rest BDF-k now takes the exact past states), Radau IIA (3.0, 2.0) -- Radau IIA on an
# index-3 system: order s for velocities, s - 1 for the algebraic inputs
# (Hairer & Wanner II, VII.4).
INDEX3_ORDERS = {
    "euler": (1, 1),
    "bdf2": (2, 2),
    "bdf3": (3, 3),
    "bdf4": (4, 4),
    "bdf5": (5, 4.7),
    "bdf6": (5.6, 5.0),
    "radau": (3, 2),
}


@pytest.mark.parametrize("method", METHODS)
def test_convergence_order_index_3_with_order_reduction(method):
    problem = servocon.load("two-mass").with_trajectory(
        RestToRest([0.5], [3.0], duration=6.0, smoothness=8), default_t_end=6.0
    )
    dts = [0.04, 0.02, 0.01]
    errors = []
    for dt in dts:
        r = problem.solve(formulation="projection", method=method, dt=dt, t_end=6.0)
        _, v, F = two_mass_closed_form(problem, r.t)
        errors.append([np.max(np.abs(r.v[:, 0] - v[:, 0])), np.max(np.abs(r.u[:, 0] - F))])
    errors = np.array(errors)
    v_order, F_order = INDEX3_ORDERS[method]
    assert _slope(dts, errors[:, 0]) == pytest.approx(v_order, abs=0.35)
    assert _slope(dts, errors[:, 1]) == pytest.approx(F_order, abs=0.35)


def test_paper_trajectory_order_reduction_and_rounding_amplification(two_mass):
    """With smoothness 4 = r the inputs have kinks at 0 and tau.

    * Over the whole run (the steps just after tau included) the error of
      BDF3 is O(dt): first order.
    * Away from the kinks BDF3 is third order while rounding allows ...
    * ... and rounding in the index-3 system grows like dt^-2: at dt = 0.5 ms
      the interior error is larger than at 2 ms.
    """

    def errors(dt):
        r = two_mass.solve(method="bdf3", dt=dt, t_end=7.0)
        _, _, F = two_mass_closed_form(two_mass, r.t)
        e = np.abs(r.u[:, 0] - F)
        return e.max(), e[(r.t > 1.0) & (r.t < 5.0)].max()

    dts = [4e-3, 2e-3, 1e-3]
    assert _slope(dts, [errors(dt)[0] for dt in dts]) == pytest.approx(1.0, abs=0.15)
    dts = [1.6e-2, 8e-3, 4e-3]
    assert _slope(dts, [errors(dt)[1] for dt in dts]) > 2.5
    assert errors(5e-4)[1] > errors(2e-3)[1]


@pytest.mark.parametrize(
    "name, params, bound",
    [
        # Radau IIA, dt = 1 ms.  The inverse solution's input error (~4e-7 N at the
        # kinks of F) drives a marginally stable open-loop plant: measured 3e-7.
        ("two-mass", {}, 2e-6),
        ("two-mass", {"d": 10.0}, 2e-6),
        # Index 1, no kinks that matter: measured 1.5e-9.
        ("arm", {}, 1e-7),
        # Measured 3.9e-6 (pendulum marginally stable, F kinks at 0 and tau).
        ("crane2d", {}, 2e-5),
    ],
)
def test_round_trip_through_forward_simulation(name, params, bound):
    """u(t) fed into eq. (1) from the computed initial state reproduces y~(t)."""
    problem = servocon.load(name, **params)
    r = problem.solve(method="radau")
    sim = simulate(problem, r)
    assert np.max(np.abs(sim.position_residual)) < bound
    assert np.max(np.abs(sim.q - r.q)) < 10 * bound


def test_self_consistency_adaptive_radau_against_fixed_radau():
    """Adaptive Radau against servocon's own fixed-step Radau: self-consistency (the two share the scheme and the
    formulation); the fixed-step run's accuracy is shown by the convergence and plant tests."""
    arm = servocon.load("arm", d=0.2)
    reference = arm.solve(method="radau", dt=1e-3)  # error ~1e-10
    r = arm.solve(method="radau", adaptive=True, rtol=1e-8, atol=1e-10, dt=1e-3)
    assert r.stats.steps < len(reference.t) / 10
    # Local tolerance 1e-8 over 12 s of marginally damped motion: measured 2.7e-7.
    assert np.max(np.abs(r.q[-1] - reference.q[-1])) < 3e-6
    assert np.all(np.diff(r.t) > 0) and r.t[-1] == pytest.approx(arm.default_t_end)
    # Index 3 (tangential): algebraic components are left out of the error test, it still works.
    two = servocon.load("two-mass").solve(method="radau", adaptive=True, rtol=1e-6, atol=1e-8)
    assert np.allclose(two.q[-1], [2.5, 3.0], atol=1e-9)


def test_consistent_initial_values():
    """Computed, not assumed: the crane starts in static equilibrium, checked at all levels."""
    crane = servocon.load("crane2d")
    r = crane.solve(method="euler", t_end=0.1)
    assert np.allclose(r.q[0], [0.0, 4.0, 0.0]) and np.allclose(r.v[0], 0.0)
    assert np.allclose(r.u[0], [0.0, crane.parameters["mL"] * crane.parameters["g"] * crane.parameters["rW"]])
    for level in ("position_residual", "velocity_residual", "acceleration_residual"):
        assert np.max(np.abs(getattr(r, level)[0])) < 1e-12


def test_initial_internal_state_can_be_given_and_is_checked():
    arm = servocon.load("arm")
    # A consistent start with the elbow deflected: gamma = (2/3) th1 + (1/3) th2 = 0.
    q0 = [-0.1, 0.2]
    r = arm.solve(method="bdf2", t_end=1.0, initial_state=(q0, [0.0, 0.0]))
    assert np.allclose(r.q[0], q0)
    with pytest.raises(ModelError, match="violates the servo-constraints"):
        arm.solve(method="bdf2", t_end=1.0, initial_state=([0.3, 0.3], [0.0, 0.0]))


def test_ode_refused_for_non_orthogonal_realization():
    with pytest.raises(RealizationError, match="needs orthogonal realization.*Use formulation='projection'"):
        servocon.load("crane2d").solve(formulation="ode")


def test_bad_options():
    arm = servocon.load("arm")
    with pytest.raises(OptionError, match="Unknown method 'rk4'. Methods: euler, bdf2"):
        arm.solve(method="rk4")
    with pytest.raises(OptionError, match="Unknown formulation 'dae'"):
        arm.solve(formulation="dae")
    with pytest.raises(OptionError, match="dt must be a positive"):
        arm.solve(dt=0.0)
    with pytest.raises(TypeError):
        arm.solve(step=0.1)  # unknown keywords are never dropped silently
    with pytest.raises(RealizationError, match="det\\(H_a\\) = 0"):
        servocon.load("two-mass").solve(partition=["x1"])


def test_a_call_shaped_as_one_that_bound_is_not_bound_again_and_a_bad_one_is_always_refused():
    """keyword_options remembers the shapes of calls that bound (positional count, keyword names), the only
    things binding depends on; a call of another shape is bound, and one that does not bind is refused each
    time, before the function runs."""
    from servocon.checks import keyword_options

    calls = []

    @keyword_options
    def f(a, b=1, *, c=2):
        calls.append((a, b, c))
        return a

    assert f(1, c=3) == 1 and f(2, c=4) == 2 and f(3, 4) == 3
    for _ in range(2):
        with pytest.raises(OptionError, match="unexpected keyword argument 'd'"):
            f(1, d=2)
        with pytest.raises(OptionError, match="too many positional"):
            f(1, 2, 3)
        with pytest.raises(OptionError, match="missing a required argument"):
            f()
        with pytest.raises(OptionError, match="multiple values"):
            f(1, a=2)
    assert calls == [(1, 1, 3), (2, 1, 4), (3, 4, 2)]


def test_newton_failure_names_time_and_residual():
    strict = NewtonOptions(max_iterations=1, rtol=0.0, backward_error=0.0)  # cannot be met
    with pytest.raises(ConvergenceError, match=r"Newton did not converge at t = 0\.01 s .*residual .*equation '"):
        servocon.load("crane2d").solve(method="euler", dt=0.01, newton=strict)


def test_result_table_and_provenance(tmp_path):
    crane = servocon.load("crane2d")
    r = crane.solve(method="euler", t_end=0.5, compiled=False)
    header = ["t", "xT", "l", "theta", "xT_dot", "l_dot", "theta_dot", "F", "Mw", "x", "z"]
    assert r.columns == header
    df = r.to_dataframe()
    assert list(df.columns) == header and len(df) == len(r.t) == 501
    path = tmp_path / "crane.csv"
    r.to_csv(path)
    assert path.read_text().splitlines()[0] == ",".join(header)
    assert np.array_equal(np.loadtxt(path, delimiter=",", skiprows=1), r.as_array())
    for key in ("model", "parameters", "formulation", "method", "dt", "servocon", "partition"):
        assert key in r.provenance
    assert r.provenance["partition"] == ["xT", "l"]
    text = repr(r)
    assert "crane2d" in text and "max residuals" in text and "Newton iterations" in text
    assert r.stats.steps == 500 and r.stats.newton_iterations >= 500 and r.provenance["loop"] == "Python"
    fast = crane.solve(method="euler", t_end=0.5)
    # compiled="auto": the virtual machine, or machine code where an earlier test's background compile finished
    assert fast.provenance["loop"] in ("CasADi virtual machine", "machine code")
    # The compiled loop solves the same step equations to rounding (index-3 noise in the inputs).
    assert np.max(np.abs(fast.q - r.q)) < 1e-12 and np.max(np.abs(fast.u - r.u)) < 1e-6
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.all(np.isfinite(r.as_array()))


def test_non_minimum_phase_arm_fails_loudly_at_the_control_singularity():
    """kappa = 0.5: the unstable internal dynamics carries the elbow to ~46 deg, where
    Y = m l^2 (1 - 1.5 cos beta) / (6 det M) -> 0 (the 48 deg limit): a RealizationError
    that names the time, not NaNs."""
    arm = servocon.load("arm", kappa=0.5)
    for formulation in ("ode", "projection"):
        with pytest.raises(RealizationError, match=r"Y = H M\^-1 B becomes singular at t = 1\.14\d+ s"):
            arm.solve(formulation=formulation, method="euler")


def test_cvodes_route_for_orthogonal_realization():
    """ODE (13) with error control: agrees with Radau IIA at dt = 1 ms (error ~1e-10) to the tolerance."""
    arm = servocon.load("arm", d=0.2)
    reference = arm.solve(formulation="ode", method="radau", dt=1e-3, compiled=False)
    r = arm.solve(formulation="ode", method="cvodes", rtol=1e-10, atol=1e-12, dt=1e-2)
    assert np.allclose(r.t, reference.t[::10])
    # Local tolerance 1e-10 over 12 s of lightly damped motion: measured 3.4e-9.
    assert np.max(np.abs(r.q - reference.q[::10])) < 3e-8
    # ODE (13) enforces the acceleration level only: the position level drifts ~ rtol * t (measured 2e-9).
    assert np.max(np.abs(r.position_residual)) < 2e-8
    assert r.stats.steps > 0 and r.provenance["method"] == "cvodes"
    with pytest.raises(RealizationError, match="orthogonal realization"):
        servocon.load("crane2d").solve(formulation="ode", method="cvodes")


def test_compiled_loop_reuses_the_jacobian_and_matches_the_python_loop():
    """Simplified Newton in the compiled loop: a linear model (two-mass) never re-evaluates its step
    Jacobian after the first; the arm (index 1) reuses it on most steps; the crane (index 3, nonlinear)
    needs it nearly every step.  All give the Python loop's solution (exact Newton) to rounding."""
    counts = {}
    for name, t_end in (("two-mass", 2.0), ("arm", 2.0), ("crane2d", 1.0)):
        problem = servocon.load(name)
        fast = problem.solve(method="euler", t_end=t_end, compiled=True)
        slow = problem.solve(method="euler", t_end=t_end, compiled=False)
        assert fast.provenance["loop"] == "CasADi virtual machine"
        counts[name] = fast.stats.jacobian_evaluations / fast.stats.steps
        # Both stop at the same backward error (1e-13); the inputs of index-3 systems carry
        # rounding noise ~eps dt^-2 |u| (1e-9 relative at dt = 1 ms).
        assert np.max(np.abs(fast.q - slow.q)) < 1e-10 * max(1.0, np.max(np.abs(slow.q)))
        assert np.max(np.abs(fast.u - slow.u)) < 1e-7 * np.max(np.abs(slow.u))
    assert counts["two-mass"] < 0.01 and counts["arm"] < 0.5 and counts["crane2d"] > 0.5


def test_compiled_loop_evaluates_the_maneuver_itself():
    """The block evaluates y~(t) in compiled code (RestToRest.symbolic): on another maneuver, started
    later, it still matches the Python loop, which evaluates y~(t) in numpy."""
    problem = servocon.load("two-mass").with_trajectory(RestToRest([0.5], [1.5], duration=1.5, t0=0.2))
    fast = problem.solve(method="euler", t_end=2.0, compiled=True)
    slow = problem.solve(method="euler", t_end=2.0, compiled=False)
    assert fast.provenance["loop"] == "CasADi virtual machine"
    # Same scheme, same Newton tests (backward error 1e-13): rounding-level agreement.
    assert np.max(np.abs(fast.q - slow.q)) < 1e-10 * np.max(np.abs(slow.q))
    assert np.max(np.abs(fast.u - slow.u)) < 1e-7 * np.max(np.abs(slow.u))
    assert np.max(np.abs(fast.y - fast.y_ref)) < 1e-10


def test_consistent_start_is_computed_once_and_shared_read_only():
    problem = servocon.load("arm")
    index = problem.analysis().index
    first = problem.consistent_start(0.0, index)
    assert problem.consistent_start(0.0, index) is first
    with pytest.raises(ValueError):
        first.q[0] = 1.0  # shared by every solve from rest: never modified in place
    again = problem.solve(method="euler", t_end=0.1, compiled=False)
    assert np.array_equal(again.q[0], first.q)
    # Another problem (other parameters) has its own start.
    assert problem.with_parameters(m2=3.0).consistent_start(0.0, index) is not first


class _NumericOnly(servocon.Trajectory):
    """A trajectory without a closed form for compiled code: the compiled loop takes y~(t) from numpy."""

    def __init__(self, inner):
        self.inner = inner
        self.n_outputs, self.smoothness = inner.n_outputs, inner.smoothness
        self.t_start, self.t_end = inner.t_start, inner.t_end

    def derivatives(self, t, order):
        return self.inner.derivatives(t, order)


def test_compiled_loop_takes_numeric_trajectories_too():
    """Without Trajectory.symbolic the block is fed y~(t) evaluated in numpy, block by block; both
    ways give the same motion (the sums are the same up to their order)."""
    problem = servocon.load("crane2d")
    numeric = problem.with_trajectory(_NumericOnly(problem.trajectory), default_t_end=problem.default_t_end)
    assert numeric.trajectory.symbolic_function(2) is None
    inside = problem.solve(method="euler", t_end=1.5, compiled=True)
    fed = numeric.solve(method="euler", t_end=1.5, compiled=True)
    assert fed.provenance["loop"] == inside.provenance["loop"] == "CasADi virtual machine"
    # Index 3: the inputs carry rounding noise ~eps dt^-2 |u| (1e-9 relative at dt = 1 ms).
    assert np.max(np.abs(fed.q - inside.q)) < 1e-12 * np.max(np.abs(inside.q))
    assert np.max(np.abs(fed.u - inside.u)) < 1e-7 * np.max(np.abs(inside.u))


def test_simulation_compares_with_the_trajectory_the_solve_followed():
    """An "auto" trajectory gets its smoothness from the solve (BDF2 here needs more than 4); simulating the
    result must compare the plant with that y~, not with the problem's trajectory at another smoothness."""
    base = servocon.load("two-mass")
    problem = servocon.ServoConstraintProblem(base.model, base.output_function, servocon.RestToRest([0.5], [3.0], 6.0))
    r = problem.solve(formulation="projection", method="bdf2", t_end=8.0)
    assert r.provenance["smoothness"]["value"] != problem.trajectory.smoothness  # the solve chose another one
    sim = simulate(problem, r)
    assert np.array_equal(sim.y_ref, r.y_ref)
    # BDF2 at dt = 1 ms on the flat two-mass system, inputs interpolated by a cubic spline: O(dt^2) ~ 1e-6.
    assert np.max(np.abs(sim.position_residual)) < 1e-4
