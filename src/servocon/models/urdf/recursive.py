"""Recursive Newton-Euler inverse dynamics of a kinematic tree, from one small CasADi function per link.

``tree_inverse_dynamics(tree, names, gravity)`` is ``(q, v, a) -> M(q) a + k(q, v) - Q_gravity(q)``: the joint
forces of eq. (1) without the springs and dampers.  It is an MX function that calls, for every joint, the SX
function of the joint's type (revolute, prismatic or fixed; the link's numbers are an input, so all joints of a
type call the same function) for the forward pass of the link's motion and its d'Alembert wrench, and one for
the backward pass that carries a link's wrench to its parent.  The formulations call it on SX, which inlines
it: an expression whose size grows linearly with the number of joints, where ``M a + k`` from the matrices grows
like its square and more (a 6-joint chain: 1,900 operations against 5,900, a 12-joint one 4,300 against
17,400), and the step Jacobian that CasADi derives from it shrinks alike (benchmarks/results-urdf.md).

Quantities of a link are in its own frame (the URDF child frame, whose origin is on the joint axis): angular
velocity ``w``, angular acceleration ``dw`` and the acceleration ``a`` of the origin; gravity enters as the
root's acceleration ``-g`` (Featherstone, *Rigid Body Dynamics Algorithms*, 2008, Sect. 5.3).
"""

from __future__ import annotations

import dataclasses
from functools import cache

import casadi as ca
import numpy as np

from servocon.models.urdf.tree import KinematicTree

# A joint's numbers: origin rotation (9, column-major) and translation (3) in the parent frame, unit axis (3) in
# the joint frame, the child link's mass (1), centre of mass (3) and inertia about it (9) in the link frame.
JOINT_NUMBERS = 28
MOTION = 9  # (w, dw, a)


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
    """``(numbers, parent motion, q, qd, qdd) -> (motion, frame, wrench)`` of a joint of ``kind``: the link's
    motion, its frame in the parent's, and its d'Alembert force and moment about the link origin."""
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
    motion, frame = ca.vertcat(w_link, dw_link, a_link), ca.vertcat(ca.vec(rotation), origin)
    return ca.Function(f"{kind}_link", [numbers, parent, q, qd, qdd], [motion, frame, ca.vertcat(force, moment)])


@cache
def backward_piece() -> ca.Function:
    """``(frame, wrench) -> wrench in the parent``: a link's wrench (about its origin, in its frame) as the parent
    sees it (about the parent's origin, in the parent frame)."""
    frame, wrench = ca.SX.sym("frame", 12), ca.SX.sym("wrench", 6)
    rotation, origin = ca.reshape(frame[0:9], 3, 3), frame[9:12]
    force = ca.mtimes(rotation, wrench[0:3])
    moved = ca.vertcat(force, ca.mtimes(rotation, wrench[3:6]) + _cross(origin, force))
    return ca.Function("link_to_parent", [frame, wrench], [moved])


def joint_numbers(tree: KinematicTree, joint) -> np.ndarray:
    """The :data:`JOINT_NUMBERS` of ``joint``: its origin and axis, its child link's inertial data."""
    link = tree.links[joint.child]
    turn, centre = link.origin[:3, :3], link.origin[:3, 3]
    inertia = turn @ link.inertia @ turn.T  # about the centre of mass, in the link frame
    origin = joint.origin
    return np.concatenate(
        [origin[:3, :3].ravel(order="F"), origin[:3, 3], joint.axis, [link.mass], centre, inertia.ravel(order="F")]
    )


def tree_inverse_dynamics(tree: KinematicTree, names: list[str], gravity) -> ca.Function:
    """``(q, v, a) -> M a + k - Q_gravity`` of ``tree`` with the moving joints ``names`` (the coordinates' order)
    and ``gravity`` (3 numbers, world; zero gravity and ``v = 0`` give ``M a``)."""
    n = len(names)
    q, v, a = ca.MX.sym("q", n), ca.MX.sym("v", n), ca.MX.sym("a", n)
    index = {name: i for i, name in enumerate(names)}
    motion = {tree.root: ca.MX(ca.DM(np.concatenate([np.zeros(6), -np.asarray(gravity, dtype=float)])))}
    frames, wrenches = {}, {}
    for joint in _massive(tree):
        kind = "revolute" if joint.type == "continuous" else joint.type
        i = index.get(joint.name)
        local = (q[i], v[i], a[i]) if i is not None else (0.0, 0.0, 0.0)
        motion[joint.child], frames[joint.child], wrenches[joint.child] = forward_piece(kind)(
            ca.DM(joint_numbers(tree, joint)), motion[joint.parent], *local
        )
    forces = [ca.MX(0)] * n
    for joint in reversed(_massive(tree)):  # children before parents: each link's wrench is complete
        child, parent = joint.child, joint.parent
        if joint.name in index:
            part = slice(0, 3) if joint.type == "prismatic" else slice(3, 6)  # force or moment along the axis
            forces[index[joint.name]] = ca.mtimes(ca.DM(joint.axis).T, wrenches[child][part])
        if parent != tree.root:
            wrenches[parent] = wrenches[parent] + backward_piece()(frames[child], wrenches[child])
    return ca.Function("tree_inverse_dynamics", [q, v, a], [ca.vertcat(*forces)], ["q", "v", "a"], ["tau"])


def _massive(tree: KinematicTree) -> list:
    """The joints whose child link carries mass, itself or beyond it (the others move nothing that weighs)."""
    subtree_mass = {name: link.mass for name, link in tree.links.items()}
    for joint in reversed(tree.joints):
        subtree_mass[joint.parent] += subtree_mass[joint.child]
    return [joint for joint in tree.joints if subtree_mass[joint.child] > 0]


def with_tree_dynamics(problem, tree: KinematicTree, gravity, joint_forces):
    """``problem`` (of the robot ``tree``) whose compiled functions carry ``inverse_dynamics(q, v, a, p) = M a + k
    - g`` (:func:`tree_inverse_dynamics` minus ``joint_forces``, the sympy vector of the springs' and dampers'
    generalized forces: the part of ``g`` beside gravity) and ``mass_times(q, x) = M x``."""
    from servocon.problem.definition import ServoConstraintProblem
    from servocon.symbolic.to_casadi import to_casadi

    compiled, model = problem.compiled, problem.model
    names = [str(s) for s in model.coordinates]
    if names != [j.name for j in tree.moving_joints]:
        # Joints that are no coordinates (held at a value, or following another joint) are not in the recursion
        # (it would hold them at 0): such a model keeps the equations of motion of its matrices.
        return problem
    symbols = {s: compiled.q[i] for i, s in enumerate(model.coordinates)}
    symbols.update({s: compiled.v[i] for i, s in enumerate(model.velocities)})
    symbols.update({s: compiled.p[i] for i, s in enumerate(model.parameters)})
    joint = ca.Function("joint_forces", [compiled.q, compiled.v, compiled.p], [to_casadi(joint_forces, symbols)])
    rigid, inertia = tree_inverse_dynamics(tree, names, gravity), tree_inverse_dynamics(tree, names, (0, 0, 0))
    f = compiled.q.numel()
    q, v, a, p = ca.MX.sym("q", f), ca.MX.sym("v", f), ca.MX.sym("a", f), ca.MX.sym("p", compiled.p.numel())
    inverse_dynamics = ca.Function("inverse_dynamics", [q, v, a, p], [rigid(q, v, a) - joint(q, v, p)])
    mass_times = ca.Function("mass_times", [q, a], [inertia(q, ca.DM.zeros(len(names)), a)])
    return ServoConstraintProblem(
        model,
        problem.output_function,
        problem.trajectory,
        parameters=problem.parameters,
        output_names=problem.output_names,
        name=problem.name,
        default_t_end=problem.default_t_end,
        default_formulation=problem.default_formulation,
        _compiled=dataclasses.replace(compiled, inverse_dynamics=inverse_dynamics, mass_times=mass_times),
    )
