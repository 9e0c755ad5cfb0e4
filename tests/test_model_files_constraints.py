"""Model files with a ``constraints:`` section: the Cartesian crane of examples/models/crane_cartesian.yaml is
read as written (its constraint, its reaction's name and unit), and every bad constraint is refused naming the
file, the line and the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import sympy as sp

import servocon
from servocon.exceptions import ModelFileError
from servocon.models.files.problem import load_model_file
from test_model_files import _write

ROOT = Path(__file__).resolve().parents[1]
CARTESIAN = ROOT / "examples" / "models" / "crane_cartesian.yaml"


# The two-mass oscillator with a third mass carried on a rigid rod of length 0.2 m from the second: a small
# constrained file (three coordinates, one constraint) for the fuzzing of tests/test_entry_fuzz.py.
CONSTRAINED_YAML = """
name: rod
kinetic_energy: (m1*x1_dot**2 + m2*x2_dot**2 + m3*x3_dot**2)/2
potential_energy: c*(x2 - x1 - l0)**2/2
coordinates:
  x1: {unit: m, nominal: 0}
  x2: {unit: m, nominal: 0.5}
  x3: {unit: m, nominal: 0.7}
parameters:
  m1: {value: 1.0, unit: kg, bounds: positive}
  m2: {value: 2.0, unit: kg, bounds: positive}
  m3: {value: 0.5, unit: kg, bounds: positive}
  c: {value: 10.0, unit: N/m, bounds: positive}
  l0: {value: 0.5, unit: m, bounds: nonnegative}
inputs:
  F: {unit: N}
generalized_forces:
  x1: F
constraints:
  rod: {expression: x3 - x2 - 1/5, unit: N, description: the rod's force}
outputs:
  s: {expression: x3, unit: m}
trajectory:
  start: [0.7]
  end: [3.0]
  duration: 6
  smoothness: 4
"""


def test_the_small_constrained_file_gives_the_closed_form_input_of_the_two_mass_system_with_the_rod(tmp_path):
    """The rod makes x3 = x2 + 0.2: the two-mass oscillator with m2 + m3 at x2.  By hand, (m2 + m3) x2'' =
    -c (x2 - x1 - l0) and m1 x1'' = F + c (x2 - x1 - l0) give F = (m1 + m2 + m3) s'' + m1 (m2 + m3) / c s''''
    for the output s = x3 (a flat output of order 4), and the rod's force is m3 s''."""
    problem = load_model_file(_write(tmp_path, CONSTRAINED_YAML))
    analysis = problem.analyze()
    assert (analysis.n, analysis.n_constraints, analysis.f, analysis.p) == (3, 1, 2, 0)  # tangential: F reaches s via c
    assert (analysis.flat, analysis.flatness_order, analysis.internal_dynamics) == (True, 4, "none")
    result = problem.solve(formulation="flat")
    m1, m2, m3, c = 1.0, 2.0, 0.5, 10.0
    jet = servocon.RestToRest([0.7], [3.0], duration=6.0, smoothness=4).derivatives(result.t, 4)[:, :, 0]
    force = (m1 + m2 + m3) * jet[2] + m1 * (m2 + m3) / c * jet[4]
    # The flat route evaluates the same closed form through the model's matrices: rounding only (1e-9 of the
    # largest force).
    np.testing.assert_allclose(result.u[:, 0], force, rtol=0, atol=1e-9 * np.max(np.abs(force)))
    # The rod pulls the third mass along: m3 x3'' = -lambda (c = x3 - x2 - 1/5, so C = [0, -1, 1]).
    np.testing.assert_allclose(-result.reactions[:, 0], m3 * jet[2], rtol=0, atol=1e-9 * np.max(np.abs(force)))


def _cartesian_with(old: str, new: str) -> str:
    text = CARTESIAN.read_text(encoding="utf-8")
    assert old in text
    return text.replace(old, new, 1)


def test_the_cartesian_crane_file_has_the_rope_as_a_constraint_whose_reaction_is_in_newtons():
    model = load_model_file(CARTESIAN).model
    xT, l, x, z = model.coordinates
    assert (model.n_coordinates, model.n_constraints, model.n_degrees_of_freedom) == (4, 1, 3)
    assert model.constraint_names == ("rope",)
    # The expression as written in the file, rebuilt here by hand: exactly the same sympy expression.
    assert sp.simplify(model.constraints[0] - (sp.sqrt((x - xT) ** 2 + z**2) - l)) == 0
    assert model.units["rope"] == "N"
    # The problem solves the augmented model: the file's actuators, then the reaction.
    assert model.input_names == ["F", "Mw", "rope"] and model.reactions == ("rope",)
    assert model.n_actuators == 2


def test_the_cartesian_crane_file_has_crane2ds_analysis_and_inputs_and_its_rope_force_is_newtons_tension():
    """The same crane in two coordinate sets: the analysis of the file equals crane2d's, the flat solutions' F and
    Mw agree, and the reaction is the rope tension that Newton's law for the load gives along the motion."""
    cartesian, reference = load_model_file(CARTESIAN), servocon.load("crane2d")
    a, b = cartesian.analyze(), reference.analyze()
    assert (a.n, a.n_constraints, b.n_constraints) == (4, 1, 0)
    for field in ("f", "m", "p", "realization", "index", "flat", "flatness_order", "internal_dynamics_dim"):
        assert getattr(a, field) == getattr(b, field), field
    assert a.internal_dynamics == b.internal_dynamics == "none"
    result, expected = cartesian.solve(formulation="flat"), reference.solve(formulation="flat")
    np.testing.assert_array_equal(result.t, expected.t)
    # Both are the flat parametrisation's closed forms evaluated in double precision through different
    # coordinates (the angle against the Cartesian position): agreement to 1e-9 of the largest input leaves
    # room for rounding and for nothing else (measured: 1.4e-12).
    scale = np.max(np.abs(expected.u), axis=0)
    np.testing.assert_allclose(result.u / scale, expected.u / scale, rtol=0, atol=1e-9)
    # Newton's law for the load in the x and z directions, with the prescribed (exact) accelerations of the
    # outputs: mL z'' = mL g - lambda z / l and mL x'' = -lambda (x - xT) / l.
    mL, g = 100.0, 9.81
    trajectory = servocon.RestToRest([0.0, 4.0], [5.0, 1.5], duration=3.0, smoothness=4)
    accelerations = trajectory.derivatives(result.t, 2)[2]
    xT, l, x, z = result.q.T
    tension = result.reactions[:, 0]
    assert result.reaction_names == ["rope"] and result.units["rope"] == "N"
    # 1e-9 of the load's weight: rounding of the solve, far from any modelling difference.
    np.testing.assert_allclose(tension, mL * (g - accelerations[:, 1]) * l / z, rtol=0, atol=1e-9 * mL * g)
    np.testing.assert_allclose(mL * accelerations[:, 0], -tension * (x - xT) / l, rtol=0, atol=1e-9 * mL * g)
    assert tension[0] == pytest.approx(mL * g, rel=1e-12)  # at rest the rope carries the weight


def test_a_constraint_may_be_written_as_bare_text_and_then_has_no_unit(tmp_path):
    text = _cartesian_with(
        "  rope:\n    expression: sqrt((x - xT)**2 + z**2) - l\n    unit: N\n"
        "    description: rope tension (the reaction of the rope constraint)\n",
        "  rope: sqrt((x - xT)**2 + z**2) - l\n",
    )
    model = load_model_file(_write(tmp_path, text)).model
    assert model.constraint_names == ("rope",)
    assert "rope" not in model.units


def test_a_toml_file_takes_the_same_constraints_table(tmp_path):
    toml = """
name = "slider"
kinetic_energy = "m*(x_dot**2 + y_dot**2)/2"
[coordinates.x]
[coordinates.y]
[parameters]
m = 2
[inputs.F]
[generalized_forces]
x = "F"
[outputs]
y_out = "y"
[constraints.link]
expression = "x - 2*y"
unit = "N"
[trajectory]
start = [0]
end = [1]
duration = 1
"""
    model = load_model_file(_write(tmp_path, toml, "slider.toml")).model
    x, y = model.coordinates
    assert model.constraint_names == ("link",) and model.constraints[0] == x - 2 * y
    assert model.units["link"] == "N"


@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        # A velocity in a constraint: passive constraints are holonomic, c(q) only.
        ("sqrt((x - xT)**2 + z**2) - l", "sqrt((x - xT)**2 + z**2) - l - x_dot", r"key 'constraints\.rope': the expression: unknown name 'x_dot'.*Allowed: numbers, the declared names \(JW, dl, ds, g, l, mL, mT, rW, x, xT, z\)"),  # noqa: E501
        ("sqrt((x - xT)**2 + z**2) - l", "sqrt((x - xT)**2 + z**2) - l - F", r"key 'constraints\.rope': the expression: unknown name 'F'"),  # noqa: E501
        ("  rope:\n", "  xT:\n", r"key 'constraints\.xT': the name 'xT' is also declared at coordinates\.xT"),
        ("  rope:\n", "  F:\n", r"key 'constraints\.F': the name 'F' is also declared at inputs\.F"),
        ("  rope:\n", "  x_load:\n", r"key '(constraints|outputs)\.x_load': the name 'x_load' is also declared"),
        ("  rope:\n", "  sqrt:\n", r"key 'constraints\.sqrt': 'sqrt' is not a usable name"),
        ("    unit: N\n", "    units: N\n", r"key 'constraints\.rope\.units': unknown key 'units'\. Allowed here: a mapping constraint name"),  # noqa: E501
        ("sqrt((x - xT)**2 + z**2) - l", "mL - 1", r"key 'constraints\.rope': The constraint 'rope' = mL - 1 does not depend on the coordinates"),  # noqa: E501
        # Inconsistent: x^2 + 1 = 0 has no real solution; Gauss-Newton reports |c| and the rank.
        ("    description: rope tension (the reaction of the rope constraint)\n", "    description: rope\n  never: x**2 + 1\n", r"key 'constraints': The constraints of 'crane_cartesian' are inconsistent.*\|c\| = .*rank of C"),  # noqa: E501
        # Redundant: twice the rope constraint has the same gradient direction.
        ("    description: rope tension (the reaction of the rope constraint)\n", "    description: rope\n  twice: 2*sqrt((x - xT)**2 + z**2) - 2*l\n", r"key 'constraints\.twice': The constraints of 'crane_cartesian' are redundant: .*rank 1 of n_c = 2.*'twice' depends on the others"),  # noqa: E501
        # Three constraints on four coordinates with three outputs given for two inputs: too many constraints.
        ("    description: rope tension (the reaction of the rope constraint)\n", "    description: rope\n  a: x - xT\n  b: z - 4\n  c: l - 4\n", r"key 'constraints': 4 constraints for 4 coordinates leave no degree of freedom"),  # noqa: E501
    ],
    ids=["velocity", "input", "coordinate-name", "input-name", "output-name", "reserved-name", "unknown-key",
         "no-coordinates", "inconsistent", "redundant", "no-freedom"],
)  # fmt: skip
def test_bad_constraints_are_refused_naming_the_file_line_and_key(tmp_path, old, new, pattern):
    path = _write(tmp_path, _cartesian_with(old, new))
    with pytest.raises(ModelFileError, match=f"(?s){pattern}") as error:
        load_model_file(path)
    assert str(error.value).startswith(f"{path}, line "), str(error.value)


def test_constraints_that_are_not_a_mapping_are_refused_with_what_the_section_allows(tmp_path):
    text = _cartesian_with(
        "  rope:\n    expression: sqrt((x - xT)**2 + z**2) - l\n    unit: N\n"
        "    description: rope tension (the reaction of the rope constraint)\n",
        "  - sqrt((x - xT)**2 + z**2) - l\n",
    )
    with pytest.raises(ModelFileError, match=r"key 'constraints': .*Allowed here: a mapping constraint name"):
        load_model_file(_write(tmp_path, text))


def test_describe_counts_coordinates_constraints_and_degrees_of_freedom_of_a_constrained_file():
    from servocon.models.describe import describe

    text = describe(str(CARTESIAN))
    assert "coordinates (n = 4, n_c = 1, f = 3; velocities <name>_dot):" in text
    assert "inputs (m = 2; then the reactions rope):" in text
    assert "  rope  [N]" in text
