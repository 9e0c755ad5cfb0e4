"""Classification of the paper's case studies and the numbers the paper states."""

import warnings

import numpy as np
import pytest
from scipy.optimize import brentq

import servocon
from servocon.exceptions import ServoconWarning


@pytest.mark.parametrize(
    "name, params, realization, p, index, flat, order, dim, stability",
    [
        # Sect. 4.1: orthogonal, non-flat, index 3, internal dynamics theta2 (2 states).
        ("arm", {}, "orthogonal", 1, 3, False, None, 2, "marginal"),
        ("arm", {"d": 0.2}, "orthogonal", 1, 3, False, None, 2, "stable"),
        ("arm", {"kappa": 0.5}, "orthogonal", 1, 3, False, None, 2, "unstable"),
        # Sect. 4.2: mixed, flat of order 4 (index 5), damping changes nothing.
        ("crane2d", {}, "mixed", 1, 5, True, 4, 0, "none"),
        ("crane2d", {"ds": 50, "dl": 50}, "mixed", 1, 5, True, 4, 0, "none"),
        # Sect. 4.3: tangential, flat r = 4 without damping, 1-dim stable internal dynamics with.
        ("two-mass", {}, "tangential", 0, 5, True, 4, 0, "none"),
        ("two-mass", {"d": 10}, "tangential", 0, 4, False, None, 1, "stable"),
        # Sect. 5: three-mass chain, flat r = 6.
        ("three-mass", {}, "tangential", 0, 7, True, 6, 0, "none"),
    ],
)
def test_case_study_classification(name, params, realization, p, index, flat, order, dim, stability):
    a = servocon.load(name, **params).analyze()
    assert (a.realization, a.p, a.index, a.flat, a.flatness_order) == (realization, p, index, flat, order)
    assert (a.internal_dynamics_dim, a.internal_dynamics) == (dim, stability)
    assert a.p_symbolic == p
    if flat:
        assert a.index == a.flatness_order + 1  # Sect. 3.4: r = i - 1
    else:
        assert len(a.zero_dynamics_eigenvalues) == dim


def test_two_mass_zero_dynamics_is_minus_c_over_d():
    """Damped two-mass: d x1' + c x1 = ..., one eigenvalue -c/d."""
    a = servocon.load("two-mass", d=10.0, c=10.0).analyze()
    assert a.zero_dynamics_eigenvalues == [pytest.approx(-1.0)]
    a = servocon.load("two-mass", d=4.0).analyze()
    assert a.zero_dynamics_eigenvalues == [pytest.approx(-2.5)]


def test_non_minimum_phase_warns():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a = servocon.load("arm", kappa=0.5).analyze()
    assert any(issubclass(w.category, ServoconWarning) and "non-minimum phase" in str(w.message) for w in caught)
    # Real pair +-lambda: a saddle.
    eig = np.array(a.zero_dynamics_eigenvalues)
    assert np.allclose(eig.imag, 0) and np.isclose(eig.real.max(), -eig.real.min())


def _arm_Y(kappa, beta):
    return servocon.load("arm", kappa=kappa).decoupling_matrix([0.0, beta])[0, 0]


def test_eq_25_closed_form():
    """6 det(M) Y = m l^2 (2(1 - kappa) - 3 kappa cos(beta)) for identical homogeneous links."""
    m, l = 2.0, 1.0
    problem = servocon.load("arm")
    for kappa in (0.2, 1 / 3, 0.5, 0.8):
        for beta in np.linspace(-np.pi, np.pi, 13):
            q = [0.3, 0.3 + beta]
            detM = np.linalg.det(problem.mass_matrix(q))
            expected = m * l**2 * (2 * (1 - kappa) - 3 * kappa * np.cos(beta)) / (6 * detM)
            assert _arm_Y(kappa, beta) == pytest.approx(expected, rel=1e-12, abs=1e-14)


def test_48_degree_limit():
    """kappa = 0.5: Y < 0 for |beta| below ~48 deg (cos beta = 2/3); kappa = 1/3: Y > 0 everywhere."""
    beta0 = brentq(lambda b: _arm_Y(0.5, b), 0.1, 1.5)
    assert np.degrees(beta0) == pytest.approx(np.degrees(np.arccos(2 / 3)), abs=1e-9)
    assert 48.0 < np.degrees(beta0) < 48.5
    assert all(_arm_Y(0.5, b) < 0 for b in np.radians(np.linspace(-48, 48, 25)))
    assert all(_arm_Y(0.5, b) > 0 for b in np.radians([49, 90, 180, -49, -120]))
    assert all(_arm_Y(1 / 3, b) > 0 for b in np.linspace(-np.pi, np.pi, 73))


# 10^3 Y printed in eq. (29) for l = 3 m and theta = -10, 0, 10 deg.
EQ_29 = {
    -10: [[-0.26681, 15.36501], [1.51316, -87.13928]],
    0: [[0.0, 0.0], [0.0, -90.90909]],
    10: [[-0.26681, -15.36501], [-1.51316, -87.13928]],
}


@pytest.mark.parametrize("theta", [-10, 0, 10])
def test_eq_29_magnitudes_and_rank(theta):
    crane = servocon.load("crane2d")
    Y = 1e3 * crane.decoupling_matrix([0.0, 3.0, np.radians(theta)])
    # Printed to five decimals: agreement to half a unit in the last digit.
    assert np.abs(np.abs(Y) - np.abs(EQ_29[theta])).max() < 5e-6
    assert servocon.analysis.singularity.numerical_rank(Y) == 1
    assert abs(np.linalg.det(Y)) < 1e-10 * np.abs(Y).max() ** 2


def test_eq_29_sign_convention():
    """servocon counts F towards +x and Mw positive when hoisting.

    With that convention the Mw column has the printed signs; the printed F
    column corresponds to F counted towards -x.  Both inputs flipped, or Mw
    counted positive when paying out (the printed B of eq. 27), do not give
    the printed signs.
    """
    crane = servocon.load("crane2d")
    flip_F = np.diag([-1.0, 1.0])
    for theta, printed in EQ_29.items():
        Y = 1e3 * crane.decoupling_matrix([0.0, 3.0, np.radians(theta)])
        assert np.allclose(Y @ flip_F, printed, atol=5e-6)
        if theta != 0:
            assert not np.allclose(Y, printed, atol=5e-6)
            assert not np.allclose(Y @ np.diag([-1.0, -1.0]), printed, atol=5e-6)
            assert not np.allclose(Y @ np.diag([1.0, -1.0]), printed, atol=5e-6)


def test_rank_of_Y_along_the_crane_maneuver_is_one():
    a = servocon.load("crane2d").analyze()
    assert a.p_range == (1, 1)


def test_analysis_serialises():
    import json

    data = json.loads(servocon.load("two-mass", d=10).analyze().to_json())
    for key in (
        "f",
        "m",
        "p",
        "realization",
        "index",
        "flat",
        "flatness_order",
        "internal_dynamics_dim",
        "internal_dynamics",
    ):
        assert key in data
    assert data["zero_dynamics_eigenvalues"] == [[pytest.approx(-1.0), 0.0]]
    text = str(servocon.load("crane2d").analyze())
    assert "mixed" in text and "flatness order r" in text
