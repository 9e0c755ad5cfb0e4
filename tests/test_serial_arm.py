"""The n-link arm with a passive elastic last joint: closed form against Lagrange and the paper's arm, analysis,
solution, round trip, and the cost of large n."""

import time

import numpy as np
import pytest
import sympy as sp

import servocon
from servocon import ModelError
from servocon.model.mechanical import MechanicalModel, make_symbols
from servocon.models import serial_arm
from servocon.verification.simulate import simulate

# The paper's arm (Sect. 4.1): l = 1 m, m = 2 kg, c = 1 N m/rad, kappa = 1/3; d = 0.2 as in Fig. 5 right.
PAPER = {"m": 2.0, "l": 1.0, "c": 1.0, "d": 0.2, "kappa": 1.0 / 3.0}


def _lagrangian_chain(n: int) -> MechanicalModel:
    """The same chain from its Lagrangian: centres by forward kinematics, torques by virtual work."""
    q, v = make_symbols([f"theta{i + 1}" for i in range(n)])
    m, length, c, d = sp.symbols("m l c d", real=True)
    T, joint = 0, sp.Matrix([0, 0])
    for i in range(n):
        e = sp.Matrix([sp.cos(q[i]), sp.sin(q[i])])
        velocity = (joint + length / 2 * e).jacobian(q) * sp.Matrix(v)
        T += m * velocity.dot(velocity) / 2 + m * length**2 / 12 * v[i] ** 2 / 2
        joint = joint + length * e
    u = sp.symbols([f"T{i + 1}" for i in range(n - 1)], real=True)
    relative = [q[0]] + [q[i] - q[i - 1] for i in range(1, n)]
    work = sum(u[i] * relative[i] for i in range(n - 1))  # T_i does work on the relative angle of joint i
    return MechanicalModel.from_lagrangian(
        q,
        v,
        u,
        T,
        c * (q[-1] - q[-2]) ** 2 / 2,
        d * (v[-1] - v[-2]) ** 2 / 2,
        [sp.diff(work, x) for x in q],
        parameters=serial_arm.PARAMETERS,
    )


def test_three_links_closed_form_equals_from_lagrangian():
    """Symbolically: the closed form M_ij = a_ij cos(theta_i - theta_j), k_i = sum a_ij sin(theta_i - theta_j)
    theta_j'^2, the spring-damper and B are exactly what Lagrange's equations give (~4 s, from_lagrangian)."""
    closed = serial_arm.build_model(3)
    lagrange = _lagrangian_chain(3)
    assert closed.coordinate_names == lagrange.coordinate_names and closed.input_names == ["T1", "T2"]
    for a, b in [
        (closed.mass_matrix, lagrange.mass_matrix),
        (closed.dynamic_forces, lagrange.dynamic_forces),
        (closed.applied_forces, lagrange.applied_forces),
        (closed.input_matrix, lagrange.input_matrix),
    ]:
        assert all(sp.simplify(e) == 0 for e in a - b)
    # a_ij of the docstring, n = 3: m l^2 (1/3 + links beyond i) and m l^2 (1/2 + links beyond j), i < j.
    m, length = sp.symbols("m l", real=True)
    a = serial_arm.inertia_constants(3, m, length)
    expected = [[sp.Rational(7, 3), sp.Rational(3, 2), sp.Rational(1, 2)], [0, sp.Rational(4, 3), sp.Rational(1, 2)]]
    expected += [[0, 0, sp.Rational(1, 3)]]
    for i in range(3):
        for j in range(i, 3):
            assert sp.simplify(a[i][j] - expected[i][j] * m * length**2) == 0


def test_two_links_are_the_papers_arm():
    """n = 2 with the paper's data is the arm of Sect. 4.1 (eq. 22, 23) -- the same M, k, g, B, output and Y at
    random states (both exact formulas: agreement to rounding, 1e-12 relative)."""
    arm = servocon.load("arm", d=PAPER["d"])
    ours = servocon.load("serial-arm", n=2, **PAPER)
    assert ours.output_names == ["gamma"] and ours.model.input_names == ["T1"]
    rng = np.random.default_rng(7)
    for _ in range(10):
        q, v = rng.uniform(-np.pi, np.pi, 2), rng.standard_normal(2)
        for name in ("mass_matrix", "input_matrix", "output", "output_jacobian", "decoupling_matrix"):
            assert np.allclose(getattr(ours, name)(q), getattr(arm, name)(q), rtol=1e-12, atol=1e-12), name
        for name in ("dynamic_forces", "applied_forces"):
            assert np.allclose(getattr(ours, name)(q, v), getattr(arm, name)(q, v), rtol=1e-12, atol=1e-12), name
    # ... and so the same zero dynamics: -0.9 +- 2.86j (test_solve), from (m l^2/12) x'' + 1.5 (d x' + c x) = 0.
    za, zo = arm.analyze().zero_dynamics_eigenvalues, ours.analyze().zero_dynamics_eigenvalues
    assert np.allclose(_sorted(zo), _sorted(za), rtol=1e-8)


def _sorted(eigenvalues):
    """By imaginary, then real part (np.sort_complex orders -3 +- 7j by the rounding of the real parts)."""
    return np.array(sorted(np.asarray(eigenvalues, dtype=complex), key=lambda z: (round(z.imag, 9), z.real)))


def _zero_dynamics_roots(parameters):
    """(a_nn - rho a_(n-1,n)) x'' + (1 + rho) (d x' + c x) = 0, a_nn = m l^2/3, a_(n-1,n) = m l^2/2 (docstring)."""
    m, length, c, d, kappa = (parameters[k] for k in ("m", "l", "c", "d", "kappa"))
    rho = kappa / (1 - kappa)
    inertia = m * length**2 / 3 - rho * m * length**2 / 2
    return _sorted(np.roots([inertia, (1 + rho) * d, (1 + rho) * c]))


@pytest.mark.parametrize("n", [2, 5, 10])
def test_analysis_orthogonal_index_3_stable(n):
    problem = servocon.load("serial-arm", n=n)
    a = problem.analyze()
    assert (a.f, a.m, a.p, a.realization) == (n, n - 1, n - 1, "orthogonal")
    assert a.index == 3 and not a.flat and a.flatness_order is None
    assert a.internal_dynamics_dim == 2 and a.internal_dynamics == "stable"
    # -3 +- 7.14j for the defaults, whatever n: the passive link about the pivot held still by the outputs.
    # Generalized eigenvalues of a well-scaled pencil: ~1e-13 relative (1e-8 leaves margin).
    assert np.allclose(_sorted(a.zero_dynamics_eigenvalues), _zero_dynamics_roots(problem.parameters), rtol=1e-8)
    assert np.allclose(_zero_dynamics_roots(problem.parameters), [-3 - 7.1414284j, -3 + 7.1414284j], rtol=1e-7)


def test_kappa_moves_the_zero_dynamics_and_beyond_two_fifths_is_non_minimum_phase():
    """kappa = 1/3 (P at the centre of the last link): -18 +- 6j; kappa = 0.45 > 2/5: the effective inertia of the
    passive link is negative, one real zero in the right half plane."""
    for kappa, stability in [(1.0 / 3.0, "stable"), (0.45, "unstable")]:
        problem = servocon.load("serial-arm", n=5, kappa=kappa)
        a = problem.analyze()
        assert (a.p, a.index, a.internal_dynamics_dim, a.internal_dynamics) == (4, 3, 2, stability)
        expected = _zero_dynamics_roots(problem.parameters)
        assert np.allclose(_sorted(a.zero_dynamics_eigenvalues), expected, rtol=1e-8)
    assert np.allclose(_zero_dynamics_roots({**serial_arm.PARAMETERS, "kappa": 1 / 3}), [-18 - 6j, -18 + 6j])


def test_decoupling_matrix_singular_where_the_effective_inertia_vanishes():
    """det Y is proportional to 1/3 - (rho/2) cos(beta) (docstring), whatever the other links do: for P at the end
    point (kappa = 1/2, rho = 1) Y is singular at beta = arccos(2/3) = 48 deg, as for the paper's arm (eq. 25),
    and det Y changes sign there; kappa = 0 keeps sigma_min(Y) away from 0 at every beta."""
    rng = np.random.default_rng(5)
    end_point, joint = servocon.load("serial-arm", n=5, kappa=0.5), servocon.load("serial-arm", n=5)
    for _ in range(3):
        q = rng.uniform(-np.pi, np.pi, 5)
        dets = []
        for beta in (np.arccos(2 / 3) - 0.1, np.arccos(2 / 3), np.arccos(2 / 3) + 0.1):
            q[4] = q[3] + beta
            Y = end_point.decoupling_matrix(q)
            dets.append(np.linalg.det(Y))
            s = np.linalg.svd(joint.decoupling_matrix(q), compute_uv=False)
            assert s[-1] > 1e-3 * s[0]  # measured sigma_min / sigma_max = 0.017 ... 0.035
        # det Y ~ 10 at 0.1 rad from the root (sigma_max(Y) ~ 25 1/(kg m^2)); at it rounding leaves <= 3.5e-14.
        assert dets[0] < 0 < dets[2] and abs(dets[1]) < 1e-12 * (abs(dets[0]) + abs(dets[2]))


@pytest.fixture(scope="module")
def five_links():
    problem = servocon.load("serial-arm", n=5)
    return problem, problem.solve(formulation="projection", method="bdf2", dt=1e-3)


def test_five_links_follow_the_outputs_and_the_passive_link_settles(five_links):
    problem, r = five_links
    # The outputs are position constraints of the index-3 system: exact to rounding (measured 7e-21 rad).
    assert np.max(np.abs(r.position_residual)) < 1e-10
    end = np.argmin(np.abs(r.t - 3.0))
    assert r.t[end] == pytest.approx(3.0)
    assert np.allclose(r.q[end:, :4], np.pi / 2, atol=1e-12)
    beta = r.q[:, 4] - r.q[:, 3]
    # The passive joint swings during the maneuver (measured 0.20 rad) ...
    assert 0.05 < np.max(np.abs(beta[r.t <= 3.0])) < 0.5
    # ... and afterwards decays like exp(-3 t) (zero dynamics -3 +- 7.14j): from [3, 3.5] s to [4.5, 5] s by
    # exp(-4.5) = 0.011 (measured 0.0152 -> 0.0002 rad, ratio 0.013); bound 0.02.
    early, late = (r.t >= 3.0) & (r.t < 3.5), r.t >= 4.5
    assert np.max(np.abs(beta[late])) < 0.02 * np.max(np.abs(beta[early]))
    assert np.max(np.abs(r.v[late, 4])) < 0.02 * np.max(np.abs(r.v[early, 4]))
    # The torques that hold the actuated links still against the swinging link decay with it (measured 3.8e-3
    # N m in [4.5, 5] s of 17.9 N m peak).
    assert np.max(np.abs(r.u[late])) < 1e-3 * np.max(np.abs(r.u))


def test_five_links_round_trip(five_links):
    """Forward simulation (DOP853, rtol 1e-10) of the BDF2 feedforward reproduces the outputs up to BDF2's global
    error in the internal dynamics, which the inputs carry: O(dt^2), measured 9.2e-6 rad during the maneuver and
    1.9e-5 rad up to 5 s at dt = 1 ms (3.7e-5, 7.6e-5 at 2 ms, 2.3e-6, 4.7e-6 at 0.5 ms: ratio 4.0 per halving).
    Bounds 2x, and the ratio checks that the discrepancy is the discretisation error, not a model error."""
    problem, r = five_links
    sim = simulate(problem, r)
    during = r.t <= 3.0
    error = np.max(np.abs(sim.position_residual))
    assert np.max(np.abs(sim.position_residual[during])) < 2e-5
    assert error < 4e-5
    coarse = problem.solve(formulation="projection", method="bdf2", dt=2e-3)
    ratio = np.max(np.abs(simulate(problem, coarse).position_residual)) / error
    assert 3.5 < ratio < 4.5


def _kinetic_energy_by_kinematics(theta, omega, m, length):
    """1/2 sum (m |v_C|^2 + J_C omega^2) with the centre velocities summed link by link (numpy)."""
    T, joint_velocity = 0.0, np.zeros(2)
    for a, w in zip(theta, omega, strict=True):
        perp = np.array([-np.sin(a), np.cos(a)])
        centre_velocity = joint_velocity + length / 2 * w * perp
        T += m * centre_velocity @ centre_velocity / 2 + m * length**2 / 24 * w**2
        joint_velocity = joint_velocity + length * w * perp
    return T


def test_forty_links_construction_and_limits():
    """The largest arm: built in well under a few seconds (printed, not asserted), 40 coordinates, 39 inputs,
    and its M gives the kinetic energy of the chain computed link by link (agreement to rounding: 1e-12)."""
    start = time.perf_counter()
    model = serial_arm.build_model(40)
    built = time.perf_counter()
    problem = serial_arm.build(40)  # ... with the outputs, H, h and the CasADi compile
    compiled = time.perf_counter()
    print(f"\nserial-arm n = 40: build_model {built - start:.3f} s, build(40) {compiled - built:.3f} s (with compile)")
    assert (model.n_coordinates, model.n_inputs) == (40, 39)
    assert (problem.n_coordinates, problem.n_inputs, len(problem.output_names)) == (40, 39, 39)
    assert model.input_names[-1] == "T39" and problem.output_names[-1] == "gamma"
    rng = np.random.default_rng(3)
    par = problem.parameters
    for _ in range(3):
        q, v = rng.uniform(-np.pi, np.pi, 40), rng.standard_normal(40)
        T = v @ problem.mass_matrix(q) @ v / 2
        assert T == pytest.approx(_kinetic_energy_by_kinematics(q, v, par["m"], par["l"]), rel=1e-12)
    # B: T_i on link i, its reaction on link i - 1, nothing on the passive link 40.
    B = problem.input_matrix(np.zeros(40))
    assert np.array_equal(B, np.eye(40, 39) - np.eye(40, 39, 1)) and not B[-1].any()
    for n in (1, 41):
        with pytest.raises(ModelError, match=r"n = 2 \.\.\. 40 links.*got n = " + str(n)):
            servocon.load("serial-arm", n=n)


@pytest.mark.slow
def test_forty_links_analysis():
    """n = 40 (~10 s single-threaded BLAS, much longer with oversubscribed threads): still orthogonal, index 3,
    the same stable zero dynamics."""
    a = servocon.load("serial-arm", n=40).analyze()
    assert (a.p, a.index, a.internal_dynamics_dim, a.internal_dynamics) == (39, 3, 2, "stable")
    assert np.allclose(_sorted(a.zero_dynamics_eigenvalues), _zero_dynamics_roots(serial_arm.PARAMETERS))
