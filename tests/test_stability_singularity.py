"""Zero dynamics on the right branch of equilibria, and control singularities (Y -> 0) refused by every route.

The test model is a cart (mass mc, coordinate x, force F) carrying a pendulum (angle phi from the downward
vertical) of mass m whose centre of mass is at distance s from the pivot and whose inertia about the pivot
is J_O; the output is the horizontal position y = x + a sin(phi) of the point at distance a along it.

Closed form of the zero dynamics at the hanging rest (phi = 0, u = 0), linearised.  The equations of motion
are (mc + m) x'' + m s phi'' = F and m s x'' + J_O phi'' + m g s phi = 0 (F does not enter the pendulum's
equation).  Holding the output at rest, y = x + a phi = const, gives x'' = -a phi''; the pendulum's equation
becomes (J_O - m s a) phi'' + m g s phi = 0, so the zero-dynamics eigenvalues are lambda = +-sqrt(lambda^2)
with

    lambda^2 = -m g s / (J_O - m s a) = -g s / (J_O / m - s a).

Short of the centre of percussion a_P = J_O / (m s) it is a pair +-i omega (marginal); beyond it a real pair
(unstable, non-minimum phase); at a = a_P, Y = H M^-1 B vanishes at rest.  Point bob (s = L, J_O = m L^2):
a_P = L; uniform rod (s = L/2, J_O = m L^2 / 3): a_P = 2 L / 3.
"""

import warnings

import numpy as np
import pytest
import sympy as sp

import servocon
from servocon import MechanicalModel, RestToRest, ServoConstraintProblem
from servocon.analysis.initial import nearest_equilibrium
from servocon.analysis.singularity import (
    check_along,
    decoupling_rank,
    decoupling_singular_values,
    mass_matrix_rank,
    numerical_rank,
)
from servocon.exceptions import ControlSingularityError, ServoconWarning
from servocon.model.mechanical import make_symbols

PARAMETERS = {"mc": 1.0, "m": 0.5, "L": 1.0, "g": 9.81}


def cart_pendulum(geometry: str, a: float, nominal=None, end: float = 1.0, duration: float = 2.0):
    """The cart-pendulum above from its Lagrangian; ``a`` as a fraction of L (a parameter, so that
    with_parameters sweeps it without recompiling)."""
    (x, phi), (vx, vphi) = make_symbols(["x", "phi"])
    mc, m, L, g, F, alpha = sp.symbols("mc m L g F alpha", real=True)
    s = L if geometry == "bob" else L / 2
    inertia_about_centre = 0 if geometry == "bob" else m * L**2 / 12
    xc, zc = x + s * sp.sin(phi), -s * sp.cos(phi)  # centre of mass, z upwards
    vxc, vzc = vx + s * sp.cos(phi) * vphi, s * sp.sin(phi) * vphi
    kinetic = mc * vx**2 / 2 + m * (vxc**2 + vzc**2) / 2 + inertia_about_centre * vphi**2 / 2
    model = MechanicalModel.from_lagrangian(
        [x, phi],
        [vx, vphi],
        [F],
        kinetic_energy=kinetic,
        potential_energy=m * g * zc,
        input_forces=[F, 0],
        parameters={**PARAMETERS, "alpha": a},
        nominal_configuration=nominal,
        name=f"cart-{geometry}",
    )
    del xc
    return ServoConstraintProblem(model, [x + alpha * L * sp.sin(phi)], RestToRest([0.0], [end], duration=duration))


def closed_form_lambda_squared(geometry: str, a: float) -> float:
    L, g = PARAMETERS["L"], PARAMETERS["g"]
    s, J_over_m = (L, L**2) if geometry == "bob" else (L / 2, L**2 / 3)
    return -g * s / (J_over_m - s * a * L)


CENTRE_OF_PERCUSSION = {"bob": 1.0, "rod": 2.0 / 3.0}  # a_P / L
SWEEP = {"bob": [0.1, 0.3, 0.5, 0.7, 0.9, 1.1, 1.3, 1.5], "rod": [0.1, 0.3, 0.5, 0.6, 0.75, 0.9, 1.2]}


@pytest.mark.parametrize("geometry", ["bob", "rod"])
def test_verdicts_on_both_sides_of_the_centre_of_percussion(geometry):
    """Marginal short of a_P, unstable beyond; eigenvalues as the closed form (module docstring); the rest
    configuration is the hanging one.  The default nominal configuration (0, 0) is the start that led the
    old direct Newton search to phi = 59 pi (inverted) at a = 0.3 L."""
    base = cart_pendulum(geometry, 0.1)
    for a in SWEEP[geometry]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ServoconWarning)
            analysis = base.with_parameters(alpha=a).analyze()
        lam2 = closed_form_lambda_squared(geometry, a)
        expected = np.sort_complex(np.array([-1, 1]) * np.sqrt(complex(lam2)))
        eig = np.sort_complex(np.array(analysis.zero_dynamics_eigenvalues))
        assert analysis.internal_dynamics == ("marginal" if a < CENTRE_OF_PERCUSSION[geometry] else "unstable"), a
        # The generalized eigenvalues of a 5 x 5 pencil with exact AD entries: a few ulps times its
        # condition (measured <= 3e-15 relative); 1e-10 is far below any modelling or branch error.
        assert np.allclose(eig, expected, rtol=1e-10, atol=0), (a, eig, expected)
        # The hanging rest, reported as found: phi at rounding of 0 (not 59 pi), x = y_rest, F = 0.
        q_rest = np.array(analysis.rest_configuration)
        assert abs(q_rest[1]) < 1e-12 and q_rest[0] == pytest.approx(1.0, abs=1e-12), a
        assert analysis.rest_inputs == [pytest.approx(0.0, abs=1e-12)]
        # p = 1 decided by a clear gap (the scaled singular value against rounding), recorded for the user.
        assert analysis.p == 1 and analysis.rank_gaps["Y"] > 1e10


def test_the_59_pi_branch_is_not_used():
    """From the configuration a plain Gauss-Newton search for Phi(q) = y~ reaches, a plain Newton search for
    the rest lands on an inverted equilibrium, phi = 59 pi (the old verdict "unstable +-3.744"); the analysis
    follows the equilibria along the motion instead and linearises at the hanging rest."""
    problem = cart_pendulum("bob", 0.3)
    q_guess = problem.configuration_for_output([1.0])  # the old search's start (from the nominal (0, 0))
    q_far, _ = nearest_equilibrium(problem, np.array([1.0]), q_guess)
    assert q_far[1] == pytest.approx(59 * np.pi, abs=1e-9)
    analysis = problem.analyze()
    assert analysis.internal_dynamics == "marginal"
    assert abs(analysis.rest_configuration[1]) < 1e-9  # hanging: phi = 0, not 59 pi
    omega = np.sqrt(PARAMETERS["g"] / (0.7 * PARAMETERS["L"]))  # 3.7436: g / (L - a)
    assert np.allclose(sorted(z.imag for z in analysis.zero_dynamics_eigenvalues), [-omega, omega], rtol=1e-10)


def _swing_after_the_maneuver(problem, rest_angle):
    """Amplitude, angular frequency (from upward zero crossings, linearly interpolated) and mean over whole
    periods of phi - rest_angle after the maneuver, from the computed motion."""
    r = problem.solve(formulation="ode", method="radau", dt=4e-3, t_end=10.0, compiled=False)
    after = r.t >= problem.trajectory.t_end
    t, phi = r.t[after], r.q[after, 1] - rest_angle
    up = np.nonzero((phi[:-1] < 0) & (phi[1:] >= 0))[0]
    crossings = t[up] - phi[up] * (t[up + 1] - t[up]) / (phi[up + 1] - phi[up])
    omega = 2 * np.pi * (len(crossings) - 1) / (crossings[-1] - crossings[0])
    i0, i1 = np.searchsorted(t, crossings[[0, -1]])
    return np.max(np.abs(phi)), omega, np.mean(phi[i0:i1])


def test_the_motion_ends_swinging_about_the_reported_rest_at_the_zero_dynamics_frequency():
    """Independent of the linearisation: after the maneuver (output held at rest) the computed motion swings
    about the reported rest, phi = 0, at omega(A) = omega_0 (1 - c A^2) for amplitude A.  Two amplitudes
    (A, A/2) extrapolate to omega_0 = (4 omega(A/2) - omega(A)) / 3, the closed form sqrt(g / (L - a))."""
    base = cart_pendulum("bob", 0.3)
    rest = base.analyze().rest_configuration[1]
    swings = [
        _swing_after_the_maneuver(base.with_trajectory(RestToRest([0.0], [end], 2.0)), rest) for end in (0.05, 0.025)
    ]
    (A1, w1, mean1), (A2, w2, _) = swings
    assert 0.01 < A2 < A1 < 0.05  # it swings, in the nearly linear range
    expected = np.sqrt(PARAMETERS["g"] / (0.7 * PARAMETERS["L"]))
    # The frequency shift is quadratic in the amplitude: halving A quarters it (measured ratio 3.999).
    assert (w1 - expected) / (w2 - expected) == pytest.approx((A1 / A2) ** 2, rel=0.02)
    # Extrapolated: the remainder is O(A^4) ~ 1e-8 (measured 2.5e-8), Radau IIA's phase error (omega dt)^5
    # ~ 1e-9 per step, crossings interpolated to ~(omega dt)^2 / 8 of a step; 1e-6 bounds them all.
    assert (4 * w2 - w1) / 3 == pytest.approx(expected, rel=1e-6)
    assert abs(mean1) < 1e-3 * A1  # centred on the reported rest (measured 2.6e-9 rad against A = 0.036)


def test_scaled_ranks_see_a_vanishing_1x1_Y_and_ignore_units():
    """Y of the bob output at rest is 1e-16: rank 1 relative to itself, rank 0 against its factors.  A heavy
    and a light coordinate (1e6 and 1e-4) is not a singular mass matrix, and rescaling an input does not
    change rank Y."""
    problem = cart_pendulum("bob", 1.0)
    q = np.zeros(2)
    M, _, _, B = problem._dynamics(q)
    H = problem.output_jacobian(q)
    Y = problem.decoupling_matrix(q)
    assert abs(Y[0, 0]) < 1e-15 and numerical_rank(Y) == 1  # the old, relative test
    rank, gap = decoupling_rank(H, M, B)
    assert rank == 0 and gap > 1e12  # decided by a clear gap: 1 against ~1e-17
    assert decoupling_rank(H, M, 1e8 * B)[0] == 0
    # Away from rest, an input in other units (x 1e8) or an output in other units (x 1e-5) gives the same
    # scaled singular values, to rounding.
    q = [0.0, 0.3]
    M, _, _, B = problem._dynamics(q)
    H = problem.output_jacobian(q)
    reference = decoupling_singular_values(H, M, B).singular_values
    assert reference[0] > 1e-3
    assert decoupling_singular_values(1e-5 * H, M, 1e8 * B).singular_values == pytest.approx(reference, rel=1e-12)
    assert mass_matrix_rank(np.diag([1e6, 1e-4])) == 2 and numerical_rank(np.diag([1e6, 1e-4])) == 1
    assert mass_matrix_rank(np.array([[1.0, 1.0], [1.0, 1.0]])) == 1


def test_bob_output_singular_at_rest_is_warned_and_refused_by_every_route():
    """a = L: Y = m L (L - a cos^2 phi) / det M vanishes at phi = 0, where the motion starts and ends.  The
    analysis warns; every route refuses before integrating, naming t = 0 and the fix.  None is solvable:
    at rest the inputs do not act on the output at all (Y = 0), so the index and the inputs' formula of
    every formulation (13), (15), (18) and the derivative array break down there."""
    problem = cart_pendulum("bob", 1.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        analysis = problem.analyze()
    assert any("control singularity at rest at the start" in w for w in analysis.warnings)
    assert any("control singularity at rest" in str(w.message) for w in caught if w.category is ServoconWarning)
    assert analysis.p_range == (0, 1) and analysis.rank_gaps["Y at start"] > 1e12
    routes = [
        {"formulation": "ode", "method": "radau"},
        {"formulation": "ode", "method": "cvodes"},
        {"formulation": "ode", "method": "euler"},
        {"formulation": "projection", "method": "euler"},
        {"formulation": "projection", "method": "radau"},
        {"formulation": "coordinates", "method": "bdf2", "compiled": False},
        {"formulation": "reduced"},
    ]
    for route in routes:
        with pytest.raises(ControlSingularityError, match=r"singular at t = 0 s.*Choose another output point"):
            problem.solve(**route)
    # A 3 s maneuver, on which Radau IIA used to return F up to 312 N (a spike: (mc + m) max|y~''| = 1.6 N
    # is the scale of this motion) with residuals <= 4e-9: the residuals cannot tell, so the start is refused.
    slower = problem.with_trajectory(RestToRest([0.0], [1.0], duration=3.0))
    for method in ("radau", "cvodes"):
        with pytest.raises(ControlSingularityError, match=r"singular at t = 0 s"):
            slower.solve(formulation="ode", method=method)


def test_arm_control_singularity_along_the_motion_by_every_route():
    """kappa = 0.5: the unstable internal dynamics carries the elbow to the 48 deg limit where Y -> 0, at
    t ~ 1.15 s; every route names it (compiled loop -> Python loop, Python loop, Radau, CVODES, reduced)."""
    arm = servocon.load("arm", kappa=0.5)
    with pytest.raises(ControlSingularityError, match=r"Y = H M\^-1 B becomes singular at t = 1\.14\d+ s"):
        arm.solve()
    routes = [
        {"compiled": False},
        {"formulation": "ode", "method": "radau"},
        {"formulation": "ode", "method": "cvodes"},
        {"formulation": "reduced"},
    ]
    for route in routes:
        with pytest.raises(ControlSingularityError, match=r"becomes singular at t = 1\.1[45]\d* s") as info:
            arm.solve(**route)
        assert "choose another output point" in str(info.value)


def _synthetic(values):
    """Stacks H, M, B along a grid for which Y = H M^-1 B = values (M = I, B = e1, H = [y, 1])."""
    N = len(values)
    H = np.stack([np.array([[y, 1.0]]) for y in values])
    return H, np.broadcast_to(np.eye(2), (N, 2, 2)), np.broadcast_to(np.array([[1.0], [0.0]]), (N, 2, 1))


@pytest.mark.parametrize(
    "shape, singular",
    [
        (lambda t: t - 0.5005, True),  # a simple zero between two samples: sign change
        (lambda t: 50 * (t - 0.5005) ** 2, True),  # a double zero no sample hits (Y ~ sin^2 phi of a bob)
        (lambda t: 50 * (t - 0.5005) ** 2 - 1e-6, True),  # two zeros between the same two samples, both > 0
        (lambda t: 50 * (t - 0.5005) ** 2 + 0.05, False),  # a minimum well above zero
        (lambda t: 1.0 + t, False),
    ],
)
def test_singularity_between_samples_is_found(shape, singular):
    problem = cart_pendulum("bob", 0.3)
    t = np.linspace(0.0, 1.0, 1001)
    H, M, B = _synthetic(shape(t))
    Q = np.zeros((len(t), 2))
    if singular:
        with pytest.raises(ControlSingularityError, match=r"singular at t = 0\.50\d* s"):
            check_along(problem, t, Q, H, M, B, p=1)
    else:
        check_along(problem, t, Q, H, M, B, p=1)


def _scaled_decoupling(H, M, B):
    """The scaled Y of every row as the compiled post-processing evaluates it (servocon.results.along)."""
    import casadi as ca

    from servocon.results.along import accelerations_and_decoupling

    h, m, b = (ca.SX.sym(name, *x.shape[1:]) for name, x in (("H", H), ("M", M), ("B", B)))
    function = ca.Function("Y", [h, m, b], [accelerations_and_decoupling(m, ca.DM.zeros(m.shape[0]), h, b)[1]])
    return np.array([np.array(function(*rows)) for rows in zip(H, M, B, strict=True)])


@pytest.mark.parametrize(
    "shape",
    [
        lambda t: t - 0.5005,
        lambda t: 50 * (t - 0.5005) ** 2,
        lambda t: 50 * (t - 0.5005) ** 2 - 1e-6,
        lambda t: 50 * (t - 0.5005) ** 2 + 0.05,
        lambda t: 1.0 + t,
        lambda t: np.where(np.abs(t - 0.3) < 1e-9, 0.0, t - 0.3),  # exactly singular at a sample
    ],
)
def test_the_screened_check_along_a_motion_decides_and_reports_as_the_exact_one(shape):
    """With the scaled Y of the compiled call, check_along measures the rows far from singular in closed form
    and the others as before: the same rows are flagged, with the same message."""
    problem = cart_pendulum("bob", 0.3)
    t = np.linspace(0.0, 1.0, 1001)
    H, M, B = _synthetic(shape(t))
    Q = np.zeros((len(t), 2))
    outcomes = []
    for decoupling in (None, _scaled_decoupling(H, M, B)):
        try:
            check_along(problem, t, Q, H, M, B, p=1, decoupling=decoupling)
            outcomes.append(None)
        except ControlSingularityError as error:
            outcomes.append(str(error))
    assert outcomes[0] == outcomes[1]


def test_a_nominal_configuration_on_the_inverted_branch_is_followed_there():
    """The rest is the equilibrium connected to the nominal configuration: started near the top (phi = 3),
    the continuation ends at the inverted rest phi = pi (reported as found, not wrapped), where the zero
    dynamics is the closed form with gravity reversed: lambda^2 = +g s / (J_O / m - s a), unstable."""
    problem = cart_pendulum("bob", 0.3, nominal=[0.0, 3.0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ServoconWarning)
        analysis = problem.analyze()
    assert analysis.rest_configuration[1] == pytest.approx(np.pi, abs=1e-12)
    lam = np.sqrt(-closed_form_lambda_squared("bob", 0.3))  # sqrt(g / (L - a)), now real
    assert analysis.internal_dynamics == "unstable"
    # Same 5 x 5 pencil as above: rounding of a few ulps (measured ~1e-16).
    assert np.allclose(sorted(z.real for z in analysis.zero_dynamics_eigenvalues), [-lam, lam], rtol=1e-10)
