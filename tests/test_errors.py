"""Bad input gets a servocon exception that names the problem and the fix."""

import numpy as np
import pytest
import sympy as sp

import servocon
from servocon import MechanicalModel, ModelError, RealizationError, RestToRest, ServoConstraintProblem, TrajectoryError
from servocon.model.mechanical import make_symbols

q2, v2 = make_symbols(["x1", "x2"])
q3, v3 = make_symbols(["a", "b", "c"])
F = sp.Symbol("F", real=True)


def _two_mass(M=None, B=None, **kw):
    return MechanicalModel.from_matrices(
        q2,
        ["F"],
        M if M is not None else sp.eye(2),
        [0, 0],
        [q2[1] - q2[0], q2[0] - q2[1]],
        B if B is not None else [[1], [0]],
        **kw,
    )


def test_wrong_shapes():
    with pytest.raises(ModelError, match=r"M \(mass matrix\) has shape 2x3; it must be 2x2"):
        _two_mass(M=sp.zeros(2, 3))
    with pytest.raises(ModelError, match=r"B \(input matrix\) has shape 3x1; it must be 2x1"):
        _two_mass(B=[[1], [0], [0]])


def test_fully_and_overactuated_models_are_accepted_and_named():
    # m >= f is solved pointwise (tests/test_actuation.py); the model says which case of Table 1 it is.
    full = MechanicalModel.from_matrices(q2, ["F1", "F2"], sp.eye(2), [0, 0], [0, 0], sp.eye(2))
    over = MechanicalModel.from_matrices(q2, ["F1", "F2", "F3"], sp.eye(2), [0, 0], [0, 0], [[1, 0, 1], [0, 1, 1]])
    assert (full.actuation, full.n_outputs, over.actuation, over.n_outputs) == ("fully actuated", 2, "overactuated", 2)


def test_asymmetric_mass_matrix():
    with pytest.raises(ModelError, match="not symmetric"):
        _two_mass(M=sp.Matrix([[1, 1], [0, 1]]))


def test_unknown_symbol_names_it():
    w = sp.Symbol("omega")
    with pytest.raises(ModelError, match="unknown symbols omega.*parameters"):
        _two_mass(M=sp.diag(w, 1))


def test_input_forces_must_be_linear():
    with pytest.raises(ModelError, match="linear in the inputs"):
        MechanicalModel.from_lagrangian(q2, v2, [F], (v2[0] ** 2 + v2[1] ** 2) / 2, input_forces=[F**2, 0])


def test_singular_mass_matrix():
    m1 = sp.Symbol("m1", real=True)
    model = MechanicalModel.from_lagrangian(  # x2 has no inertia
        q2, v2, [F], m1 * v2[0] ** 2 / 2, (q2[1] - q2[0]) ** 2 / 2, input_forces=[F, 0], parameters={"m1": 1.0}
    )
    with pytest.raises(ModelError, match="mass matrix M is singular.*inertia"):
        ServoConstraintProblem(model, [q2[1]], RestToRest([0], [1], 1.0))


def test_rank_deficient_output_jacobian():
    model = MechanicalModel.from_matrices(q3, ["F", "G"], sp.eye(3), [0, 0, 0], [0, 0, 0], [[1, 0], [0, 1], [0, 0]])
    with pytest.raises(ModelError, match="H = dPhi/dq has rank 1 < m = 2.*independent outputs"):
        ServoConstraintProblem(model, [q3[2], 2 * q3[2]], RestToRest([0, 0], [1, 2], 1.0))


def test_wrong_number_of_outputs_and_trajectory_components():
    model = _two_mass()
    with pytest.raises(ModelError, match="2 outputs given for a model with m = 1"):
        ServoConstraintProblem(model, [q2[0], q2[1]], RestToRest([0], [1], 1.0))
    with pytest.raises(TrajectoryError, match="2 components; the problem has m = 1"):
        ServoConstraintProblem(model, [q2[1]], RestToRest([0, 0], [1, 1], 1.0))


def test_infeasible_tangential_realization():
    """Two uncoupled masses, force on the first, output the second: Y = 0 and no coupling."""
    model = MechanicalModel.from_matrices(q2, ["F"], sp.eye(2), [0, 0], [0, 0], [[1], [0]])
    problem = ServoConstraintProblem(model, [q2[1]], RestToRest([0], [1], 1.0))
    with pytest.raises(RealizationError, match="cannot be realized.*inputs do not reach the outputs"):
        problem.analyze()


def test_unknown_model_and_parameter():
    with pytest.raises(ModelError, match="Unknown model 'crane'. Built-in models: arm, crane2d"):
        servocon.load("crane")
    with pytest.raises(ModelError, match="no parameter 'kapa'. Valid parameters: .*kappa"):
        servocon.load("arm", kapa=0.5)
    with pytest.raises(ModelError, match="must be a number"):
        servocon.load("arm", kappa="half")


def test_wrong_configuration_length():
    with pytest.raises(ModelError, match="has 3 values \\(xT, l, theta\\); got 2"):
        servocon.load("crane2d").decoupling_matrix(np.zeros(2))


def test_errors_are_builtin_subclasses():
    assert issubclass(ModelError, ValueError) and issubclass(RealizationError, ValueError)
    assert issubclass(servocon.ConvergenceError, RuntimeError)
