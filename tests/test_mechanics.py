"""MechanicalModel.from_mechanics: the cart double pendulum of sympy.physics.mechanics (Lagrange's and Kane's
method) is the same model as its Lagrangian written out by hand, and it analyzes and solves."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from sympy.physics import mechanics as me

import servocon
from servocon import MechanicalModel, ModelError
from servocon.model.mechanics import plain_symbols

ROOT = Path(__file__).resolve().parents[1]


def _example():
    spec = importlib.util.spec_from_file_location("cart_double_pendulum", ROOT / "examples" / "cart_double_pendulum.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


EXAMPLE = _example()

# The same system by hand: bob 1 at (x + l1 sin(phi1), -l1 cos(phi1)), bob 2 l2 further along phi2.
HAND = {
    "kinetic_energy": "mc*x_dot**2/2"
    " + m1*((x_dot + l1*cos(phi1)*phi1_dot)**2 + (l1*sin(phi1)*phi1_dot)**2)/2"
    " + m2*((x_dot + l1*cos(phi1)*phi1_dot + l2*cos(phi2)*phi2_dot)**2"
    " + (l1*sin(phi1)*phi1_dot + l2*sin(phi2)*phi2_dot)**2)/2",
    "potential_energy": "-m1*g*l1*cos(phi1) - m2*g*(l1*cos(phi1) + l2*cos(phi2))",
    "dissipation": "d1*phi1_dot**2/2 + d2*(phi2_dot - phi1_dot)**2/2",
    "input_forces": ["F", 0, 0],
}


@pytest.fixture(scope="module")
def by_hand() -> servocon.ServoConstraintProblem:
    model = MechanicalModel.from_lagrangian(
        ["x", "phi1", "phi2"],
        ["x_dot", "phi1_dot", "phi2_dot"],
        ["F"],
        parameters=EXAMPLE.PARAMETERS,
        name="by hand",
        **HAND,
    )
    trajectory = servocon.RestToRest([0.0], [1.0], duration=2.0, smoothness=4)
    return servocon.ServoConstraintProblem(model, ["x"], trajectory, output_names=["y_x"])


@pytest.fixture(scope="module", params=["lagrange", "kane"])
def by_mechanics(request) -> servocon.ServoConstraintProblem:
    return EXAMPLE.build_problem(request.param)


def test_the_equations_of_motion_agree_with_the_lagrangian_at_random_states(by_mechanics, by_hand):
    assert by_mechanics.model.coordinate_names == ["x", "phi1", "phi2"]
    assert [s.name for s in by_mechanics.model.velocities] == ["x_dot", "phi1_dot", "phi2_dot"]
    assert by_mechanics.model.input_names == ["F"]
    rng = np.random.default_rng(16)
    for _ in range(20):
        q, v = rng.uniform(-3, 3, 3), rng.uniform(-5, 5, 3)
        M, M_hand = by_mechanics.mass_matrix(q), by_hand.mass_matrix(q)
        forcing = by_mechanics.applied_forces(q, v) - by_mechanics.dynamic_forces(q, v)
        forcing_hand = by_hand.applied_forces(q, v) - by_hand.dynamic_forces(q, v)
        # 1e-12 relative: two derivations of the same expressions, evaluated in double precision (terms ~1e2).
        np.testing.assert_allclose(M, M_hand, rtol=0, atol=1e-12 * np.abs(M_hand).max())
        np.testing.assert_allclose(forcing, forcing_hand, rtol=0, atol=1e-12 * np.abs(forcing_hand).max())
        # The split of the forcing is Lagrange's too: k holds the terms quadratic in v (centrifugal, Coriolis).
        k_hand = by_hand.dynamic_forces(q, v)
        np.testing.assert_allclose(by_mechanics.dynamic_forces(q, v), k_hand, rtol=0, atol=1e-12 * np.abs(k_hand).max())
        np.testing.assert_array_equal(by_mechanics.input_matrix(q), by_hand.input_matrix(q))


def test_the_cart_double_pendulum_analyzes_and_solves_as_its_lagrangian(by_mechanics, by_hand):
    analysis, expected = by_mechanics.analyze(), by_hand.analyze()
    # x is collocated with F: Y = (M^-1)_xx > 0, orthogonal, index 3; the damped double pendulum is the
    # internal dynamics (4 states, stable).
    assert (analysis.realization, analysis.index, analysis.internal_dynamics_dim) == ("orthogonal", 3, 4)
    assert analysis.internal_dynamics == "stable"
    for field in ("p", "realization", "index", "flat", "internal_dynamics_dim", "internal_dynamics"):
        assert getattr(analysis, field) == getattr(expected, field), field
    # 1e-8: generalized eigenvalues of the same pencil built from two derivations.
    np.testing.assert_allclose(
        np.sort_complex(analysis.zero_dynamics_eigenvalues),
        np.sort_complex(expected.zero_dynamics_eigenvalues),
        rtol=1e-8,
    )
    result, reference = by_mechanics.solve(method="bdf3"), by_hand.solve(method="bdf3")
    assert result.verification.ok
    # 1e-10 of the peak force: the same scheme on equations equal to rounding (1e-12 above), amplified by the
    # Newton solves of 3000 steps.
    scale = np.abs(reference.u).max()
    np.testing.assert_allclose(result.u, reference.u, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(result.q, reference.q, rtol=0, atol=1e-10)


def test_units_and_parameters_pass_through(by_mechanics):
    assert by_mechanics.model.units["F"] == "N" and by_mechanics.model.units["phi1"] == "rad"
    assert by_mechanics.parameters == EXAMPLE.PARAMETERS
    assert all(s.is_real for s in by_mechanics.model.parameters)  # positive=True symbols became servocon's real ones


def test_plain_symbols_replaces_dynamicsymbols_and_their_derivatives():
    x, phi = me.dynamicsymbols("x phi")
    L = sp.Symbol("L", positive=True)
    expression = plain_symbols(x + L * sp.sin(phi) * phi.diff())
    x_, phi_, phi_dot, L_ = (sp.Symbol(n, real=True) for n in ("x", "phi", "phi_dot", "L"))
    assert expression == x_ + L_ * sp.sin(phi_) * phi_dot
    assert plain_symbols([x, phi]) == [x_, phi_]
    with pytest.raises(ModelError, match="derivative .* of order 2"):
        plain_symbols(x.diff(me.dynamicsymbols._t, 2))


def test_text_is_never_evaluated(tmp_path):
    """Text given to plain_symbols or as an input stays text: sp.Matrix would have sympified (eval'd) it."""
    sentinel = tmp_path / "sentinel"
    hostile = f"__import__('os').system('touch {sentinel}')"
    with pytest.raises(ModelError, match="takes sympy expressions, got str"):
        plain_symbols([hostile])
    method, _ = _pendulum_on_cart()
    method.form_lagranges_equations()
    # The name becomes a Symbol of that name, absent from the forcing, whose real input F is then undeclared.
    with pytest.raises(ModelError, match="contains unknown symbols F"):
        MechanicalModel.from_mechanics(method, inputs=[hostile], parameters={"m": 1, "L": 1, "g": 9.81})
    assert not sentinel.exists()


def _pendulum_on_cart(force_term=None):
    """A one-input cart pendulum by Lagrange's method, with the force ``force_term(F)`` on the cart."""
    x, phi = me.dynamicsymbols("x phi")
    F = me.dynamicsymbols("F")
    m, L, g = sp.symbols("m L g", positive=True)
    N = me.ReferenceFrame("N")
    O = me.Point("O")
    O.set_vel(N, 0)
    C = O.locatenew("C", x * N.x)
    C.set_vel(N, x.diff() * N.x)
    A = N.orientnew("A", "Axis", [phi, N.z])
    P = C.locatenew("P", -L * A.y)
    P.v2pt_theory(C, N, A)
    cart, bob = me.Particle("cart", C, m), me.Particle("bob", P, m)
    bob.potential_energy = -m * g * L * sp.cos(phi)
    force = F if force_term is None else force_term(F)
    method = me.LagrangesMethod(me.Lagrangian(N, cart, bob), [x, phi], forcelist=[(C, force * N.x)], frame=N)
    return method, F


def test_from_mechanics_refuses_what_eq_1_cannot_hold():
    method, F = _pendulum_on_cart()
    with pytest.raises(ModelError, match=r"not been formed yet: call form_lagranges_equations\(\) first"):
        MechanicalModel.from_mechanics(method, inputs=[F], parameters={"m": 1, "L": 1, "g": 9.81})
    method.form_lagranges_equations()
    model = MechanicalModel.from_mechanics(method, inputs=[F], parameters={"m": 1, "L": 1, "g": 9.81})
    assert model.n_coordinates == 2 and model.input_matrix == sp.Matrix([1, 0])
    with pytest.raises(ModelError, match="unknown symbols g"):
        MechanicalModel.from_mechanics(method, inputs=[F], parameters={"m": 1, "L": 1})
    with pytest.raises(ModelError, match="LagrangesMethod or KanesMethod, got str"):
        MechanicalModel.from_mechanics("M q'' = F", inputs=[F])
    nonlinear, G = _pendulum_on_cart(lambda F: F**3)
    nonlinear.form_lagranges_equations()
    with pytest.raises(ModelError, match="not linear in the inputs"):
        MechanicalModel.from_mechanics(nonlinear, inputs=[G], parameters={"m": 1, "L": 1, "g": 9.81})
    timed, H = _pendulum_on_cart(lambda F: F + sp.sin(me.dynamicsymbols._t))
    timed.form_lagranges_equations()
    with pytest.raises(ModelError, match="depends on the time t explicitly"):
        MechanicalModel.from_mechanics(timed, inputs=[H], parameters={"m": 1, "L": 1, "g": 9.81})


def test_kane_speeds_must_be_the_coordinate_derivatives():
    q = me.dynamicsymbols("q")
    u = me.dynamicsymbols("u")
    F = me.dynamicsymbols("F")
    m = sp.Symbol("m", positive=True)
    N = me.ReferenceFrame("N")
    O = me.Point("O")
    P = O.locatenew("P", q * N.x)
    P.set_vel(N, u * N.x)
    method = me.KanesMethod(N, q_ind=[q], u_ind=[u], kd_eqs=[q.diff() - 2 * u])
    method.kanes_equations([me.Particle("p", P, m)], [(P, F * N.x)])
    with pytest.raises(ModelError, match=r"generalized speeds equal to the coordinate derivatives"):
        MechanicalModel.from_mechanics(method, inputs=[F], parameters={"m": 1})


@pytest.mark.parametrize(
    "kinetic, parameters, eigenvalue",
    [
        ("m1*x1_dot**2/2 + m2*x2_dot**2/2", {"m1": 1.0, "m2": -2.0}, "-2"),  # a negative mass
        ("m1*x1_dot*x2_dot", {"m1": 1.0}, "-1"),  # indefinite: M = [[0, 1], [1, 0]], eigenvalues -1 and 1
    ],
)
def test_a_kinetic_energy_that_is_not_positive_definite_is_named_with_its_eigenvalue(kinetic, parameters, eigenvalue):
    from servocon.model.mechanical import make_symbols

    (x1, x2), (v1, v2) = make_symbols(["x1", "x2"])
    F = sp.Symbol("F", real=True)
    with pytest.raises(ModelError, match=rf"kinetic energy is not positive definite.*eigenvalue {eigenvalue} "):
        MechanicalModel.from_lagrangian(
            [x1, x2], [v1, v2], [F], kinetic_energy=kinetic, potential_energy="(x2 - x1)**2",
            input_forces=[F, 0], parameters=parameters,
        )  # fmt: skip
