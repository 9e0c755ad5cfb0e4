"""Equations of motion of a kinematic tree, straight from its kinematics: no Lagrangian to differentiate.

With the geometric Jacobians of every link (``J_v`` of its centre of mass, ``J_w`` of its angular velocity,
both in the world frame) the terms of eq. (1) are sums over the links:

* ``M = sum m J_v^T J_v + J_w^T I J_w`` (``I`` the inertia about the centre, in the world frame),
* ``k = sum J_v^T m a_c + J_w^T (I alpha + w x I w)``, where ``a_c`` and ``alpha`` are the accelerations of
  the centre and of the body at zero joint accelerations (the velocity-product terms, found by a forward
  recursion like that of recursive Newton-Euler),
* ``g = sum J_v^T m g_vec`` (gravity) plus the springs and dampers on the joints.

A Jacobian column of a revolute joint is its world axis ``a`` (angular) and ``a x (c - o)`` (linear, ``o`` a
point on the axis); of a prismatic joint ``0`` and ``a``.  Nothing is differentiated, expanded or simplified:
the expressions share their sub-expressions (each link's rotation is built once from its parent's), so
their size grows like a power of the number of joints, not exponentially, and CasADi keeps that sharing
(:mod:`servocon.symbolic.to_casadi`).  The mass matrix is built symmetric (the lower triangle is the upper one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from servocon.models.urdf.kinematics import exact, exact_matrix, joint_rotation
from servocon.models.urdf.tree import KinematicTree


@dataclass(frozen=True)
class Body:
    """A link's frame in the world, its velocity-product accelerations and its Jacobian columns.

    ``columns`` lists, for every moving joint between the root and the link, ``(index, type, axis, point)``:
    the coordinate's index, the joint type, its unit axis in the world and a point on it (world)."""

    rotation: sp.Matrix
    position: sp.Matrix
    angular_velocity: sp.Matrix
    angular_bias: sp.Matrix  # angular acceleration at zero joint accelerations
    origin_bias: sp.Matrix  # acceleration of the link frame's origin at zero joint accelerations
    columns: tuple


def _cross(a: sp.Matrix, b: sp.Matrix) -> sp.Matrix:
    return sp.Matrix([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def bodies(tree: KinematicTree, coordinates: dict[str, sp.Symbol], velocities: dict[str, sp.Symbol]):
    """The :class:`Body` of every link, by name; the root is the world frame, at rest."""
    zero = sp.zeros(3, 1)
    index = {name: i for i, name in enumerate(coordinates)}
    result = {tree.root: Body(sp.eye(3), zero, zero, zero, zero, ())}
    for joint in tree.joints:
        parent = result[joint.parent]
        fixed_rotation = parent.rotation * exact_matrix(joint.origin[:3, :3])
        offset = parent.rotation * exact_matrix(joint.origin[:3, 3:4])  # parent origin -> joint origin, world
        w, alpha = parent.angular_velocity, parent.angular_bias
        rotation, angular_velocity, angular_bias, columns = fixed_rotation, w, alpha, parent.columns
        velocity_terms = zero  # what a joint rate adds to the origin's acceleration beyond the parent's motion
        if joint.name in coordinates:
            q, v = coordinates[joint.name], velocities[joint.name]
            local_axis = exact_matrix(joint.axis.reshape(3, 1))
            axis = fixed_rotation * local_axis
            if joint.type == "prismatic":
                offset = offset + axis * q
                # d/dt (axis q) = w x (axis q) + axis v: its rate adds the Coriolis term 2 w x axis v.
                velocity_terms = 2 * _cross(w, axis) * v
            else:  # a revolute joint turns the child about the joint origin
                rotation = fixed_rotation * joint_rotation(local_axis, q)
                angular_velocity = w + axis * v
                angular_bias = alpha + _cross(w, axis) * v  # the axis turns with the parent
        position = parent.position + offset
        origin_bias = parent.origin_bias + _cross(alpha, offset) + _cross(w, _cross(w, offset)) + velocity_terms
        if joint.name in coordinates:
            columns = (*columns, (index[joint.name], joint.type, axis, position))
        result[joint.child] = Body(rotation, position, angular_velocity, angular_bias, origin_bias, columns)
    return result


def rigid_body_terms(tree: KinematicTree, links: dict[str, Body], n: int, gravity) -> tuple[sp.Matrix, ...]:
    """``(M, k, Q_gravity)`` of the tree with ``n`` coordinates: mass matrix, velocity-product forces and the
    generalized forces of gravity (``gravity`` the 3-vector in the world)."""
    g_vector = exact_matrix(np.asarray(gravity, dtype=float).reshape(3, 1))
    M = [[sp.Integer(0)] * n for _ in range(n)]
    k = [sp.Integer(0)] * n
    Q = [sp.Integer(0)] * n
    for name, link in tree.links.items():
        if link.mass == 0 and not np.any(link.inertia):
            continue
        body = links[name]
        mass = exact(link.mass)
        arm = body.rotation * exact_matrix(link.origin[:3, 3:4])  # link origin -> centre of mass, world
        centre = body.position + arm
        w, alpha = body.angular_velocity, body.angular_bias
        centre_bias = body.origin_bias + _cross(alpha, arm) + _cross(w, _cross(w, arm))
        to_world = body.rotation * exact_matrix(link.origin[:3, :3])
        inertia = to_world * exact_matrix(link.inertia) * to_world.T
        force = mass * centre_bias  # d'Alembert force and moment of the link at zero joint accelerations
        moment = inertia * alpha + _cross(w, inertia * w)
        weight = mass * g_vector
        linear, angular = {}, {}
        for i, kind, axis, point in body.columns:
            if kind == "prismatic":
                linear[i], angular[i] = axis, None
            else:
                linear[i], angular[i] = _cross(axis, centre - point), axis
        inertia_axis = {i: inertia * a for i, a in angular.items() if a is not None}
        for i in linear:
            k[i] += (linear[i].T * force)[0]
            Q[i] += (linear[i].T * weight)[0]
            if angular[i] is not None:
                k[i] += (angular[i].T * moment)[0]
            for j in linear:
                if j < i:
                    continue
                entry = mass * (linear[i].T * linear[j])[0]
                if angular[i] is not None and angular[j] is not None:
                    entry += (angular[i].T * inertia_axis[j])[0]
                M[i][j] += entry
    for i in range(n):
        for j in range(i):
            M[i][j] = M[j][i]
    return sp.Matrix(M), sp.Matrix(k), sp.Matrix(Q)
