"""Frames, kinetic and potential energy of a kinematic tree, built symbolically in sympy.

Every link frame is ``T_link = T_parent * T_origin * T_joint(q)`` with the joint's origin from the URDF
(xyz, rpy) and the joint motion about (revolute, continuous) or along (prismatic) its unit axis.  The
numbers of the URDF become exact rationals of their decimal text (0.1 is 1/10), so that sympy's
simplification in :meth:`servocon.MechanicalModel.from_lagrangian` sees exact coefficients; their values
differ from the doubles by less than one rounding.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import sympy as sp

from servocon.urdf.tree import KinematicTree


def exact(value: float) -> sp.Rational:
    """The rational of the shortest decimal text of ``value`` (``0.1`` -> 1/10)."""
    return sp.Rational(repr(float(value)))


def exact_matrix(values: np.ndarray) -> sp.Matrix:
    return sp.Matrix([[exact(x) for x in row] for row in np.atleast_2d(values)])


def _skew(a: sp.Matrix) -> sp.Matrix:
    return sp.Matrix([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def joint_motion(joint_type: str, axis: sp.Matrix, q: sp.Symbol) -> tuple[sp.Matrix, sp.Matrix]:
    """Rotation and translation of a joint at coordinate ``q`` (Rodrigues' formula for the rotation)."""
    if joint_type == "prismatic":
        return sp.eye(3), axis * q
    rotation = sp.cos(q) * sp.eye(3) + sp.sin(q) * _skew(axis) + (1 - sp.cos(q)) * axis * axis.T
    return rotation, sp.zeros(3, 1)


@dataclass(frozen=True)
class Frame:
    """A link frame in the world: rotation ``R`` (3x3), position ``p`` (3x1), angular velocity in the frame."""

    rotation: sp.Matrix
    position: sp.Matrix
    angular_velocity: sp.Matrix  # in link coordinates


def link_frames(tree: KinematicTree, coordinates: dict[str, sp.Symbol], velocities: dict[str, sp.Symbol]):
    """The :class:`Frame` of every link, by name; the root is the world frame."""
    frames = {tree.root: Frame(sp.eye(3), sp.zeros(3, 1), sp.zeros(3, 1))}
    for joint in tree.joints:
        parent = frames[joint.parent]
        origin_rotation = exact_matrix(joint.origin[:3, :3])
        origin_position = exact_matrix(joint.origin[:3, 3:4])
        rotation, position = origin_rotation, origin_position
        omega = origin_rotation.T * parent.angular_velocity
        if joint.name in coordinates:
            axis = exact_matrix(joint.axis.reshape(3, 1))
            q, v = coordinates[joint.name], velocities[joint.name]
            motion_rotation, motion_position = joint_motion(joint.type, axis, q)
            position = origin_position + origin_rotation * motion_position
            rotation = origin_rotation * motion_rotation
            omega = motion_rotation.T * omega
            if joint.type != "prismatic":
                omega = omega + axis * v
        frames[joint.child] = Frame(
            parent.rotation * rotation, parent.position + parent.rotation * position, omega.applyfunc(sp.expand)
        )
    return frames


def energies(
    tree: KinematicTree, frames: dict[str, Frame], q: Sequence[sp.Symbol], v: Sequence[sp.Symbol], gravity
) -> tuple[sp.Expr, sp.Expr]:
    """Kinetic energy ``T(q, v)`` and gravity's potential energy ``V(q)`` of all links."""
    qv, vv = sp.Matrix(q), sp.Matrix(v)
    g = exact_matrix(np.asarray(gravity, dtype=float).reshape(3, 1))
    kinetic, potential = sp.Integer(0), sp.Integer(0)
    for name, link in tree.links.items():
        if link.mass == 0 and not np.any(link.inertia):
            continue
        frame = frames[name]
        mass = exact(link.mass)
        centre = frame.position + frame.rotation * exact_matrix(link.origin[:3, 3:4])
        velocity = centre.jacobian(qv) * vv
        # The inertia tensor about the centre of mass, turned from the centre-of-mass frame to the link frame.
        com_rotation = exact_matrix(link.origin[:3, :3])
        inertia = com_rotation * exact_matrix(link.inertia) * com_rotation.T
        omega = frame.angular_velocity
        kinetic += mass * (velocity.T * velocity)[0] / 2 + (omega.T * inertia * omega)[0] / 2
        potential += -mass * (g.T * centre)[0]
    return kinetic, potential
