"""Robots described in URDF as servocon problems: :func:`from_urdf`.

The file is read by yourdfpy (:mod:`servocon.models.urdf.tree`), the kinematic tree and the energies are built
symbolically (:mod:`servocon.models.urdf.kinematics`) and handed to
:meth:`servocon.MechanicalModel.from_matrices`, so the result is an ordinary servocon problem.  See
docs/urdf.md for what is supported.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import sympy as sp

from servocon.checks import is_real, real
from servocon.exceptions import ModelError
from servocon.model.bounds import NONNEGATIVE
from servocon.model.conditions import Condition
from servocon.model.mechanical import MechanicalModel, make_symbols
from servocon.models.urdf.coupling import checked_mimics, locked_tree, mimic_constraints, mimic_name
from servocon.models.urdf.dynamics import bodies, rigid_body_terms
from servocon.models.urdf.kinematics import exact
from servocon.models.urdf.outputs import FRAME_COMPONENT, output_expressions
from servocon.models.urdf.recursive import with_tree_dynamics
from servocon.models.urdf.tree import KinematicTree, read_tree
from servocon.symbolic.graph import evaluated, small_as_tree

__all__ = ["from_urdf", "read_tree", "KinematicTree"]

# A robot whose M, k and g written out as trees have at most this many nodes is rebuilt in sympy's evaluated
# form (the acrobot: ~300); larger ones (a spatial 3-joint arm: 10^7) stay graphs, read by CasADi only.
SMALL_MODEL_NODES = 20_000


def _split(names: list[str], actuated, passive, mimics) -> list[str]:
    """The actuated joints, in tree order, from exactly one of ``actuated`` and ``passive``; a joint that mimics
    another is never driven (its motion follows the other's: it is passive, listed or not)."""
    if (actuated is None) == (passive is None):
        raise ModelError("Give either actuated=[joint names] or passive=[joint names], not both and not neither.")
    given = list(actuated if actuated is not None else passive)
    following = [j for j in given if j in mimics]
    if actuated is not None and following:
        joint = following[0]
        raise ModelError(
            f"actuated names joint '{joint}', which mimics '{mimics[joint][0]}': its motion follows that joint (a "
            f"passive constraint) and takes no input of its own. Drive '{mimics[joint][0]}' instead."
        )
    names = [j for j in names if j not in mimics] + following  # mimics are passive; listing them is allowed
    unknown = [j for j in given if j not in names]
    if unknown:
        raise ModelError(
            f"Joints {', '.join(map(str, unknown))} are no moving joints of the URDF; "
            f"its moving joints: {', '.join(names)}."
        )
    listed_are_actuated = actuated is not None
    return [j for j in names if (j in given) == listed_are_actuated]


def _per_joint(values: Mapping | None, names: list[str], what: str) -> dict:
    values = dict(values or {})
    unknown = [j for j in values if j not in names]
    if unknown:
        raise ModelError(
            f"{what} names {', '.join(map(str, unknown))}, which are no moving joints: {', '.join(names)}."
        )
    return values


def from_urdf(
    path: str | Path,
    actuated: Sequence[str] | None = None,
    passive: Sequence[str] | None = None,
    springs: Mapping[str, tuple[float, float]] | None = None,
    dampers: Mapping[str, float] | None = None,
    gravity: Sequence[float] = (0.0, 0.0, -9.81),
    outputs: Sequence | None = None,
    trajectory=None,
    configuration: Mapping[str, float] | None = None,
    name: str | None = None,
    locked: Mapping[str, float] | None = None,
):
    """The servo-constraint problem of the robot in the URDF file ``path``.

    Parameters
    ----------
    path : str or Path
        A URDF file; revolute, continuous and prismatic joints become coordinates (named like the joints,
        velocities ``<joint>_dot``), fixed joints are merged into their parent.
    actuated, passive : list of str
        Exactly one of them: the joints driven by an input ``tau_<joint>`` (torque or force along the axis),
        or the joints that are not; ``passive=[]`` drives every joint (a fully actuated robot, solved pointwise:
        see ``docs/actuation.md``).
    springs : dict, optional
        ``{joint: (stiffness, rest)}``: potential energy ``stiffness (q - rest)^2 / 2``.
    dampers : dict, optional
        ``{joint: d}``: dissipation ``d q_dot^2 / 2``; joints not named keep the URDF's
        ``<dynamics damping>`` (0 when absent).
    gravity : 3 floats
        The gravity vector in the root frame, m/s^2.
    outputs : list, optional
        One output per input: joint names, frame position components (``frame("tool0").x`` or ``tool0.x``)
        or expressions in them (allow-list parser).  Default: the actuated joints (outputs ``y_<joint>``),
        whose constraints every robot realizes orthogonally.
    trajectory : servocon.Trajectory, optional
        The outputs' motion; default: rest at the outputs' values at the nominal configuration for 1 s.
    configuration : dict, optional
        ``{joint: value}`` of the nominal configuration, the starting guess of servocon's searches for
        consistent states (choose one away from singular configurations of the outputs, such as a stretched
        arm); other joints are at 0, or in the middle of their limits where 0 is not strictly inside them, and a
        joint that mimics another at the value its mimic relation gives.
    locked : dict, optional
        ``{joint: value}``: joints fixed at a value, as Pinocchio's ``buildReducedModel`` fixes them: the joint's
        coordinate is removed and its motion at that value becomes part of the fixed transform to its child.
        The joints that mimic a locked joint are locked with it.  Values must be finite and within the joint's
        limits, and at least one joint must stay free.

    Notes
    -----
    The URDF's joint limits become conditions of the model (:class:`servocon.model.conditions.Condition`): a computed
    motion that leaves them raises :class:`servocon.exceptions.PhysicalValidityError` naming the joint, the
    limit and the first time; a prescribed motion of an output joint beyond them is refused before the solve.
    A driven joint's ``<limit effort>`` becomes the limit ``-effort <= tau_<joint> <= effort`` of its input and
    every joint's ``<limit velocity>`` the joint-velocity limit ``|<joint>_dot| <= velocity``
    (:mod:`servocon.model.limits`: a result beyond them warns); an effort or velocity of 0 is read as not given.

    A joint with ``<mimic joint="J" multiplier="a" offset="b"/>`` keeps its coordinate, takes no input, and its
    relation becomes the passive constraint ``q - (a q_J + b) = 0`` named ``mimic_<joint>``, whose reaction is
    the force or torque coupling the two joints (:mod:`servocon.models.urdf.coupling`).

    Returns
    -------
    ServoConstraintProblem
        The robot's problem; its :attr:`~servocon.ServoConstraintProblem.model` is the
        :class:`~servocon.MechanicalModel` of the robot.

    Raises
    ------
    ModelError
        For a file that cannot be read or holds what servocon does not support (naming the element), joints
        that are not moving joints of the file, springs, dampers, gravity or a configuration that are no finite
        numbers, outputs that name no joint or link.
    """
    tree = read_tree(path)
    tree, locked_values = locked_tree(tree, locked, checked_mimics(tree))
    mimics = checked_mimics(tree)  # those of the joints that stay free
    moving = tree.moving_joints
    names = [j.name for j in moving]
    if not names:
        raise ModelError(f"URDF file '{path}' has no revolute, continuous or prismatic joint: nothing moves.")
    driven = _split(names, actuated, passive, mimics)
    springs = _per_joint(springs, names, "springs")
    for joint, spec in springs.items():
        if not (
            isinstance(spec, tuple | list) and len(spec) == 2 and all(is_real(x) and math.isfinite(x) for x in spec)
        ):
            raise ModelError(f"springs['{joint}'] must be (stiffness, rest), two finite numbers; got {spec!r}.")
    explicit_dampers = _per_joint(dampers, names, "dampers")
    for joint, d in explicit_dampers.items():
        real(f"dampers['{joint}']", d, error=ModelError)
    dampers = {j.name: j.damping for j in moving} | explicit_dampers
    units_of = {j.name: _coordinate_unit(j) for j in moving}
    gravity = np.asarray(gravity, dtype=float)
    if gravity.shape != (3,) or not np.all(np.isfinite(gravity)):
        raise ModelError(f"gravity must be 3 finite numbers (m/s^2), got {gravity.tolist()}.")

    q, v, by_name_q, by_name_v, links = _kinematics(tree)
    with sp.evaluate(False):
        M, k, applied = rigid_body_terms(tree, links, len(names), gravity)
    if small_as_tree([*M, *k, *applied], SMALL_MODEL_NODES):
        # Small (planar) robots in sympy's usual form: readable, and open to its symbolic analysis.
        M, k, applied = (matrix.applyfunc(evaluated) for matrix in (M, k, applied))
    parameters, parameter_units = {}, {}
    joint_forces = sp.zeros(len(names), 1)  # the springs' and dampers' part of applied (see with_tree_dynamics)
    for joint, (stiffness, rest) in springs.items():
        c = sp.Symbol(f"c_{joint}", real=True)
        parameters[c], parameter_units[c.name] = float(stiffness), _per_unit(units_of[joint], "")
        joint_forces[names.index(joint)] += -c * (by_name_q[joint] - exact(rest))
    for joint, damping in dampers.items():
        if damping == 0 and joint not in explicit_dampers:
            continue
        d = sp.Symbol(f"d_{joint}", real=True)
        parameters[d], parameter_units[d.name] = float(damping), _per_unit(units_of[joint], " s")
        joint_forces[names.index(joint)] += -d * by_name_v[joint]
    applied += joint_forces
    inputs = [sp.Symbol(f"tau_{j}", real=True) for j in driven]
    B = sp.zeros(len(names), len(driven))
    for column, joint in enumerate(driven):
        B[names.index(joint), column] = 1
    units = dict(units_of)
    units.update({f"tau_{j.name}": ("N" if _coordinate_unit(j) == "m" else "N m") for j in moving if j.name in driven})
    units.update(parameter_units)
    # A mimic's reaction acts on the mimic joint's coordinate: a force (prismatic) or a torque (revolute).
    units.update(
        {mimic_name(j.name): ("N" if _coordinate_unit(j) == "m" else "N m") for j in moving if j.name in mimics}
    )
    model = MechanicalModel.from_matrices(
        coordinates=q,
        velocities=v,
        inputs=inputs,
        mass_matrix=M,
        dynamic_forces=k,
        applied_forces=applied,
        input_matrix=B,
        parameters=parameters,
        parameter_bounds={s.name: NONNEGATIVE for s in parameters},
        nominal_configuration=nominal_configuration(moving, configuration or {}, mimics),
        name=name or Path(path).stem,
        description=f"URDF robot {Path(path).name}: actuated {', '.join(driven)}"
        + (f"; mimic joints {', '.join(mimics)}" if mimics else "")
        + (f"; locked {', '.join(f'{j} = {value:g}' for j, value in locked_values.items())}" if locked_values else ""),
        units=units,
        constraints=mimic_constraints(mimics, by_name_q) or None,
    )
    model = model.with_conditions(*limit_conditions(moving, by_name_q)).with_limits(
        {f"tau_{j.name}": (-j.effort, j.effort) for j in moving if j.name in driven and j.effort is not None},
        velocity_limits={j.name: j.velocity for j in moving if j.velocity is not None},
    )
    problem = problem_of(model, driven if outputs is None else outputs, by_name_q, links, trajectory)
    return with_tree_dynamics(problem, tree, gravity, joint_forces)


def _coordinate_unit(joint) -> str:
    """A prismatic joint's coordinate is a length (m), a revolute or continuous joint's an angle (rad)."""
    return "m" if joint.type == "prismatic" else "rad"


def _per_unit(coordinate_unit: str, extra: str) -> str:
    """The unit of a spring (``extra`` "") or damper (" s") constant on a joint with ``coordinate_unit``."""
    return f"N{extra}/m" if coordinate_unit == "m" else f"N m{extra}/rad"


def nominal_configuration(joints, given: Mapping[str, float], mimics=None) -> list[float]:
    """The ``given`` joint values, else q = 0 where it is strictly inside the joint limits, else the middle of
    the limits, and for a joint that mimics another the value of its relation (``mimics``, as
    :func:`~servocon.models.urdf.coupling.checked_mimics` gives them): the starting guess of servocon's searches
    for consistent states, on the mimic constraints."""
    given = _per_joint(given, [j.name for j in joints], "configuration")
    mimics = mimics or {}
    following = [j for j in given if j in mimics]
    if following:
        raise ModelError(
            f"configuration gives joint '{following[0]}' a value, but it mimics '{mimics[following[0]][0]}': its "
            f"value follows from that joint's. Give '{mimics[following[0]][0]}' a value instead."
        )
    nominal = []
    for joint in joints:
        lower, upper = joint.limits or (-np.inf, np.inf)
        if joint.name in given:
            value = real(f"configuration['{joint.name}']", given[joint.name], error=ModelError)
            if not lower < value < upper:
                raise ModelError(
                    f"configuration gives joint '{joint.name}' the value {value}, outside its URDF limits "
                    f"[{lower}, {upper}]; give a value strictly inside them."
                )
            nominal.append(value)
        else:
            nominal.append(0.0 if lower < 0.0 < upper else (lower + upper) / 2)
    index = {joint.name: i for i, joint in enumerate(joints)}

    def value_of(joint: str) -> float:  # a mimic of a mimic follows the joint at the end of its chain
        if joint not in mimics:
            return nominal[index[joint]]
        followed, multiplier, offset = mimics[joint]
        return multiplier * value_of(followed) + offset

    return [value_of(joint.name) for joint in joints]


def limit_conditions(joints, coordinates: Mapping[str, sp.Symbol]) -> list[Condition]:
    """The URDF joint limits as conditions on every computed motion: ``q - lower > 0`` and ``upper - q > 0``
    (a joint on its limit counts as beyond it), checked on every solved motion, and on the prescribed motion
    before a solve where the joint is an output."""
    conditions = []
    for joint in joints:
        if joint.limits is None:
            continue
        lower, upper = joint.limits
        unit = _coordinate_unit(joint)
        q = coordinates[joint.name]
        for side, value, margin in (("lower", lower, q - exact(lower)), ("upper", upper, exact(upper) - q)):
            meaning = f"joint '{joint.name}' is beyond its URDF {side} limit {value:g} {unit}"
            conditions.append(Condition(f"{joint.name} {side} limit", margin, "error", unit, meaning))
    return conditions


def _kinematics(tree: KinematicTree):
    """The coordinates and velocities of the tree's moving joints (lists, and by joint name) and the
    :class:`~servocon.models.urdf.dynamics.Body` of every link.  Built unevaluated: sympy's automatic evaluation asks
    assumptions (is_zero, ...) of every new sum and product, which walks the shared kinematics once per use
    and grows out of reach from a few joints.  CasADi removes the structural zeros when the model is compiled."""
    names = [j.name for j in tree.moving_joints]
    q, v = make_symbols(names)
    by_name_q, by_name_v = dict(zip(names, q, strict=True)), dict(zip(names, v, strict=True))
    with sp.evaluate(False):
        links = bodies(tree, by_name_q, by_name_v)
    return q, v, by_name_q, by_name_v, links


def frame_positions(path: str | Path) -> tuple[list[sp.Symbol], dict[str, sp.Matrix]]:
    """The coordinates and the world position (3x1, in the coordinates) of every link frame of ``path``."""
    q, _, _, _, links = _kinematics(read_tree(path))
    return q, {link: body.position for link, body in links.items()}


def problem_of(model: MechanicalModel, outputs, coordinates, frames, trajectory):
    from servocon.model.trajectory import RestToRest
    from servocon.problem.definition import ServoConstraintProblem

    outputs = [outputs] if isinstance(outputs, str) else list(outputs)
    Phi = output_expressions(outputs, coordinates, frames)
    names = [_output_name(o, i, coordinates) for i, o in enumerate(outputs)]
    # A frame component is a length; a joint output has its joint's unit; other expressions are left to units.
    lengths = {name: "m" for name, output in zip(names, outputs, strict=True) if _is_frame_component(output)}
    model = dataclasses.replace(model, units={**model.units, **lengths})
    rest = RestToRest([0.0] * len(outputs), [0.0] * len(outputs), 1.0)  # replaced below when none is given
    problem = ServoConstraintProblem(model, Phi, trajectory or rest, output_names=names)
    if trajectory is not None:
        return problem
    # The outputs' values only: a model with constraints (mimic joints) holds them as outputs after these.
    at_nominal = problem.output(model.nominal_configuration)[: len(outputs)].tolist()
    return problem.with_trajectory(RestToRest(at_nominal, at_nominal, 1.0))


def _is_frame_component(output) -> bool:
    return isinstance(output, str) and re.fullmatch(FRAME_COMPONENT, output.strip()) is not None


def _output_name(output, index: int, joints) -> str:
    """A joint's output is named ``y_<joint>`` (the joint's own name is its column), ``tool0.x`` ``tool0_x``;
    other expressions ``y<i>``."""
    name = output.strip().replace(".", "_") if isinstance(output, str) else ""
    if name in joints:
        return f"y_{name}"
    return name if name.isidentifier() else f"y{index + 1}"
