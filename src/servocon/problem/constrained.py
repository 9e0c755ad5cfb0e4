"""A servo-constraint problem of a model with passive constraints ``c(q) = 0``.

The user gives the ``m`` outputs ``Phi(q)`` and their trajectory ``y~(t)``; the problem is solved on the
:meth:`~servocon.MechanicalModel.augmented` model (inputs ``[u, lambda]``, input matrix ``[B, -C^T]``) with the
servo-constraints ``[Phi(q); c(q)] = [y~(t); 0]``: the reactions ``lambda`` are the inputs that hold
``c(q) = 0``.  Every formulation, method and analysis of servocon then applies to that ordinary problem of
``m + n_c`` inputs and outputs.

The output ``c(q)`` of the constraint ``rope`` is named ``c_rope`` (more ``c_`` in front while that name is
taken by a coordinate, velocity, input or output), so it never collides with a name of the model.
"""

from __future__ import annotations

from collections.abc import Sequence

import sympy as sp

from servocon.exceptions import ModelError
from servocon.model.held_constraints import hold_constraints
from servocon.model.mechanical import MechanicalModel
from servocon.results.result import table_columns

__all__ = ["constraint_output_names", "hold_constraints", "with_passive_constraints"]


def constraint_output_names(model: MechanicalModel, output_names: Sequence[str]) -> list[str]:
    """The names of the outputs ``c(q)``: ``c_<constraint name>``, prefixed by more ``c_`` while taken."""
    taken = set(table_columns(model.coordinate_names, model.input_names, list(output_names)))
    names = []
    for constraint in model.constraint_names:
        name = f"c_{constraint}"
        while name in taken:
            name = f"c_{name}"
        taken.add(name)
        names.append(name)
    return names


def with_passive_constraints(model: MechanicalModel, outputs: sp.Matrix, output_names, trajectory):
    """``(model, outputs, output_names, trajectory)`` of the problem that solves ``model``'s passive constraints:
    the augmented model, ``[Phi; c]``, the names with one per constraint, ``[y~; 0]``.  Unchanged for a model
    without constraints; a problem already built this way (its outputs end with ``c``) is kept as it is, so that
    the problems derived from one (``with_parameters``, ``with_trajectory``) are not augmented twice.  Outputs
    of another count are left for the problem's own checks to refuse."""
    if not model.n_constraints:
        return model, outputs, output_names, trajectory
    if model.actuation == "overactuated":
        raise ModelError(
            f"'{model.name}' has passive constraints and is overactuated (m = {model.n_actuators} inputs for "
            f"f = {model.n_degrees_of_freedom} degrees of freedom): servocon allocates the inputs of an overactuated "
            "model by weights and bounds, which would treat the reactions as inputs to allocate. Remove inputs "
            "until m <= f, or write the model in minimal coordinates (without constraints)."
        )
    augmented, n_c = model.augmented(), model.n_constraints
    given = outputs.shape[0]
    held = given >= n_c and sp.Matrix(outputs[given - n_c :, 0]) == model.constraints
    if given == augmented.n_outputs + n_c and held:  # built by a problem already
        names = list(output_names) if output_names else None
    elif given == augmented.n_outputs:
        outputs = outputs.col_join(model.constraints)
        names = list(output_names) if output_names else [f"y{i + 1}" for i in range(given)]
        if len(names) == given:  # else the problem refuses the count
            names += constraint_output_names(augmented, names)
    else:
        return augmented, outputs, output_names, trajectory
    return augmented, outputs, names, hold_constraints(trajectory, n_c)
