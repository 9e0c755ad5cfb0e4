"""The elastic-joint arm (Spong's reduced model): hand-derived matrices, analysis, flat solution, round trip."""

import numpy as np
import pytest
import sympy as sp

import servocon
from servocon import ModelError
from servocon.verification.simulate import simulate


def _equal(a, b):
    return all(sp.simplify(e) == 0 for e in sp.Matrix(a) - sp.Matrix(b))


def _sym(*names):
    return sp.symbols(names, real=True)


M_, L_, JM_, K_, D_, G_ = _sym("m", "l", "Jm", "k", "d", "g")


def test_single_link_matrices_by_hand():
    """n = 1: a rod about its end (m l^2/3) and a rotor, joined by a spring-damper; gravity on the rod."""
    model = servocon.load("flexible-joint", n=1).model
    th, ph, w, wp = _sym("theta1", "phi1", "theta1_dot", "phi1_dot")
    joint = K_ * (ph - th) + D_ * (wp - w)
    assert model.coordinate_names == ["theta1", "phi1"] and model.input_names == ["tau1"]
    assert _equal(model.mass_matrix, sp.diag(M_ * L_**2 / 3, JM_))
    assert _equal(model.dynamic_forces, [0, 0])
    assert _equal(model.applied_forces, [-M_ * G_ * L_ / 2 * sp.cos(th) + joint, -joint])
    assert _equal(model.input_matrix, [[0], [1]])
    assert model.nominal_configuration == pytest.approx((-np.pi / 2, -np.pi / 2))  # hanging, spring relaxed


def test_two_links_matrices_by_hand():
    """n = 2, relative joint angle theta2: the textbook double pendulum of rods, block diagonal with Jm I."""
    problem = servocon.load("flexible-joint", n=2)
    model = problem.model
    th1, th2, ph1, ph2 = _sym("theta1", "theta2", "phi1", "phi2")
    w1, w2, wp1, wp2 = _sym("theta1_dot", "theta2_dot", "phi1_dot", "phi2_dot")
    J, s = M_ * L_**2 / 12, L_ / 2
    D11 = 2 * J + M_ * s**2 + M_ * (L_**2 + s**2 + 2 * L_ * s * sp.cos(th2))
    D12 = J + M_ * (s**2 + L_ * s * sp.cos(th2))
    D22 = J + M_ * s**2
    M = sp.zeros(4, 4)
    M[:2, :2] = [[D11, D12], [D12, D22]]
    M[2, 2] = M[3, 3] = JM_
    h = M_ * L_ * s * sp.sin(th2)
    c = [-h * (2 * w1 * w2 + w2**2), h * w1**2, 0, 0]
    G1 = M_ * G_ * s * sp.cos(th1) + M_ * G_ * (L_ * sp.cos(th1) + s * sp.cos(th1 + th2))
    G2 = M_ * G_ * s * sp.cos(th1 + th2)
    j1 = K_ * (ph1 - th1) + D_ * (wp1 - w1)
    j2 = K_ * (ph2 - th2) + D_ * (wp2 - w2)
    assert _equal(model.mass_matrix, M)
    assert _equal(model.dynamic_forces, c)
    assert _equal(model.applied_forces, [-G1 + j1, -G2 + j2, -j1, -j2])
    assert _equal(model.input_matrix, [[0, 0], [0, 0], [1, 0], [0, 1]])
    assert _equal(problem.output_jacobian_symbolic, [[1, 0, 0, 0], [0, 1, 0, 0]])
    assert problem.output_names == ["y_theta1", "y_theta2"]
    tip = servocon.load("flexible-joint", n=2, endpoint=1)
    x = L_ * sp.cos(th1) + L_ * sp.cos(th1 + th2)
    y = L_ * sp.sin(th1) + L_ * sp.sin(th1 + th2)
    assert _equal(tip.output_function, [x, y]) and tip.output_names == ["x", "y"]


def test_three_links_energy_against_direct_kinematics():
    """n = 3: 1/2 v^T M v equals T from differentiated centre positions, and -dV/dq from the centre heights,
    at random states (numerically: a symbolic simplify of n = 3 takes ~5 s). Both sides are exact formulas,
    so they agree to rounding (~1e-15 relative)."""
    problem = servocon.load("flexible-joint", n=3, k=500.0)
    model = problem.model
    assert problem.parameters == {"m": 1.0, "l": 0.5, "Jm": 0.05, "k": 500.0, "d": 0.0, "g": 9.81}
    q, v = sp.Matrix(model.coordinates), sp.Matrix(model.velocities)
    th, w = q[:3, 0], v[:3, 0]
    T, V, tip, alpha, omega = 0, 0, sp.Matrix([0, 0]), 0, 0
    for i in range(3):
        alpha, omega = alpha + th[i], omega + w[i]
        centre = tip + L_ / 2 * sp.Matrix([sp.cos(alpha), sp.sin(alpha)])
        velocity = centre.jacobian(q) * v
        T += M_ * velocity.dot(velocity) / 2 + M_ * L_**2 / 24 * omega**2
        V += M_ * G_ * centre[1]
        tip = tip + L_ * sp.Matrix([sp.cos(alpha), sp.sin(alpha)])
    T += JM_ * sum(x**2 for x in v[3:]) / 2
    V += K_ * sum((q[3 + i] - q[i]) ** 2 for i in range(3)) / 2
    args = [*q, *v, M_, L_, JM_, K_, G_]
    direct_T = sp.lambdify(args, T)
    direct_force = sp.lambdify(args, -sp.Matrix([V]).jacobian(q).T)
    model_T = sp.lambdify(args, (v.T * model.mass_matrix * v)[0] / 2)
    model_force = sp.lambdify(args, model.applied_forces.subs(D_, 0))
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = [*rng.uniform(-np.pi, np.pi, 6), *rng.standard_normal(6), *rng.uniform(0.5, 2.0, 5)]
        assert model_T(*x) == pytest.approx(direct_T(*x), rel=1e-12)
        assert np.allclose(model_force(*x), direct_force(*x), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "n, endpoint, parameters",
    [(1, 0, {}), (2, 0, {}), (3, 0, {}), (3, 0, {"k": 500.0}), (2, 1, {}), (2, 1, {"k": 1e4})],
    ids=["n1", "n2", "n3", "n3-k500", "tip", "tip-k1e4"],
)
def test_analysis_tangential_flat_order_4(n, endpoint, parameters):
    """Y = [H_theta, 0] diag(D^-1, Jm^-1 I) [0; I] = 0; phi from the link equations, tau from the motor ones.
    Stiffer joints change nothing structurally (and the default maneuvers keep the analysis' Gauss-Newton
    consistency test away from the identically-zero outputs where it stagnates for large k)."""
    a = servocon.load("flexible-joint", n=n, endpoint=endpoint, **parameters).analyze()
    assert (a.f, a.m, a.p, a.realization) == (2 * n, n, 0, "tangential")
    assert a.flat and a.flatness_order == 4 and a.index == 5
    assert a.internal_dynamics_dim == 0 and a.internal_dynamics == "none"


def test_analysis_with_joint_damping():
    """d > 0: the link equations D theta'' + c + G = k delta + d delta' (delta = phi - theta) are now an ODE for
    delta, not an algebraic equation: one internal state per joint, delta' = -(k/d) delta + ..., so n
    zero-dynamics eigenvalues -k/d (= -100 here), stable, not flat.  tau = Jm (theta'' + delta'') + k delta
    + d delta' needs delta'' = (D theta''' + ... - k delta')/d, i.e. y~''' (not y~''''): tau' needs y~^(4),
    index 4, one less than without damping."""
    a = servocon.load("flexible-joint", n=2, d=1.0).analyze()
    assert (a.p, a.realization) == (0, "tangential")
    assert not a.flat and a.flatness_order is None and a.index == 4
    assert a.internal_dynamics_dim == 2 and a.internal_dynamics == "stable"
    assert np.allclose(a.zero_dynamics_eigenvalues, [-100.0, -100.0], rtol=1e-8)


def _single_link_flat_solution(problem, t):
    """Flat parametrisation of n = 1, derived here with sympy from the two equations of motion (d = 0):
    J theta'' + m g (l/2) cos(theta) = k (phi - theta),  Jm phi'' + k (phi - theta) = tau,  J = m l^2/3."""
    time = sp.Symbol("t", real=True)
    theta = sp.Function("theta")(time)
    m, l, Jm, k, g = (problem.parameters[name] for name in ("m", "l", "Jm", "k", "g"))
    phi = theta + (m * l**2 / 3 * theta.diff(time, 2) + m * g * l / 2 * sp.cos(theta)) / k
    tau = Jm * phi.diff(time, 2) + k * (phi - theta)
    jets = sp.symbols("s0:5", real=True)
    plain = {theta.diff(time, j): jets[j] for j in range(4, 0, -1)} | {theta: jets[0]}
    f = sp.lambdify(jets, [e.subs(plain) for e in (phi, phi.diff(time), tau)])
    s = problem.trajectory.derivatives(t, 4)[:, :, 0]
    phi_t, phi_dot, tau_t = (np.broadcast_to(x, t.shape) for x in f(*s))
    return s[0], s[1], phi_t, phi_dot, tau_t


def test_single_link_radau_against_closed_form():
    problem = servocon.load("flexible-joint", n=1)
    r = problem.solve(formulation="projection", method="radau", dt=1e-3)
    theta, theta_dot, phi, phi_dot, tau = _single_link_flat_solution(problem, r.t)
    # Positions are fixed algebraically by y~, y~'' in the index-3 system: exact to rounding (measured 8e-15).
    assert np.max(np.abs(r.q - np.column_stack([theta, phi]))) < 1e-12
    # Velocities: measured 1.7e-10 rad/s.
    assert np.max(np.abs(r.v - np.column_stack([theta_dot, phi_dot]))) < 5e-10
    # Inputs: Radau IIA on an index-3 system is of order s - 1 = 2 in the algebraic inputs (Hairer & Wanner II,
    # VII.4).  The kinks of tau at 0 and 3 s (y~^(5) jumps) do not dominate because the 1 ms grid has nodes
    # on them (measured 1.5e-8 N m there; with dt = 0.7 ms the step across 3 s gives 6.4e-7, the O(dt) kink
    # error).  Measured max |error| 7.5e-7, 2.1e-7, 6.2e-8 N m at dt = 4, 2, 1 ms (slope 1.8, maximum inside
    # the maneuver at t ~ 2 s), i.e. 2.5e-8 relative to max|tau| = m g l/2 = 2.45 N m; bound 3x.
    assert np.max(np.abs(r.u[:, 0] - tau)) < 8e-8 * np.max(np.abs(tau))
    # At rest after the maneuver: horizontal, spring deflected by the gravity torque.
    after = r.t >= 3.0
    G = problem.parameters["m"] * problem.parameters["g"] * problem.parameters["l"] / 2
    assert np.allclose(r.q[after, 1], G / problem.parameters["k"], atol=1e-12)
    assert np.allclose(r.u[after, 0], G, rtol=1e-7)


def test_two_links_default_solve_static_end_and_round_trip():
    problem = servocon.load("flexible-joint", n=2)
    r = problem.solve()
    # With defaults this flat problem gets formulation 'auto' -> the flat parametrisation (21), pointwise.
    assert r.provenance["formulation"] == "flat"
    par = problem.parameters
    m, g, l, k = par["m"], par["g"], par["l"], par["k"]
    # Link 1 horizontal, link 2 raised by 30 deg: gravity torques about joint 1 (centres at l/2 and
    # l + l/2 cos 30) and about joint 2 (l/2 cos 30).
    c = np.cos(np.pi / 6)
    G = np.array([m * g * (l / 2 + l + l / 2 * c), m * g * l / 2 * c])
    theta_end = np.array([0.0, np.pi / 6])
    end = np.argmin(np.abs(r.t - 3.0))
    assert r.t[end] == pytest.approx(3.0)
    # Pointwise Newton on the flat parametrisation with y~' ... y~'''' = 0 at t = tau: exact to rounding.
    assert np.allclose(r.q[end], [*theta_end, *(theta_end + G / k)], rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(r.v[end])) < 1e-12
    assert np.allclose(r.u[r.t >= 3.0], G, rtol=1e-12)
    # ... and at the start hanging straight down: no gravity torque, springs relaxed.
    assert np.allclose(r.q[0], [-np.pi / 2, 0.0, -np.pi / 2, 0.0], atol=1e-12)
    assert np.max(np.abs(r.u[0])) < 1e-12
    # Forward simulation (DOP853, rtol 1e-10, atol 1e-12) with the inputs of the 1 ms grid interpolated by a
    # cubic spline.  During the maneuver: measured 9.7e-12 rad output error (and in q); bound 5x.
    sim = simulate(problem, r)
    during = r.t <= 3.0
    assert np.max(np.abs(sim.position_residual[during])) < 5e-11
    assert np.max(np.abs(sim.q - r.q)[during]) < 5e-11
    # Afterwards the open-loop arm, held in the raised pose by constant torques, is unstable (linearised
    # eigenvalue +3.13 1/s: link 2 above the horizontal), and the spline's error at the kink of tau at 3 s
    # (tau only C^0 there, y~^(5) jumps) grows to a measured 9.2e-8 at 4.5 s; bound ~3x.
    assert np.max(np.abs(sim.position_residual)) < 3e-7


def test_end_point_maneuver_stays_on_its_elbow_branch():
    """End point from (0, -sqrt(3) l) to (sqrt(3) l, 0): elbow bent by +60 deg at both ends."""
    problem = servocon.load("flexible-joint", n=2, endpoint=1)
    r = problem.solve()
    assert np.allclose(r.q[0, :2], [-2 * np.pi / 3, np.pi / 3], atol=1e-12)
    assert np.allclose(r.q[-1, :2], [-np.pi / 6, np.pi / 3], atol=1e-12)
    elbow = r.q[:, 1]
    # The elbow bends most where the straight path passes nearest the shoulder, at the distance
    # sqrt(3) l / sqrt(2) = 2 l cos(beta/2) (l = 0.5 m): beta = 2 arccos(sqrt(3) / (2 sqrt(2))) = 104.5 deg.
    assert np.max(elbow) == pytest.approx(2 * np.arccos(np.sqrt(3) / (2 * np.sqrt(2))), rel=1e-6)
    # At rest at the end: holding torques of links at -30 deg (link 1) and +30 deg (link 2, absolute).
    par = problem.parameters
    m, g, l = par["m"], par["g"], par["l"]
    c = np.cos(np.pi / 6)
    assert np.allclose(r.u[-1], [m * g * (l / 2 * c + l * c + l / 2 * c), m * g * l / 2 * c], rtol=1e-10)


@pytest.mark.parametrize(
    "structure, message",
    [
        ({"n": 3, "endpoint": 1}, r"end-point output \(endpoint=1\).*needs exactly n = 2 links.*got n = 3"),
        ({"n": 1, "endpoint": 1}, r"needs exactly n = 2 links.*got n = 1"),
        ({"n": 0}, r"needs n >= 1 links, got n = 0"),
        ({"endpoint": 2}, r"endpoint must be 0 .* or 1 .*got endpoint = 2"),
    ],
)
def test_bad_structure(structure, message):
    with pytest.raises(ModelError, match=message):
        servocon.load("flexible-joint", **structure)
