"""A double pendulum driven at the shoulder, written twice: in its two angles and as two point masses held by
two rods (passive constraints).  The same system in two coordinate sets gives the same analysis, the same torque
and, in the Cartesian form, rod forces that statics predicts."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import sympy as sp

from servocon import MechanicalModel, RestToRest, ServoConstraintProblem, make_symbols

PARAMETERS = {"m1": 1.0, "m2": 0.7, "L1": 0.8, "L2": 0.5, "g": 9.81}
M1, M2, L1, L2, G = sp.symbols("m1 m2 L1 L2 g", real=True)
MANEUVER = RestToRest([0.0], [1.0], duration=2.0, smoothness=6)  # the shoulder angle, rad


def minimal_problem() -> ServoConstraintProblem:
    """Shoulder angle ``a`` and the second rod's angle ``b``, both from the downward vertical."""
    (a, b), (va, vb) = make_symbols(["a", "b"])
    x1, y1 = L1 * sp.sin(a), -L1 * sp.cos(a)
    x2, y2 = x1 + L2 * sp.sin(b), y1 - L2 * sp.cos(b)

    def speed(e):
        return sp.diff(e, a) * va + sp.diff(e, b) * vb

    T = M1 * (speed(x1) ** 2 + speed(y1) ** 2) / 2 + M2 * (speed(x2) ** 2 + speed(y2) ** 2) / 2
    model = MechanicalModel.from_lagrangian(
        [a, b], [va, vb], ["tau"], T, M1 * G * y1 + M2 * G * y2, 0, ["tau", 0], parameters=PARAMETERS, name="minimal"
    )
    return ServoConstraintProblem(model, [a], MANEUVER, output_names=["angle"], default_t_end=3.0)


def cartesian_problem() -> ServoConstraintProblem:
    """The masses at ``(p1x, p1y)`` and ``(p2x, p2y)``; the shoulder torque does the virtual work
    ``tau d(atan2(p1x, -p1y))``; the rods are the constraints (their reactions: the rod forces in N)."""
    q, v = make_symbols(["p1x", "p1y", "p2x", "p2y"])
    p1x, p1y, p2x, p2y = q
    angle = sp.atan2(p1x, -p1y)
    tau = sp.Symbol("tau", real=True)
    model = MechanicalModel.from_lagrangian(
        q,
        v,
        [tau],
        M1 * (v[0] ** 2 + v[1] ** 2) / 2 + M2 * (v[2] ** 2 + v[3] ** 2) / 2,
        M1 * G * p1y + M2 * G * p2y,
        0,
        [sp.diff(angle, c) * tau for c in q],
        parameters=PARAMETERS,
        nominal_configuration=[0.0, -0.8, 0.0, -1.3],
        name="cartesian",
        constraints={"rod1": sp.sqrt(p1x**2 + p1y**2) - L1, "rod2": sp.sqrt((p2x - p1x) ** 2 + (p2y - p1y) ** 2) - L2},
    )
    return ServoConstraintProblem(model, [angle], MANEUVER, output_names=["angle"], default_t_end=3.0)


@pytest.fixture(scope="module")
def problems():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the marginally stable internal dynamics warns in both forms
        return minimal_problem(), cartesian_problem()


def test_both_coordinate_sets_have_the_same_analysis(problems):
    minimal, cartesian = (p.analyze() for p in problems)
    for field in ("f", "m", "p", "realization", "index", "flat", "internal_dynamics_dim"):
        assert getattr(cartesian, field) == getattr(minimal, field), field
    assert (cartesian.f, cartesian.p, cartesian.realization, cartesian.internal_dynamics_dim) == (2, 1, "orthogonal", 2)
    # With the shoulder held, the second rod swings as a pendulum of length L2: +-i sqrt(g / L2), closed form.
    expected = math.sqrt(PARAMETERS["g"] / PARAMETERS["L2"])
    for analysis in (minimal, cartesian):
        assert sorted(np.imag(analysis.zero_dynamics_eigenvalues)) == pytest.approx([-expected, expected], rel=1e-12)
        assert np.max(np.abs(np.real(analysis.zero_dynamics_eigenvalues))) <= 1e-12 * expected


def test_the_torque_agrees_and_the_rods_carry_the_static_loads_at_rest(problems):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minimal, cartesian = (p.solve(formulation="projection", method="bdf4", dt=1e-3) for p in problems)
    assert minimal.verification.ok and cartesian.verification.ok
    # Both BDF4 at dt = 1 ms on a smoothness-6 maneuver (order 4 kept): each is ~1e-9 from the exact torque, so
    # the two coordinate sets agree to far better than 1e-7 (the bound the minimal-coordinate comparison uses).
    assert np.max(np.abs(cartesian.u - minimal.u)) <= 1e-7 * np.max(np.abs(minimal.u))
    assert list(cartesian.reaction_names) == ["rod1", "rod2"]
    # At rest hanging down, the lower rod holds m2 g and the upper one (m1 + m2) g (statics; 1e-9: Newton's
    # tolerance on the consistent start).
    m1, m2, g = PARAMETERS["m1"], PARAMETERS["m2"], PARAMETERS["g"]
    np.testing.assert_allclose(cartesian.reactions[0], [(m1 + m2) * g, m2 * g], rtol=1e-9)
