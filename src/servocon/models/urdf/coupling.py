"""Coupled and locked joints of a URDF tree: ``<mimic>`` relations as passive constraints, and joints locked at
a value.

A joint with ``<mimic joint="J" multiplier="a" offset="b"/>`` keeps its coordinate; the relation
``q_mimic = a q_J + b`` becomes the passive holonomic constraint ``q_mimic - (a q_J + b) = 0`` named
``mimic_<joint>`` (:mod:`servocon.model.constraints`), whose reaction is the force or torque that couples the
two joints.  A joint locked at a value (``from_urdf(locked={joint: value})``) loses its coordinate: it becomes a
fixed joint whose origin includes its motion at that value, as Pinocchio's ``buildReducedModel`` does; the joints
that mimic it are locked with it, at ``a value + b``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np
import sympy as sp
from scipy.spatial.transform import Rotation

from servocon.checks import is_real
from servocon.exceptions import ModelError
from servocon.models.urdf.kinematics import exact
from servocon.models.urdf.tree import MOVING_JOINT_TYPES, KinematicTree, TreeJoint

__all__ = ["checked_mimics", "locked_tree", "mimic_constraints", "mimic_name"]


def mimic_name(joint: str) -> str:
    """The name of the constraint (and of its reaction) of the joint ``joint`` that mimics another."""
    return f"mimic_{joint}"


def checked_mimics(tree: KinematicTree) -> dict[str, tuple[str, float, float]]:
    """``{mimic joint: (joint it follows, multiplier, offset)}`` of the tree, refused with ModelError for a mimic
    of an unknown joint, of itself, of a fixed joint, by a fixed joint, and for a cycle of mimics."""
    by_name = {joint.name: joint for joint in tree.joints}
    moving = [joint.name for joint in tree.moving_joints]
    mimics = {}
    for joint in tree.joints:
        if joint.mimic is None:
            continue
        followed, multiplier, offset = joint.mimic
        where = f"Joint '{joint.name}' mimics '{followed}'"
        if joint.type not in MOVING_JOINT_TYPES:
            raise ModelError(f"{where}, but it is a fixed joint: it has no coordinate to couple. Remove its <mimic>.")
        if followed == joint.name:
            raise ModelError(f"{where}, itself: a mimic relates two joints. Name the joint it follows.")
        if followed not in by_name:
            raise ModelError(f"{where}, which the URDF does not define; its moving joints: {', '.join(moving)}.")
        if by_name[followed].type not in MOVING_JOINT_TYPES:
            raise ModelError(
                f"{where}, a fixed joint, which has no coordinate to follow. Give the mimic's value as the joint's "
                "origin (make it fixed too), or let it mimic a moving joint."
            )
        mimics[joint.name] = (followed, multiplier, offset)
    for start in mimics:
        chain, current = [start], start
        while current in mimics:
            current = mimics[current][0]
            if current in chain:
                cycle = chain[chain.index(current) :] + [current]
                raise ModelError(
                    f"The mimic joints {' -> '.join(cycle)} follow each other in a cycle: no joint of it moves on its "
                    "own. Remove one <mimic> of the cycle."
                )
            chain.append(current)
    return mimics


def mimic_constraints(mimics, coordinates: Mapping[str, sp.Symbol]) -> dict[str, sp.Expr]:
    """The passive constraints ``q_mimic - (multiplier q_joint + offset) = 0`` by name (:func:`mimic_name`), with
    the URDF's numbers as exact rationals (as the kinematics has them)."""
    return {
        mimic_name(joint): coordinates[joint] - (exact(multiplier) * coordinates[followed] + exact(offset))
        for joint, (followed, multiplier, offset) in mimics.items()
    }


def _locked_values(tree: KinematicTree, locked: Mapping, mimics) -> dict[str, float]:
    """The value of every joint to lock: those ``locked`` names, and the joints that mimic them (transitively)."""
    if not isinstance(locked, Mapping):
        raise ModelError(f"locked must be a mapping {{joint: value}}, got {type(locked).__name__}.")
    moving = {joint.name: joint for joint in tree.moving_joints}
    unknown = [str(name) for name in locked if name not in moving]
    if unknown:
        raise ModelError(
            f"locked names {', '.join(unknown)}, which are no moving joints of the URDF; its moving joints: "
            f"{', '.join(moving) or 'none'}."
        )
    values = {}
    for name, value in locked.items():
        if name in mimics:
            raise ModelError(
                f"locked names joint '{name}', which mimics '{mimics[name][0]}': its value follows from that "
                f"joint. Lock '{mimics[name][0]}' instead (its mimics are locked with it)."
            )
        if not (is_real(value) and math.isfinite(value)):
            raise ModelError(f"locked['{name}'] must be a finite number (the joint's value), got {value!r}.")
        values[name] = float(value)
    why = dict.fromkeys(values, "")
    changed = True
    while changed:  # a joint that mimics a locked joint is locked with it (a mimic of a mimic: in turn)
        changed = False
        for joint, (followed, multiplier, offset) in mimics.items():
            if followed in values and joint not in values:
                values[joint] = multiplier * values[followed] + offset
                why[joint] = f" (it mimics '{followed}': {multiplier:g} * {values[followed]:g} + {offset:g})"
                changed = True
    for name, value in values.items():
        limits = moving[name].limits
        if limits is not None and not limits[0] <= value <= limits[1]:
            raise ModelError(
                f"Joint '{name}' would be locked at {value:g}{why[name]}, outside its URDF limits [{limits[0]:g}, "
                f"{limits[1]:g}]; lock it at a value within them."
            )
    if len(values) == len(moving):
        raise ModelError(
            f"locked fixes every moving joint ({', '.join(moving)}): nothing would move. Leave at least one joint free."
        )
    return values


def _joint_motion(joint: TreeJoint, value: float) -> np.ndarray:
    """The 4x4 transform of ``joint`` at ``value`` in its own frame: a rotation about the axis (revolute,
    continuous) or a translation along it (prismatic)."""
    motion = np.eye(4)
    if joint.type == "prismatic":
        motion[:3, 3] = joint.axis * value
    else:
        motion[:3, :3] = Rotation.from_rotvec(joint.axis * value).as_matrix()
    return motion


def locked_tree(tree: KinematicTree, locked: Mapping | None, mimics) -> tuple[KinematicTree, dict[str, float]]:
    """The tree with the ``locked`` joints (and the joints that mimic them) turned into fixed joints at their
    values, and those values by joint name; the tree itself when nothing is locked."""
    if not locked:
        return tree, {}
    values = _locked_values(tree, locked, mimics)
    joints = tuple(
        dataclasses.replace(joint, type="fixed", origin=joint.origin @ _joint_motion(joint, values[joint.name]),
                            limits=None, effort=None, velocity=None, mimic=None)
        if joint.name in values else joint
        for joint in tree.joints
    )  # fmt: skip
    return dataclasses.replace(tree, joints=joints), values
