"""Recursive Newton-Euler inverse dynamics of a kinematic tree, as CasADi functions called once per link.

``tree_inverse_dynamics(tree, names, gravity)`` is ``(q, v, a) -> M(q) a + k(q, v) - Q_gravity(q)``: the joint
forces of eq. (1) without the springs and dampers.  It is an MX function that calls, for every joint, one small
SX function of the joint's type (revolute, prismatic or fixed; the link's numbers are an input, so every joint
of a type calls the same function) for the forward pass of the link's motion and its d'Alembert wrench, and
one for the backward pass that carries a link's wrench to its parent.  The generated C therefore holds a few
small functions whatever the number of joints, and the calls grow linearly with it.

Its Jacobian (with respect to ``q``, ``v`` and ``a``; the ``a`` block is ``M``) is chained by hand from the
Jacobians of the same per-link functions: a forward sweep carries the derivatives of each link's motion, the
backward sweep those of the wrenches.  CasADi uses it for every derivative of a call (``custom_jacobian``),
so no function is differentiated in many directions at once.  Called on SX (the Python loop, the analysis),
the MX function is inlined and differentiated by CasADi as usual.

Quantities of a link are in its own frame (the URDF child frame, whose origin is on the joint axis): angular
velocity ``w``, angular acceleration ``dw`` and the acceleration ``a`` of the origin; gravity enters as the
root's acceleration ``-g`` (Featherstone, *Rigid Body Dynamics Algorithms*, 2008, Sect. 5.3).
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from servocon.models.urdf.tree import KinematicTree

# A joint's numbers: origin rotation (9, column-major) and translation (3) in the parent frame, unit axis (3) in
# the joint frame, the child link's mass (1), centre of mass (3) and inertia about it (9) in the link frame.
JOINT_NUMBERS = 28
MOTION, FRAME, WRENCH = 9, 12, 6  # (w, dw, a), (rotation to the parent, origin in the parent), (force, moment)


def _cross(a, b):
    return ca.vertcat(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _rotation(axis, angle):
    """Rodrigues' formula, as :func:`servocon.models.urdf.kinematics.joint_rotation`."""
    c, s = ca.cos(angle), ca.sin(angle)
    skew = ca.vertcat(
        ca.horzcat(0, -axis[2], axis[1]), ca.horzcat(axis[2], 0, -axis[0]), ca.horzcat(-axis[1], axis[0], 0)
    )
    return c * ca.SX.eye(3) + s * skew + (1 - c) * ca.mtimes(axis, axis.T)


@cache
def forward_piece(kind: str) -> ca.Function:
    """``(numbers, parent motion, q, qd, qdd) -> (motion, frame, wrench, Jacobian)`` of a joint of ``kind``;
    the Jacobian (27 x 12) is that of ``(motion, frame, wrench)`` with respect to ``(parent motion, q, qd,
    qdd)``.  The wrench is the link's d'Alembert force and its moment about the link origin."""
    numbers, parent = ca.SX.sym("numbers", JOINT_NUMBERS), ca.SX.sym("parent", MOTION)
    q, qd, qdd = ca.SX.sym("q"), ca.SX.sym("qd"), ca.SX.sym("qdd")
    R0, p0, axis = ca.reshape(numbers[0:9], 3, 3), numbers[9:12], numbers[12:15]
    mass, centre, inertia = numbers[15], numbers[16:19], ca.reshape(numbers[19:28], 3, 3)
    w, dw, a = parent[0:3], parent[3:6], parent[6:9]
    rotation, origin = R0, p0
    if kind == "revolute":
        rotation = ca.mtimes(R0, _rotation(axis, q))
    elif kind == "prismatic":
        origin = p0 + ca.mtimes(R0, axis) * q
    back = rotation.T  # parent frame -> link frame
    a_link = ca.mtimes(back, a + _cross(dw, origin) + _cross(w, _cross(w, origin)))
    w_link, dw_link = ca.mtimes(back, w), ca.mtimes(back, dw)
    if kind == "revolute":
        dw_link = dw_link + axis * qdd + _cross(w_link, axis * qd)
        w_link = w_link + axis * qd
    elif kind == "prismatic":
        a_link = a_link + 2 * _cross(w_link, axis * qd) + axis * qdd
    a_centre = a_link + _cross(dw_link, centre) + _cross(w_link, _cross(w_link, centre))
    force = mass * a_centre
    moment = ca.mtimes(inertia, dw_link) + _cross(w_link, ca.mtimes(inertia, w_link)) + _cross(centre, force)
    outputs = ca.vertcat(w_link, dw_link, a_link, ca.vec(rotation), origin, force, moment)
    jacobian = ca.jacobian(outputs, ca.vertcat(parent, q, qd, qdd))
    return ca.Function(
        f"{kind}_link",
        [numbers, parent, q, qd, qdd],
        [outputs[:MOTION], outputs[MOTION : MOTION + FRAME], outputs[MOTION + FRAME :], jacobian],
    )


@cache
def backward_piece() -> ca.Function:
    """``(frame, wrench) -> (wrench in the parent, Jacobian 6 x 18)``: a link's wrench (about its origin, in its
    frame) as the parent sees it (about the parent's origin, in the parent frame)."""
    frame, wrench = ca.SX.sym("frame", FRAME), ca.SX.sym("wrench", WRENCH)
    rotation, origin = ca.reshape(frame[0:9], 3, 3), frame[9:12]
    force = ca.mtimes(rotation, wrench[0:3])
    moved = ca.vertcat(force, ca.mtimes(rotation, wrench[3:6]) + _cross(origin, force))
    return ca.Function("link_to_parent", [frame, wrench], [moved, ca.jacobian(moved, ca.vertcat(frame, wrench))])


def joint_numbers(tree: KinematicTree, joint) -> np.ndarray:
    """The :data:`JOINT_NUMBERS` of ``joint``: its origin and axis, its child link's inertial data."""
    link = tree.links[joint.child]
    turn, centre = link.origin[:3, :3], link.origin[:3, 3]
    inertia = turn @ link.inertia @ turn.T  # about the centre of mass, in the link frame
    origin = joint.origin
    return np.concatenate(
        [origin[:3, :3].ravel(order="F"), origin[:3, 3], joint.axis, [link.mass], centre, inertia.ravel(order="F")]
    )


def _sweeps(tree: KinematicTree, names: list[str], gravity, q, v, a, with_jacobian: bool):
    """The joint forces (n) and, ``with_jacobian``, their Jacobian (n x 3n) with respect to ``(q, v, a)``."""
    n = len(names)
    index = {name: i for i, name in enumerate(names)}
    motion = {tree.root: ca.MX(ca.DM(np.concatenate([np.zeros(6), -np.asarray(gravity, dtype=float)])))}
    d_motion = {tree.root: ca.MX(MOTION, 3 * n)}
    frames, d_frames, wrenches, d_wrenches = {}, {}, {}, {}
    for joint in tree.joints:
        kind = "revolute" if joint.type == "continuous" else joint.type
        i = index.get(joint.name)
        local = (q[i], v[i], a[i]) if i is not None else (0.0, 0.0, 0.0)
        child, parent = joint.child, joint.parent
        motion[child], frames[child], wrenches[child], jacobian = forward_piece(kind)(
            ca.DM(joint_numbers(tree, joint)), motion[parent], *local
        )
        if with_jacobian:
            d_all = ca.mtimes(jacobian[:, :MOTION], d_motion[parent])
            if i is not None:
                select = ca.DM.zeros(3, 3 * n)
                for row, column in enumerate((i, n + i, 2 * n + i)):
                    select[row, column] = 1.0
                d_all += ca.mtimes(jacobian[:, MOTION:], select)
            d_motion[child] = d_all[:MOTION, :]
            d_frames[child], d_wrenches[child] = d_all[MOTION : MOTION + FRAME, :], d_all[MOTION + FRAME :, :]
    forces, d_forces = [None] * n, [None] * n
    for joint in reversed(tree.joints):  # children before parents: each link's wrench is complete
        child, parent = joint.child, joint.parent
        i = index.get(joint.name)
        if i is not None:
            part = slice(0, 3) if joint.type == "prismatic" else slice(3, 6)  # force or moment along the axis
            axis = ca.DM(joint.axis).T
            forces[i] = ca.mtimes(axis, wrenches[child][part])
            if with_jacobian:
                d_forces[i] = ca.mtimes(axis, d_wrenches[child][part, :])
        if parent == tree.root:
            continue
        moved, jacobian = backward_piece()(frames[child], wrenches[child])
        wrenches[parent] = wrenches[parent] + moved
        if with_jacobian:
            d_wrenches[parent] = (
                d_wrenches[parent]
                + ca.mtimes(jacobian[:, :FRAME], d_frames[child])
                + ca.mtimes(jacobian[:, FRAME:], d_wrenches[child])
            )
    tau = ca.vertcat(*forces)
    return (tau, ca.vertcat(*d_forces)) if with_jacobian else (tau, None)


def tree_inverse_dynamics(tree: KinematicTree, names: list[str], gravity) -> ca.Function:
    """``(q, v, a) -> M a + k - Q_gravity`` of ``tree`` with the moving joints ``names`` (the coordinates' order)
    and ``gravity`` (3 numbers, world); its Jacobian is the hand-chained one (see the module's docstring)."""
    n = len(names)
    q, v, a = ca.MX.sym("q", n), ca.MX.sym("v", n), ca.MX.sym("a", n)
    tau, _ = _sweeps(tree, names, gravity, q, v, a, with_jacobian=False)
    q_, v_, a_ = ca.MX.sym("q", n), ca.MX.sym("v", n), ca.MX.sym("a", n)
    _, jacobian = _sweeps(tree, names, gravity, q_, v_, a_, with_jacobian=True)
    blocks = [ca.densify(jacobian[:, k * n : (k + 1) * n]) for k in range(3)]
    custom = ca.Function("jac_tree_inverse_dynamics", [q_, v_, a_, ca.MX.sym("out", n)], blocks)
    # jac_penalty 0: every derivative of a call goes through this Jacobian (times the seeds), never through
    # forward sweeps of the per-link functions in many directions (C that grows with them).
    options = {"custom_jacobian": custom, "jac_penalty": 0, "never_inline": True}
    return ca.Function("tree_inverse_dynamics", [q, v, a], [tau], ["q", "v", "a"], ["tau"], options)
