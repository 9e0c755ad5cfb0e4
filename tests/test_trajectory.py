"""Rest-to-rest trajectories: eq. (26), exact derivatives, stability at high smoothness."""

import math

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from servocon import RestToRest, TrajectoryError


def _exact_polynomial(k):
    """S(s) = (2k+1) C(2k,k) * integral_0^s x^k (1-x)^k dx, exactly in rationals."""
    s, x = sp.symbols("s x")
    return s, sp.expand((2 * k + 1) * sp.binomial(2 * k, k) * sp.integrate(x**k * (1 - x) ** k, (x, 0, s)))


def test_smoothness_4_is_eq_26():
    s, S = _exact_polynomial(4)
    assert sp.expand(S - (126 * s**5 - 420 * s**6 + 540 * s**7 - 315 * s**8 + 70 * s**9)) == 0
    traj = RestToRest([0.0], [math.pi], duration=6.0, smoothness=4)
    t = np.linspace(0, 6, 61)
    r = t / 6
    expected = (126 * r**5 - 420 * r**6 + 540 * r**7 - 315 * r**8 + 70 * r**9) * math.pi
    # The monomial reference sums terms up to 540*pi ~ 1.7e3 with alternating
    # signs, so its own rounding error is ~1.7e3 * 1e-16 * (9 terms) ~ 2e-12.
    assert np.max(np.abs(traj(t)[:, 0] - expected)) < 2e-12


@pytest.mark.parametrize("k", [3, 4, 6, 10])
def test_derivatives_match_exact_polynomial(k):
    s, S = _exact_polynomial(k)
    tau, y0, y1 = 2.5, -1.0, 3.0
    traj = RestToRest([y0], [y1], duration=tau, t0=0.5, smoothness=k)
    t = np.array([0.6, 1.0, 1.7, 2.9])
    order = 2 * k + 1
    got = traj.derivatives(t, order)[:, :, 0]
    for j in range(order + 1):
        dS = sp.lambdify(s, sp.diff(S, s, j))
        exact = np.array([float(dS(sp.Rational(float(ti - 0.5) / tau).limit_denominator(10**12))) for ti in t])
        exact = (y1 - y0) * exact / tau**j + (y0 if j == 0 else 0.0)
        scale = max(1.0, np.max(np.abs(exact)))
        # Bernstein evaluation: error a few ulps of the largest term.
        assert np.max(np.abs(got[j] - exact)) <= 1e-11 * scale, j


def test_rest_outside_the_maneuver():
    traj = RestToRest([1.0, 2.0], [3.0, -1.0], duration=2.0, t0=1.0, smoothness=5)
    d = traj.derivatives([0.0, 1.0, 3.0, 10.0], 7)
    assert np.array_equal(d[0, 0], [1.0, 2.0]) and np.array_equal(d[0, 3], [3.0, -1.0])
    assert np.all(d[1:, [0, 1, 2, 3]] == 0.0)


def test_high_smoothness_is_stable():
    """k = 20 (a 10-mass chain): monomials give S(1) = 0; Bernstein gives 1."""
    traj = RestToRest([0.0], [1.0], duration=1.0, smoothness=20)
    s = np.linspace(0, 1, 2001)[1:-1]
    values = traj(s)[:, 0]
    assert abs(traj(1 - 1e-12)[0] - 1.0) < 1e-10
    assert np.all(np.diff(values) >= -1e-15)  # monotone
    # S(s) + S(1 - s) = 1 by symmetry of the Bernstein coefficients.
    assert np.max(np.abs(values + values[::-1] - 1.0)) < 1e-14


@settings(max_examples=50, deadline=None)
@given(
    k=st.integers(1, 12),
    s=st.floats(0.01, 0.99),
    y0=st.floats(-10, 10),
    dy=st.floats(0.1, 10),
)
def test_symmetry_and_range(k, s, y0, dy):
    traj = RestToRest([y0], [y0 + dy], duration=1.0, smoothness=k)
    a, b = traj(s)[0], traj(1 - s)[0]
    assert y0 - 1e-12 <= a <= y0 + dy + 1e-12
    assert abs((a - y0) + (b - y0) - dy) < 1e-12 * (1 + abs(y0) + dy)
    # S' = (2k+1) C(2k,k) s^k (1-s)^k >= 0: the motion is monotone.
    assert traj.derivatives(s, 1)[1, 0, 0] >= 0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"start": [0, 1], "end": [1], "duration": 1.0}, "equal length"),
        ({"start": [0], "end": [1], "duration": 0.0}, "positive"),
        ({"start": [0], "end": [1], "duration": 1.0, "smoothness": 0}, "smoothness"),
        ({"start": [np.nan], "end": [1], "duration": 1.0}, "finite"),
    ],
)
def test_bad_trajectories(kwargs, match):
    with pytest.raises(TrajectoryError, match=match):
        RestToRest(**kwargs)


@pytest.mark.parametrize("k", [4, 8])
def test_symbolic_form_matches_the_numeric_one(k):
    """The CasADi expressions compiled loops evaluate equal derivatives() to rounding."""
    import casadi as ca

    traj = RestToRest([0.5, -1.0], [3.0, 2.0], duration=2.0, t0=0.5, smoothness=k)
    t = ca.SX.sym("t")
    order = k + 2  # beyond k the derivatives jump at the rests: the masks are exercised
    function = ca.Function("y", [t], [ca.horzcat(*traj.symbolic(t, order))])
    times = np.concatenate([[0.0, 0.5, 1.5, 2.5, 3.0], np.linspace(0.3, 2.7, 301)])
    numeric = traj.derivatives(times, order)
    values = np.stack([np.array(function(ti)).T for ti in times], axis=1)
    # The same sums in another order: rounding of the alternating high-order weights, ~1e-15 at k = 4
    # and ~2e-14 at k = 8, relative to each derivative's peak.
    scale = np.max(np.abs(numeric), axis=(1, 2), keepdims=True)
    assert np.max(np.abs(values - numeric) / scale) < 1e-13
