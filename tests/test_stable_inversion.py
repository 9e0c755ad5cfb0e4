"""Stable inversion (formulation="stable-inversion"): the bounded, non-causal inverse of non-minimum-phase
problems, checked against references nobody tuned: the causal inverse of the same problem failing, the
classical frequency-domain stable inverse of a linear system (computed here by FFT from the system's matrices),
the method's order under mesh refinement, and the plant driven open-loop by the result."""

import re
import warnings

import numpy as np
import pytest
import sympy as sp

import servocon
from servocon.exceptions import ControlSingularityError, ConvergenceError, OptionError, RealizationError
from servocon.model.mechanical import MechanicalModel, make_symbols
from servocon.model.trajectory import RestToRest
from servocon.problem.definition import ServoConstraintProblem
from servocon.verification.simulate import simulate

warnings.filterwarnings("ignore", category=servocon.ServoconWarning)

# The arm's point P at the end of link 2 (Sect. 4.1): unstable internal dynamics.
END_POINT = 0.5


@pytest.fixture(scope="module")
def arm():
    return servocon.load("arm", kappa=END_POINT)


@pytest.fixture(scope="module")
def arm_inverse(arm):
    return arm.solve(formulation="stable-inversion", dt=1e-3)


def arm_zero_dynamics_eigenvalues(kappa: float, damping: float) -> list[float]:
    """The zero dynamics of the arm at its rest, derived here from the Lagrangian of Sect. 4.1 with sympy (not
    from servocon's model): with gamma = (1 - kappa) theta1 + kappa theta2 held at 0, theta1 = -kappa/(1 - kappa)
    theta2, and the passive joint's equation (the row B does not reach), linearised at theta1 = theta2 = 0, is a
    quadratic in the exponent lambda.  Its roots, sorted."""
    l1, m2, s2, J2, c = 1, 2, sp.Rational(1, 2), sp.Rational(2, 12), 1  # the paper's links (arm.py's defaults)
    t, lam = sp.symbols("t lambda")
    theta1, theta2 = sp.Function("theta1")(t), sp.Function("theta2")(t)
    w1, w2 = theta1.diff(t), theta2.diff(t)
    # Link 2's kinetic energy (the only one that couples the joints), spring and damper on beta.
    kinetic = m2 * (l1**2 * w1**2 + s2**2 * w2**2 + 2 * l1 * s2 * sp.cos(theta2 - theta1) * w1 * w2) / 2
    kinetic += J2 * w2**2 / 2
    potential, rayleigh = c * (theta2 - theta1) ** 2 / 2, sp.nsimplify(damping) * (w2 - w1) ** 2 / 2
    lagrangian = kinetic - potential
    passive = lagrangian.diff(w2).diff(t) - lagrangian.diff(theta2) + rayleigh.diff(w2)
    # Linearise at the rest: theta = epsilon * exp(lambda t) with theta1 = ratio * theta2, first order in epsilon.
    eps, ratio = sp.Symbol("epsilon"), -sp.nsimplify(kappa) / (1 - sp.nsimplify(kappa))
    mode = sp.exp(lam * t)
    linear = passive.subs({theta1: eps * ratio * mode, theta2: eps * mode}).doit()
    characteristic = sp.simplify(sp.diff(linear, eps).subs(eps, 0) / mode)
    return sorted(float(sp.re(root)) for root in sp.solve(characteristic, lam))


def arm_singular_beta(kappa: float) -> float:
    """The relative angle beta = theta2 - theta1 [deg] at which Y = H M^-1 B of the arm vanishes (eq. 25), derived
    here: with H = [1 - kappa, kappa] and B = [1, 0], Y = ((1 - kappa) M22 - kappa M21) / det M, and M21 =
    m2 l1 s2 cos(beta), M22 = m2 s2^2 + JC2 (link 2's kinetic energy, the paper's links)."""
    m2, l1, s2, J2, beta = 2, 1, sp.Rational(1, 2), sp.Rational(2, 12), sp.Symbol("beta", positive=True)
    numerator = (1 - sp.nsimplify(kappa)) * (m2 * s2**2 + J2) - sp.nsimplify(kappa) * m2 * l1 * s2 * sp.cos(beta)
    (root,) = [r for r in sp.solve(numerator, beta) if 0 < r < sp.pi / 2]
    return float(sp.deg(root))


# -- the arm, kappa = 0.5: the paper's 180 deg maneuver in 6 s ------------------------------------------------
def arm_zero_dynamics_crossing(problem, kappa: float) -> float:
    """The time [s] at which the arm's exact zero dynamics, driven by the prescribed gamma(t) from rest, reaches
    the singularity of eq. (25): the passive joint's Lagrange equation (derived here with sympy) with theta1 =
    (gamma - kappa theta2) / (1 - kappa), solved for theta2'' and integrated by scipy's DOP853 until its solution
    ceases to exist."""
    from scipy.integrate import solve_ivp

    l1, m2, s2, J2, c = 1, 2, sp.Rational(1, 2), sp.Rational(2, 12), 1
    t, k = sp.Symbol("t"), sp.nsimplify(kappa)
    a1, a2, b1, b2 = sp.symbols("a1 a2 b1 b2")  # theta1, theta2 and their rates as independent variables
    kinetic = m2 * (l1**2 * b1**2 + s2**2 * b2**2 + 2 * l1 * s2 * sp.cos(a2 - a1) * b1 * b2) / 2 + J2 * b2**2 / 2
    lagrangian = kinetic - c * (a2 - a1) ** 2 / 2
    gamma, theta2 = sp.Function("gamma")(t), sp.Function("theta2")(t)
    theta1 = (gamma - k * theta2) / (1 - k)
    along = {a1: theta1, a2: theta2, b1: theta1.diff(t), b2: theta2.diff(t)}
    # The passive joint's Lagrange equation, then theta1 held to the output's constraint.
    equation = lagrangian.diff(b2).subs(along).diff(t) - lagrangian.diff(a2).subs(along)
    g0, g1, g2, q, v, acc = sp.symbols("g0 g1 g2 q v acc")
    plain = equation.subs(theta2.diff(t, 2), acc).subs(theta2.diff(t), v).subs(theta2, q)
    plain = plain.subs(gamma.diff(t, 2), g2).subs(gamma.diff(t), g1).subs(gamma, g0)
    acceleration = sp.lambdify((g0, g1, g2, q, v), sp.solve(plain, acc)[0], "math")

    def rates(time, x):
        d = problem.trajectory.derivatives(np.array([time]), 2)[:, 0, 0]
        return [x[1], acceleration(d[0], d[1], d[2], x[0], x[1])]

    run = solve_ivp(rates, (0.0, 6.0), [0.0, 0.0], method="DOP853", rtol=1e-10, atol=1e-12)
    # The coefficient of theta2'' is Y's numerator: where it vanishes the solution ceases to exist (its rate grows
    # without bound and the integrator stops, status -1, at the time of the singularity).
    assert run.status == -1 and abs(run.y[1, -1]) > 1e3, run.message
    return float(run.t[-1])


def test_the_causal_inverse_of_the_end_point_fails(arm):
    # The paper (Sect. 4.1): forward-in-time inversion "leads to unbounded control inputs"; servocon stops where
    # the internal motion has driven beta to the singular configuration of eq. (25).
    with pytest.raises(ControlSingularityError, match="becomes singular at t = ") as failure:
        arm.solve(formulation="projection", method="euler")
    reported = float(re.search(r"becomes singular at t = ([0-9.]+) s", str(failure.value)).group(1))
    exact = arm_zero_dynamics_crossing(arm, END_POINT)
    # Backward Euler (1 ms) follows the exact zero dynamics to first order and stops where Y has fallen to a few
    # percent of its size, just short of the exact singularity (1.152 s): within 0.05 s of it (measured 1.148 s).
    assert exact - 0.05 < reported <= exact + 1e-3, (reported, exact)


def test_the_stable_inverse_tracks_the_end_point_with_bounded_torque(arm_inverse):
    r = arm_inverse
    info = r.provenance
    # The zero dynamics at d = 0, derived: lambda^2 = 6, +-sqrt(6).  Pre- and post-actuation decay the free modes
    # to 1e-8: ln(1e8) / sqrt(6) = 7.52 s, on the 1 ms grid (abs 1e-3: one step).
    stable, unstable = arm_zero_dynamics_eigenvalues(END_POINT, 0.0)
    assert [stable, unstable] == pytest.approx([-np.sqrt(6), np.sqrt(6)], rel=1e-12)
    assert info["pre_actuation"] == pytest.approx(np.log(1e8) / unstable, abs=1e-3)
    assert info["post_actuation"] == pytest.approx(np.log(1e8) / -stable, abs=1e-3)
    # rel 1e-9: the eigenvalues of a 2x2 linearisation evaluated in double precision.
    assert sorted(z.real for z in info["eigenvalues_start"]) == pytest.approx([stable, unstable], rel=1e-9)
    assert r.t[0] < -7.5 and r.t[-1] > 13.5
    # gamma at the grid points: the position constraint holds to Newton's tolerance (1e-6 rad asked).
    assert np.max(np.abs(r.position_residual)) <= 1e-6
    # Bounded torque: below 5 N m, about the peak of the paper's minimum-phase run (kappa = 1/3: 4.69 N m), and
    # non-zero before the maneuver (pre-actuation).
    assert np.max(np.abs(r.u)) < 5.0
    before = r.t < -0.5
    assert np.max(np.abs(r.u[before])) > 1e-3
    # At rest at both ends: the free modes are exp(-|lambda| T) = 1e-8 of their size during the maneuver (beta
    # reaches 0.8 rad there), so the states deviate from the rests by ~1e-8; 1e-7 leaves rounding a factor 10.
    assert np.max(np.abs(r.q[0])) < 1e-7 and np.max(np.abs(r.v[0])) < 1e-7
    assert np.max(np.abs(r.q[-1] - np.pi)) < 1e-7 and np.max(np.abs(r.v[-1])) < 1e-7
    assert max(info["boundary_residuals"]) < 1e-12
    # beta = theta2 - theta1 stays inside the arccos(2/3) = 48.19 deg of eq. (25) (Y changes sign there); measured
    # 46.1 deg.
    assert arm_singular_beta(END_POINT) == pytest.approx(np.degrees(np.arccos(2 / 3)), rel=1e-12)
    beta = np.degrees(np.max(np.abs(r.q[:, 1] - r.q[:, 0])))
    assert beta < arm_singular_beta(END_POINT)
    assert r.verification.ok


def test_the_damped_end_point_is_inverted_within_the_limit_of_eq_25(arm):
    # d = 0.2 N m s/rad: the zero dynamics, derived, is lambda^2 - 6 d lambda - 6 = 0, lambda = 0.6 +- sqrt(6.36)
    # = -1.92 and +3.12 1/s, so T_pre = ln(1e8)/3.12 = 5.90 s and T_post = ln(1e8)/1.92 = 9.59 s.  Its inverse
    # passes within 0.3 deg of the singular beta; Newton from the quasi-static guess fails there and the
    # continuation in the amplitude of the maneuver finds it.
    stable, unstable = arm_zero_dynamics_eigenvalues(END_POINT, 0.2)
    assert [stable, unstable] == pytest.approx([0.6 - np.sqrt(6.36), 0.6 + np.sqrt(6.36)], rel=1e-12)
    r = arm.with_parameters(d=0.2).solve(formulation="stable-inversion", dt=4e-3)
    info = r.provenance
    # rel 1e-9: the eigenvalues of a 2x2 linearisation evaluated in double precision.
    assert sorted(z.real for z in info["eigenvalues_start"]) == pytest.approx([stable, unstable], rel=1e-9)
    # abs 4e-3: the horizons are whole steps of the 4 ms grid.
    assert info["pre_actuation"] == pytest.approx(np.log(1e8) / unstable, abs=4e-3)
    assert info["post_actuation"] == pytest.approx(np.log(1e8) / -stable, abs=4e-3)
    beta = np.degrees(np.max(np.abs(r.q[:, 1] - r.q[:, 0])))
    assert 47.0 < beta < arm_singular_beta(END_POINT)  # measured 47.96 deg; Y = 0 at 48.19 deg (derived)
    assert np.max(np.abs(r.q[0])) < 1e-7 and np.max(np.abs(r.q[-1] - np.pi)) < 1e-7
    assert r.verification.ok


def test_the_stable_inverse_converges_at_second_order(arm):
    # The trapezoidal rule is second order: the inputs on the 4, 2 and 1 ms grids approach each other by 4x.
    # The same horizons on every grid (4 s: a multiple of each step) so that only the grid changes; shorter than
    # the default to keep the test fast (they change the problem, not the order).
    runs = {
        dt: arm.solve(formulation="stable-inversion", dt=dt, pre=4.0, post=4.0, verify=False)
        for dt in (4e-3, 2e-3, 1e-3)
    }
    coarse = runs[4e-3].t

    def on_coarse(r):
        index = np.searchsorted(r.t, coarse - 1e-9)
        assert np.allclose(r.t[index], coarse, atol=1e-9)
        return r.u[index, 0]

    u4, u2, u1 = (on_coarse(runs[dt]) for dt in (4e-3, 2e-3, 1e-3))
    order = np.log2(np.max(np.abs(u4 - u2)) / np.max(np.abs(u2 - u1)))
    assert order == pytest.approx(2.0, abs=0.15)


def test_the_stable_inverse_drives_the_plant_along_the_maneuver(arm, arm_inverse):
    # Open loop from the computed state at the start of the maneuver, over the maneuver.  The zero dynamics is
    # unstable, but the plant itself is not: undamped, it is a free rotation plus an undamped swing (eigenvalues 0,
    # 0 and +-i omega), so an error in the state or the inputs grows at most linearly over the 6 s.  What is left
    # is the discretisation error of the inverse, which falls like dt^2 (measured 9.0e-7 rad at 2 ms, 2.2e-7 at
    # 1 ms): 1e-6 rad at 1 ms.
    errors = {}
    for dt in (2e-3, 1e-3):
        r = arm_inverse if dt == 1e-3 else arm.solve(formulation="stable-inversion", dt=dt, verify=False)
        i0, i1 = np.searchsorted(r.t, [-1e-9, 6.0 - 1e-9])
        sim = simulate(arm, r, t_span=(r.t[i0], r.t[i1]), initial_state=(r.q[i0], r.v[i0]), t_eval=r.t[i0 : i1 + 1])
        errors[dt] = np.max(np.abs(sim.position_residual))
    assert errors[1e-3] < 1e-6
    assert errors[2e-3] / errors[1e-3] > 3.0  # second order: the error is the inverse's, not growth


def _plant_rates(problem, q, v, u):
    """The right-hand side of the plant, eq. (1): (q', v') = (v, M^-1 (g - k + B u))."""
    force = problem.applied_forces(q, v) - problem.dynamic_forces(q, v) + problem.input_matrix(q) @ u
    return np.concatenate([v, np.linalg.solve(problem.mass_matrix(q), force)])


def test_a_state_feedback_around_the_stable_inverse_rejects_a_perturbation(arm, arm_inverse):
    # The stable inverse as feedforward and a state feedback around its trajectory, u = u~ + K (x~ - x), with the
    # LQR gain of the plant linearised at rest (computed here by central differences of the model's terms; the
    # arm's dynamics depends on beta only, so the rest linearisation holds at both ends).  Output feedback would
    # destabilise the internal motion (servocon.track refuses it); a state feedback does not.
    from scipy.integrate import solve_ivp
    from scipy.interpolate import CubicSpline
    from scipy.linalg import solve_continuous_are

    r, f, h = arm_inverse, 2, 1e-6

    def rates(x, u):
        return _plant_rates(arm, x[:f], x[f:], u)

    rest, no_input = np.zeros(2 * f), np.zeros(1)
    A = np.column_stack(
        [(rates(rest + h * e, no_input) - rates(rest - h * e, no_input)) / (2 * h) for e in np.eye(2 * f)]
    )
    B = ((rates(rest, no_input + h) - rates(rest, no_input - h)) / (2 * h))[:, None]
    K = B.T @ solve_continuous_are(A, B, np.diag([100.0, 100.0, 1.0, 1.0]), np.eye(1))
    assert np.all(np.linalg.eigvals(A - B @ K).real < -0.5)  # measured -0.80 and -2.36
    start = np.searchsorted(r.t, -1e-9)
    reference = CubicSpline(r.t[start:], np.hstack([r.q[start:], r.v[start:]]))
    feedforward = CubicSpline(r.t[start:], r.u[start:])

    def plant(t, x, gain):
        return _plant_rates(arm, x[:f], x[f:], feedforward(t) + gain @ (reference(t) - x))

    # 0.01 rad on the passive link at the start of the maneuver: 0.005 rad of gamma.
    x0 = np.concatenate([r.q[start], r.v[start]]) + [0.0, 0.01, 0.0, 0.0]
    times = np.linspace(0.0, 10.0, 501)
    errors = {}
    for name, gain in (("open", np.zeros((1, 2 * f))), ("closed", K)):
        run = solve_ivp(plant, (0.0, 10.0), x0, t_eval=times, args=(gain,), method="DOP853", rtol=1e-9, atol=1e-11)
        gamma = (1 - END_POINT) * run.y[0] + END_POINT * run.y[1]
        errors[name] = np.abs(gamma - arm.trajectory(times)[:, 0])
    # Open loop the offset stays (the undamped plant keeps it: 3.7e-3 rad at 10 s); closed loop it decays at the
    # slowest closed-loop rate 0.80 1/s: 0.005 exp(-8) = 1.7e-6 rad by 10 s (measured 2.4e-7); 1e-4 is far from both.
    assert errors["open"][-1] > 1e-3
    assert errors["closed"][-1] < 1e-4
    assert np.max(errors["closed"]) <= 0.0051  # never beyond the initial offset


def test_auto_chooses_stable_inversion_for_unstable_internal_dynamics(arm):
    with pytest.warns(UserWarning, match="chose 'stable-inversion'"):
        r = arm.solve(formulation="auto", dt=4e-3, tolerance=1e-4, verify=False)
    assert r.provenance["formulation"] == "stable-inversion"
    assert "chose 'stable-inversion'" in r.provenance["plan"]


def test_a_maneuver_beyond_the_limit_of_eq_25_names_it(arm):
    # 180 deg in 3 s needs more swing of the passive link than Y < 0 allows.
    fast = arm.with_trajectory(RestToRest([0.0], [np.pi], duration=3.0, smoothness=4))
    with pytest.raises((ControlSingularityError, ConvergenceError), match=r"limit of eq. \(25\).*48.2 deg"):
        fast.solve(formulation="stable-inversion", dt=4e-3, tolerance=1e-4, verify=False)


def test_stable_inversion_options_are_checked(arm):
    with pytest.raises(OptionError, match="stable-inversion"):
        arm.solve(formulation="projection", pre=3.0)
    with pytest.raises(OptionError, match="tolerance"):
        arm.solve(formulation="stable-inversion", tolerance=2.0)
    with pytest.raises(OptionError, match="no method"):
        arm.solve(formulation="stable-inversion", method="bdf2")
    with pytest.raises(OptionError, match="initial state"):
        arm.solve(formulation="stable-inversion", initial_state=([0.0, 0.0], [0.0, 0.0]))
    with pytest.raises(OptionError, match="instead of t_end"):
        arm.solve(formulation="stable-inversion", t_end=10.0)


def test_a_maneuver_off_the_branch_of_equilibria_is_refused(arm, monkeypatch):
    # Where the static equilibria followed along the maneuver end (a branch that folds), there is no rest to
    # linearise at; the followed equilibria are replaced here by such a branch.
    from servocon.routes.stable_inversion import plan as stable_inversion

    plan = arm.prepare(formulation="stable-inversion", dt=4e-3)
    monkeypatch.setattr(stable_inversion, "equilibria_along_motion", lambda problem, samples: [None] * samples)
    with pytest.raises(servocon.exceptions.ModelError, match="branch of equilibria"):
        plan.run()


def test_marginal_internal_dynamics_is_refused():
    # d = 0 and P at link 2's centre (kappa = 1/3): zero dynamics on the imaginary axis, no dichotomy.
    with pytest.raises(RealizationError, match="imaginary axis"):
        servocon.load("arm").solve(formulation="stable-inversion", dt=4e-3)


# -- a linear non-minimum-phase system against the frequency-domain stable inverse ------------------------------
M1, M2, C, D, LEVER = 1.0, 2.0, 10.0, 1.0, 2.0


def lever_problem() -> ServoConstraintProblem:
    """Two masses, spring c and damper d between them, force on mass 1; output y = (1 - a) x1 + a x2, a point
    on the line through both beyond mass 2 (a = 2).  Transmission zeros: (1 - a) m2 s^2 + d s + c = 0, i.e.
    -2 s^2 + s + 10 = 0: s = 2.5 and -2 (non-minimum phase)."""
    (x1, x2), (v1, v2) = make_symbols(["x1", "x2"])
    m1, m2, c, d, a = sp.symbols("m1 m2 c d a", real=True)
    F = sp.Symbol("F", real=True)
    model = MechanicalModel.from_lagrangian(
        coordinates=[x1, x2], velocities=[v1, v2], inputs=[F],
        kinetic_energy=(m1 * v1**2 + m2 * v2**2) / 2, potential_energy=c * (x2 - x1) ** 2 / 2,
        dissipation=d * (v2 - v1) ** 2 / 2, input_forces=[F, 0],
        parameters={"m1": M1, "m2": M2, "c": C, "d": D, "a": LEVER}, name="lever",
    )  # fmt: skip
    output = [(1 - a) * x1 + a * x2]
    return ServoConstraintProblem(model, output, RestToRest([0.0], [1.0], duration=3.0, smoothness=4))


def frequency_domain_inverse(trajectory, t: np.ndarray) -> np.ndarray:
    """u(t) = IFFT(Y''(jw) / ((jw)^2 G(jw))) on the uniform grid t (long, zero-padded by the rests), with
    G(s) = H (s^2 M + s D + K)^-1 B from the matrices of the system (Devasia, Chen & Paden 1996)."""
    M = np.diag([M1, M2])
    K = C * np.array([[1.0, -1.0], [-1.0, 1.0]])
    Dm = D * np.array([[1.0, -1.0], [-1.0, 1.0]])
    B = np.array([1.0, 0.0])
    H = np.array([1 - LEVER, LEVER])
    dt = t[1] - t[0]
    acceleration = trajectory.derivatives(t, 2)[2][:, 0]
    s = 2j * np.pi * np.fft.fftfreq(t.size, dt)[1:, None, None]
    U = np.zeros(t.size, dtype=complex)
    spectrum = np.fft.fft(acceleration)
    # s^2 G(s) = H (M + D/s + K/s^2)^-1 B at every frequency but 0, as one stack of 2x2 solves (the same LAPACK
    # solve per frequency as a loop over them: the same numbers to the bit, in 0.1 s instead of ~10 s).
    B = np.broadcast_to(B[:, None], (t.size - 1, 2, 1))
    U[1:] = spectrum[1:] / (np.linalg.solve(M + Dm / s + K / s**2, B)[..., 0] @ H)
    # w = 0: the mean input is the momentum change of a rest-to-rest motion, zero (and so is the mean of y'').
    return np.fft.ifft(U).real


def test_the_linear_stable_inverse_matches_the_frequency_domain_one():
    problem = lever_problem()
    analysis = problem.analysis()
    assert analysis.internal_dynamics == "unstable"
    errors = {}
    for dt in (2e-3, 1e-3):
        r = problem.solve(formulation="stable-inversion", dt=dt, verify=False)
        assert sorted(z.real for z in r.provenance["eigenvalues_start"]) == pytest.approx([-2.0, 2.5], rel=1e-9)
        # The FFT window: 40 s of rest on either side, where exp(-2 * 40) leaves nothing to wrap around.
        window = dt * np.arange(round(-40 / dt), round(43 / dt) + 1)
        reference = frequency_domain_inverse(problem.trajectory, window)
        inside = np.searchsorted(window, r.t - 1e-9)
        errors[dt] = np.max(np.abs(r.u[:, 0] - reference[inside])) / np.max(np.abs(reference))
    # Agreement to the discretisation accuracy: second order (the trapezoidal rule), 4x per halving of dt.
    assert errors[1e-3] < 1e-5
    assert np.log2(errors[2e-3] / errors[1e-3]) == pytest.approx(2.0, abs=0.2)


# -- the built-in cart-pendulum: both sides of the centre of percussion -----------------------------------------
def centre_of_percussion(L: float) -> float:
    """a_P = J_O / (m s) of a uniform rod pivoted at one end, from the integrals over its length."""
    r, length = sp.symbols("r length", positive=True)
    inertia_per_mass = sp.integrate(r**2, (r, 0, length)) / length  # J_O / m
    centre = sp.integrate(r, (r, 0, length)) / length  # s
    return float((inertia_per_mass / centre).subs(length, L))


def test_the_cart_pendulum_is_marginal_short_of_the_centre_of_percussion_and_unstable_beyond():
    base = servocon.load("cart-pendulum")
    L, g = base.parameters["L"], base.parameters["g"]
    a_P = centre_of_percussion(L)
    assert a_P == pytest.approx(2 * L / 3)
    for fraction in (0.5, 0.95):
        assert base.with_parameters(a=fraction * a_P).analysis().internal_dynamics == "marginal"
    for fraction in (1.05, 1.35):
        analysis = base.with_parameters(a=fraction * a_P).analysis()
        assert analysis.internal_dynamics == "unstable"
        # Linearised at the hanging rest: lambda^2 = g / (a - a_P) (module docstring of the model).
        expected = np.sqrt(g / ((fraction - 1) * a_P))
        assert sorted(z.real for z in analysis.zero_dynamics_eigenvalues) == pytest.approx([-expected, expected])


def test_the_cart_pendulum_beyond_the_centre_of_percussion_is_inverted_stably_by_default():
    problem = servocon.load("cart-pendulum")  # a = 0.9 L, beyond a_P = 2L/3
    with pytest.warns(UserWarning, match="chose 'stable-inversion'"):
        r = problem.solve(dt=2e-3)
    assert r.provenance["formulation"] == "stable-inversion"
    assert r.verification.ok
    assert np.max(np.abs(r.position_residual)) < 1e-9  # the position constraint at every point, to Newton's
    # At rest at both ends to the default tolerance (1e-8 of the motion; the rod swings ~0.1 rad).
    assert np.max(np.abs(r.q[0])) < 1e-7 and np.max(np.abs(r.q[-1] - [0.5, 0.0])) < 1e-7


def test_the_figure_marks_pre_and_post_actuation_and_the_causal_failure(arm, arm_inverse):
    from servocon.routes.stable_inversion.plot import causal_until_failure, plot_stable_inversion

    causal, failure = causal_until_failure(arm, dt=4e-3)
    assert "becomes singular" in failure
    assert causal is not None and causal.t[-1] < 1.2  # it ran up to the singularity, not beyond
    fig = plot_stable_inversion(arm_inverse, causal, managed=False)
    axes = fig.axes
    shaded = [patch for patch in axes[1].patches]  # the two spans of pre- and post-actuation
    assert len(shaded) == 2
    assert shaded[0].get_x() == pytest.approx(arm_inverse.t[0]) and shaded[1].get_x() == pytest.approx(6.0, abs=1e-9)
    assert axes[1].get_ylabel() == "T [N m]"
    texts = [t.get_text() for t in axes[1].texts]
    assert any("pre-actuation" in t for t in texts) and any("post-actuation" in t for t in texts)
