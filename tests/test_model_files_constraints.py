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

ROOT = Path(__file__).resolve().parents[1]
CARTESIAN = ROOT / "examples" / "models" / "crane_cartesian.yaml"


def _write(tmp_path: Path, text: str, name: str = "model.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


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
