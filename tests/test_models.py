"""The built-in models, derived from their Lagrangians, against hand-derived matrices."""

import numpy as np
import pytest
import sympy as sp

import servocon


def _equal(a, b):
    return all(sp.simplify(e) == 0 for e in sp.Matrix(a) - sp.Matrix(b))


def _sym(*names):
    return sp.symbols(names, real=True)


def test_arm_matches_eq_22():
    model = servocon.load("arm").model
    th1, th2, w1, w2 = _sym("theta1", "theta2", "theta1_dot", "theta2_dot")
    l1, m1, m2, s1, s2, J1, J2, c, d = _sym("l1", "m1", "m2", "s1", "s2", "JC1", "JC2", "c", "d")
    beta = th2 - th1
    M = [[J1 + m1 * s1**2 + m2 * l1**2, m2 * s2 * l1 * sp.cos(beta)], [m2 * s2 * l1 * sp.cos(beta), J2 + m2 * s2**2]]
    k = [-m2 * s2 * l1 * w2**2 * sp.sin(beta), m2 * s2 * l1 * w1**2 * sp.sin(beta)]
    g = [c * beta + d * (w2 - w1), -c * beta - d * (w2 - w1)]
    assert _equal(model.mass_matrix, M)
    assert _equal(model.dynamic_forces, k)
    assert _equal(model.applied_forces, g)
    assert _equal(model.input_matrix, [[1], [0]])


def test_crane_matches_corrected_eq_27_and_28():
    """Eq. (27) with a dimensionally consistent k, derived by hand from T = ..."""
    problem = servocon.load("crane2d")
    model = problem.model
    xT, l, th, vT, vl, w = _sym("xT", "l", "theta", "xT_dot", "l_dot", "theta_dot")
    mT, mL, JW, rW, g0, ds, dl = _sym("mT", "mL", "JW", "rW", "g", "ds", "dl")
    mW = JW / rW**2
    M = [
        [mT + mL, mL * sp.sin(th), mL * l * sp.cos(th)],
        [mL * sp.sin(th), mL + mW, 0],
        [mL * l * sp.cos(th), 0, mL * l**2],
    ]
    k = [2 * mL * vl * w * sp.cos(th) - mL * l * w**2 * sp.sin(th), -mL * l * w**2, 2 * mL * l * vl * w]
    g = [-ds * vT, -dl * vl + mL * g0 * sp.cos(th), -mL * g0 * l * sp.sin(th)]
    B = [[1, 0], [0, -1 / rW], [0, 0]]  # Mw counted positive when hoisting
    assert _equal(model.mass_matrix, M)
    assert _equal(model.dynamic_forces, k)
    assert _equal(model.applied_forces, g)
    assert _equal(model.input_matrix, B)
    H = [[1, sp.sin(th), l * sp.cos(th)], [0, sp.cos(th), -l * sp.sin(th)]]
    h = [2 * vl * w * sp.cos(th) - l * w**2 * sp.sin(th), -2 * vl * w * sp.sin(th) - l * w**2 * sp.cos(th)]
    assert _equal(problem.output_jacobian_symbolic, H)
    assert _equal(problem.output_bias_symbolic, h)


def test_two_mass_matches_eq_30():
    model = servocon.load("two-mass").model
    x1, x2, v1, v2 = _sym("x1", "x2", "x1_dot", "x2_dot")
    m1, m2, c, d, l0 = _sym("m1", "m2", "c", "d", "l0")
    spring = c * (x2 - x1 - l0) + d * (v2 - v1)
    assert _equal(model.mass_matrix, sp.diag(m1, m2))
    assert _equal(model.dynamic_forces, [0, 0])
    assert _equal(model.applied_forces, [spring, -spring])
    assert _equal(model.input_matrix, [[1], [0]])


def test_three_mass_chain():
    model = servocon.load("three-mass").model
    x1, x2, x3 = _sym("x1", "x2", "x3")
    c1, c2, l0 = _sym("c1", "c2", "l0")
    f1, f2 = c1 * (x2 - x1 - l0), c2 * (x3 - x2 - l0)
    g = sp.Matrix([f1, f2 - f1, -f2]).subs({s: 0 for s in _sym("d1", "d2")})
    assert _equal(model.applied_forces.subs({s: 0 for s in _sym("d1", "d2")}), g)
    assert model.coordinate_names == ["x1", "x2", "x3"] and model.input_names == ["F"]


@pytest.mark.parametrize(
    "name, coordinates, inputs, parameters",
    [
        ("arm", ["theta1", "theta2"], ["T"], {"kappa", "c", "d"}),
        ("crane2d", ["xT", "l", "theta"], ["F", "Mw"], {"ds", "dl"}),
        ("two-mass", ["x1", "x2"], ["F"], {"c", "d"}),
        ("three-mass", ["x1", "x2", "x3"], ["F"], set()),
    ],
)
def test_names_and_defaults(name, coordinates, inputs, parameters):
    problem = servocon.load(name)
    assert problem.model.coordinate_names == coordinates
    assert problem.model.input_names == inputs
    assert parameters <= set(problem.parameters)


def test_paper_data_defaults():
    assert servocon.load("crane2d").parameters == {
        "mT": 10.0,
        "mL": 100.0,
        "JW": 0.1,
        "rW": 0.1,
        "g": 9.81,
        "ds": 0.0,
        "dl": 0.0,
    }
    two = servocon.load("two-mass").parameters
    assert (two["m1"], two["m2"], two["c"], two["l0"], two["d"]) == (1.0, 2.0, 10.0, 0.5, 0.0)
    arm = servocon.load("arm").parameters
    assert arm["kappa"] == pytest.approx(1 / 3) and arm["JC2"] == pytest.approx(2.0 / 12)


def test_parameter_override_reuses_compiled_functions():
    base = servocon.load("arm")
    changed = servocon.load("arm", kappa=0.5)
    assert changed.compiled is base.compiled
    assert changed.parameters["kappa"] == 0.5 and base.parameters["kappa"] == pytest.approx(1 / 3)
    # Y depends on kappa: (1 - kappa)/3 - kappa/2 numerator at beta = 0 (eq. 25)
    assert np.sign(changed.decoupling_matrix([0, 0])[0, 0]) == -1
    assert np.sign(base.decoupling_matrix([0, 0])[0, 0]) == 1


def test_from_matrices_matches_from_lagrangian():
    """The two construction routes give the same model (two-mass)."""
    q, v = servocon.model.mechanical.make_symbols(["x1", "x2"])
    m1, m2, c = sp.symbols("m1 m2 c", real=True)
    direct = servocon.MechanicalModel.from_matrices(
        q,
        ["F"],
        sp.diag(m1, m2),
        [0, 0],
        [c * (q[1] - q[0]), -c * (q[1] - q[0])],
        [[1], [0]],
        parameters={"m1": 1, "m2": 2, "c": 10},
    )
    lagrange = servocon.MechanicalModel.from_lagrangian(
        q,
        v,
        ["F"],
        (m1 * v[0] ** 2 + m2 * v[1] ** 2) / 2,
        c * (q[1] - q[0]) ** 2 / 2,
        input_forces=[sp.Symbol("F", real=True), 0],
        parameters={"m1": 1, "m2": 2, "c": 10},
    )
    for a, b in [
        (direct.mass_matrix, lagrange.mass_matrix),
        (direct.applied_forces, lagrange.applied_forces),
        (direct.input_matrix, lagrange.input_matrix),
    ]:
        assert _equal(a, b)


# -- load(name, parameters={...}, **options) -----------------------------------------------------------------

# Two masses on a spring, a force on the first, the second the output; its parameters are named like options of
# load: gravity, outputs, trajectory.
CLASHING_MODEL = """\
name: clashing
coordinates:
  x1: {unit: m}
  x2: {unit: m}
parameters:
  m: {value: 1.0, unit: kg, bounds: positive}
  gravity: {value: 9.81, unit: m/s^2}
  outputs: {value: 2.0, unit: N/m, bounds: positive}
  trajectory: {value: 0.5, unit: m}
inputs:
  F: {unit: N}
kinetic_energy: m*(x1_dot**2 + x2_dot**2)/2
potential_energy: outputs*(x2 - x1)**2/2 + m*gravity*(x1 + x2)
generalized_forces:
  x1: F
outputs:
  y: {expression: x2, unit: m}
trajectory:
  start: [0]
  end: [trajectory]
  duration: 2
"""


def test_load_takes_the_parameters_as_a_mapping_or_as_keywords():
    as_mapping = servocon.load("crane2d", parameters={"mL": 110.0, "ds": 5.0})
    as_keywords = servocon.load("crane2d", mL=110.0, ds=5.0)
    assert as_mapping.parameters == as_keywords.parameters
    assert as_mapping.parameters["mL"] == 110.0 and as_mapping.parameters["ds"] == 5.0
    assert servocon.load("chain", parameters={"n": 3}).n_coordinates == 3  # structural parameters too
    both = servocon.load("crane2d", parameters={"mL": 110.0}, ds=5.0)
    assert (both.parameters["mL"], both.parameters["ds"]) == (110.0, 5.0)


def test_load_sets_parameters_named_like_its_options(tmp_path):
    path = tmp_path / "clashing.yaml"
    path.write_text(CLASHING_MODEL, encoding="utf-8")
    problem = servocon.load(path, parameters={"gravity": 1.62, "outputs": 4.0, "trajectory": 0.25})
    assert problem.parameters == {"m": 1.0, "gravity": 1.62, "outputs": 4.0, "trajectory": 0.25}
    assert problem.trajectory.end == pytest.approx([0.25])  # the maneuver written in a parameter follows it


def test_load_names_the_parameters_mapping_where_a_keyword_clashes_with_an_option(tmp_path):
    path = tmp_path / "clashing.yaml"
    path.write_text(CLASHING_MODEL, encoding="utf-8")
    with pytest.raises(servocon.ModelError, match=r"gravity applies to URDF robots only.*parameters=\{'gravity'"):
        servocon.load(path, gravity=1.62)
    with pytest.raises(servocon.ModelError, match=r"outputs applies to URDF robots only.*parameters=\{'outputs'"):
        servocon.load("crane2d", outputs=["x"])


def test_load_refuses_a_parameter_given_twice_and_parameters_that_are_no_mapping():
    with pytest.raises(servocon.ModelError, match=r"'mL' both in parameters=\{...\} and as a keyword"):
        servocon.load("crane2d", parameters={"mL": 110.0}, mL=120.0)
    with pytest.raises(servocon.ModelError, match="parameters must be a mapping"):
        servocon.load("crane2d", parameters=[("mL", 110.0)])
