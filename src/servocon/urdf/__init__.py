"""Robots described in URDF as servocon models: :func:`from_urdf`.

The file is read by yourdfpy (:mod:`servocon.urdf.tree`), the kinematic tree and the energies are built
symbolically (:mod:`servocon.urdf.kinematics`) and handed to
:meth:`servocon.MechanicalModel.from_lagrangian`, so the result is an ordinary servocon model.  See
docs/urdf.md for what is supported.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import sympy as sp

from servocon.exceptions import ModelError
from servocon.model import MechanicalModel, make_symbols
from servocon.urdf.kinematics import energies, exact, link_frames
from servocon.urdf.outputs import output_expressions
from servocon.urdf.tree import KinematicTree, read_tree

__all__ = ["from_urdf", "read_tree", "KinematicTree"]


def _split(names: list[str], actuated, passive) -> list[str]:
    """The actuated joints, in tree order, from exactly one of ``actuated`` and ``passive``."""
    if (actuated is None) == (passive is None):
        raise ModelError("Give either actuated=[joint names] or passive=[joint names], not both and not neither.")
    given = list(actuated if actuated is not None else passive)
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
    name: str | None = None,
):
    """The servocon model of the robot in the URDF file ``path``.

    Parameters
    ----------
    path : str or Path
        A URDF file; revolute, continuous and prismatic joints become coordinates (named like the joints,
        velocities ``<joint>_dot``), fixed joints are merged into their parent.
    actuated, passive : list of str
        Exactly one of them: the joints driven by an input ``tau_<joint>`` (torque or force along the axis),
        or the joints that are not.
    springs : dict, optional
        ``{joint: (stiffness, rest)}``: potential energy ``stiffness (q - rest)^2 / 2``.
    dampers : dict, optional
        ``{joint: d}``: dissipation ``d q_dot^2 / 2``; joints not named keep the URDF's
        ``<dynamics damping>`` (0 when absent).
    gravity : 3 floats
        The gravity vector in the root frame, m/s^2.
    outputs : list, optional
        One output per input: joint names, frame position components (``frame("tool0").x`` or ``tool0.x``)
        or expressions in them (allow-list parser).  Without outputs the :class:`MechanicalModel` is returned.
    trajectory : servocon.Trajectory, optional
        The outputs' motion; default: rest at the outputs' values at the nominal configuration (q = 0
        within the joint limits) for 1 s.

    Returns
    -------
    MechanicalModel, or ServoConstraintProblem when ``outputs`` are given.
    """
    tree = read_tree(path)
    moving = tree.moving_joints
    names = [j.name for j in moving]
    if not names:
        raise ModelError(f"URDF file '{path}' has no revolute, continuous or prismatic joint: nothing moves.")
    driven = _split(names, actuated, passive)
    springs = _per_joint(springs, names, "springs")
    dampers = {j.name: j.damping for j in moving} | _per_joint(dampers, names, "dampers")
    gravity = np.asarray(gravity, dtype=float)
    if gravity.shape != (3,) or not np.all(np.isfinite(gravity)):
        raise ModelError(f"gravity must be 3 finite numbers (m/s^2), got {gravity.tolist()}.")
    for link in tree.links.values():
        if link.mass == 0 and np.any(link.inertia):
            raise ModelError(f"Link '{link.name}' has zero mass but a nonzero inertia; give its mass.")

    q, v = make_symbols(names)
    by_name_q, by_name_v = dict(zip(names, q, strict=True)), dict(zip(names, v, strict=True))
    frames = link_frames(tree, by_name_q, by_name_v)
    T, V = energies(tree, frames, q, v, gravity)
    D = sp.Integer(0)
    for joint, spec in springs.items():
        stiffness, rest = spec
        V += exact(stiffness) * (by_name_q[joint] - exact(rest)) ** 2 / 2
    for joint, d in dampers.items():
        D += exact(d) * by_name_v[joint] ** 2 / 2
    inputs = [sp.Symbol(f"tau_{j}", real=True) for j in driven]
    forces = [inputs[driven.index(j)] if j in driven else sp.Integer(0) for j in names]
    units = {j.name: ("m" if j.type == "prismatic" else "rad") for j in moving}
    units.update({f"tau_{j.name}": ("N" if j.type == "prismatic" else "N m") for j in moving if j.name in driven})
    model = MechanicalModel.from_lagrangian(
        coordinates=q,
        velocities=v,
        inputs=inputs,
        kinetic_energy=T,
        potential_energy=V,
        dissipation=D,
        input_forces=forces,
        nominal_configuration=nominal_configuration(moving),
        name=name or Path(path).stem,
        description=f"URDF robot {Path(path).name}: actuated {', '.join(driven)}",
        units=units,
    )
    if outputs is None:
        return model
    return problem_of(model, outputs, by_name_q, frames, trajectory)


def nominal_configuration(joints) -> list[float]:
    """q = 0 where the joint limits allow it, else the middle of the limits: the starting guess of servocon's
    searches for consistent states (the limits are not yet enforced as configuration bounds)."""
    nominal = []
    for joint in joints:
        lower, upper = joint.limits or (-np.inf, np.inf)
        nominal.append(0.0 if lower <= 0.0 <= upper else (lower + upper) / 2)
    return nominal


def frame_positions(path: str | Path) -> tuple[list[sp.Symbol], dict[str, sp.Matrix]]:
    """The coordinates and the world position (3x1, in the coordinates) of every link frame of ``path``."""
    tree = read_tree(path)
    names = [j.name for j in tree.moving_joints]
    q, v = make_symbols(names)
    frames = link_frames(tree, dict(zip(names, q, strict=True)), dict(zip(names, v, strict=True)))
    return q, {link: frame.position for link, frame in frames.items()}


def problem_of(model: MechanicalModel, outputs, coordinates, frames, trajectory):
    from servocon.problem import ServoConstraintProblem
    from servocon.trajectory import RestToRest

    outputs = [outputs] if isinstance(outputs, str) else list(outputs)
    Phi = output_expressions(outputs, coordinates, frames)
    if trajectory is None:
        nominal = dict(zip(model.coordinates, model.nominal_configuration, strict=True))
        at_rest = [float(e.subs(nominal)) for e in Phi]
        trajectory = RestToRest(at_rest, at_rest, 1.0)
    output_names = [o if isinstance(o, str) and o.isidentifier() else f"y{i + 1}" for i, o in enumerate(outputs)]
    return ServoConstraintProblem(model, Phi, trajectory, output_names=output_names)
