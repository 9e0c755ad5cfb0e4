"""The kinematic tree of a URDF file, read by yourdfpy (never parsed by hand).

:func:`read_tree` returns the moving joints in tree order (parents before children), the links with their
inertial data, and for every link the chain of joints (moving and fixed) from the root.  Fixed joints carry
no coordinate: their child link moves with the parent, so its inertia adds to the parent's body and its
frame (``tool0``) is a frame of the parent.
"""

from __future__ import annotations

import io
import keyword
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from servocon.exceptions import ModelError, ServoconWarning
from servocon.models.urdf.document import checked_document
from servocon.symbolic.expressions import CONSTANTS, FUNCTIONS

MOVING_JOINT_TYPES = ("revolute", "continuous", "prismatic")
SUPPORTED_JOINT_TYPES = (*MOVING_JOINT_TYPES, "fixed")
# Joint names become coordinate names read by the allow-list parser: ASCII identifiers only.
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z", re.ASCII)


@dataclass(frozen=True)
class TreeJoint:
    """One joint: its type, the parent and child links, the origin (4x4) and the unit axis in the joint frame."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    damping: float
    limits: tuple[float, float] | None = None  # <limit lower upper> of revolute and prismatic joints
    # <limit effort velocity>: the drive's largest |force or torque| and the joint's largest |speed| (None: not given)
    effort: float | None = None
    velocity: float | None = None
    # <mimic joint multiplier offset>: (the joint mimicked, multiplier, offset), a passive constraint (docs/urdf.md)
    mimic: tuple[str, float, float] | None = None


@dataclass(frozen=True)
class TreeLink:
    """One link with its inertial data (``mass`` 0 and no ``origin`` when the URDF gives no <inertial>)."""

    name: str
    mass: float
    origin: np.ndarray  # pose of the centre of mass frame in the link frame
    inertia: np.ndarray  # 3x3 about the centre of mass, in the centre-of-mass frame


@dataclass(frozen=True)
class KinematicTree:
    root: str
    joints: tuple[TreeJoint, ...]  # every joint, parents before children
    links: dict[str, TreeLink]

    @property
    def moving_joints(self) -> list[TreeJoint]:
        return [j for j in self.joints if j.type in MOVING_JOINT_TYPES]


def _load(path: str | Path):
    try:
        import yourdfpy
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ModelError(
            "Reading URDF files needs yourdfpy and defusedxml: install servocon[robotics] "
            "(pip install 'servocon[robotics]')."
        ) from exc
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        raise ModelError(f"URDF file '{path}' does not exist; give the path of a .urdf file.")
    data = checked_document(path)  # the bytes yourdfpy reads: checked, and read once (no second look at the path)
    try:
        return yourdfpy.URDF.load(
            io.BytesIO(data), build_scene_graph=False, load_meshes=False, load_collision_meshes=False
        )
    except Exception as exc:  # yourdfpy raises lxml, ValueError and its own errors for malformed files
        raise ModelError(f"URDF file '{path}' could not be read: {exc}. Check that it is a well-formed URDF.") from exc


def _checked_joint(joint) -> TreeJoint:
    if joint.type not in SUPPORTED_JOINT_TYPES:
        raise ModelError(
            f"Joint '{joint.name}' has type '{joint.type}'; servocon supports {', '.join(SUPPORTED_JOINT_TYPES)} "
            f"joints. Replace it by a chain of those joints or make it fixed."
        )
    if joint.type in MOVING_JOINT_TYPES and not _IDENTIFIER.match(joint.name):
        raise ModelError(
            f"Joint name '{joint.name}' is not an identifier (letters, digits, _); servocon uses joint names as "
            f"coordinate names. Rename the joint."
        )
    origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=float)
    axis = np.array([1.0, 0.0, 0.0]) if joint.axis is None else np.asarray(joint.axis, dtype=float)
    norm = float(np.linalg.norm(axis))
    if joint.type in MOVING_JOINT_TYPES and not (np.isfinite(norm) and norm > 0):
        raise ModelError(f"Joint '{joint.name}' has the axis {axis.tolist()}; give a nonzero axis.")
    damping = 0.0
    if joint.dynamics is not None and joint.dynamics.damping is not None:
        damping = float(joint.dynamics.damping)
    limits = _limits(joint) if joint.type in ("revolute", "prismatic") else None  # continuous: none (URDF)
    # Effort and velocity of 0 (or absent) are read as "not given": hand-written URDFs put 0 there.
    given = [None if joint.limit is None else getattr(joint.limit, key, None) for key in ("effort", "velocity")]
    effort, velocity = (None if value in (None, 0) else float(value) for value in given)
    mimic = joint.mimic and (joint.mimic.joint, float(joint.mimic.multiplier), float(joint.mimic.offset))
    return TreeJoint(
        joint.name, joint.type, joint.parent, joint.child, origin, axis / norm, damping, limits, effort, velocity, mimic
    )


def _limits(joint) -> tuple[float, float] | None:
    """``(lower, upper)`` of a revolute or prismatic joint, with the URDF specification's default 0 for a
    missing ``lower`` or ``upper`` (said in a warning, never dropped); a joint whose range is empty or a point
    is refused."""
    if joint.limit is None:
        return None
    lower, upper = joint.limit.lower, joint.limit.upper
    if lower is None or upper is None:
        missing = " and ".join(side for side, value in (("lower", lower), ("upper", upper)) if value is None)
        lower, upper = (0.0 if lower is None else lower), (0.0 if upper is None else upper)
        warnings.warn(
            f"Joint '{joint.name}' has a <limit> without {missing}; the URDF specification's default 0 is used: "
            f"limits [{lower:g}, {upper:g}].",
            ServoconWarning,
            stacklevel=4,
        )
    if not lower < upper:
        raise ModelError(
            f"Joint '{joint.name}' has the limits [{lower:g}, {upper:g}] (URDF reads a missing lower or upper as 0); "
            f"give lower < upper, or make the joint continuous (no limits) or fixed."
        )
    return float(lower), float(upper)


# Principal moments of inertia are refused when negative, or when one exceeds the sum of the other two, by more
# than this fraction of their sum: URDFs written with 6-7 significant digits (CAD exports) stay accepted.
INERTIA_RELATIVE_TOLERANCE = 1e-6


def _checked_inertia(name: str, mass: float, inertia: np.ndarray) -> None:
    """The 3x3 inertia about the centre of mass is symmetric positive semidefinite, and its principal moments
    obey the triangle inequalities (each at most the sum of the other two): else the link is no body."""
    moments = np.linalg.eigvalsh(inertia)  # ascending; the tensor is symmetric by construction (ixy, ixz, iyz)
    tolerance = INERTIA_RELATIVE_TOLERANCE * max(float(np.sum(np.abs(moments))), np.finfo(float).tiny)
    if moments[0] < -tolerance:
        raise ModelError(
            f"Link '{name}' has an inertia tensor with the negative eigenvalue {moments[0]:.6g} (principal moments "
            f"{', '.join(f'{m:.6g}' for m in moments)}): no body has it. Check ixx ... izz and the signs of "
            f"ixy, ixz, iyz."
        )
    excess = moments[2] - moments[0] - moments[1]
    if excess > tolerance:
        raise ModelError(
            f"Link '{name}' has the principal moments of inertia {', '.join(f'{m:.6g}' for m in moments)}: the "
            f"largest exceeds the sum of the other two by {excess:.6g} (the triangle inequality of a body; smallest "
            f"eigenvalue {moments[0]:.6g}). Check ixx ... izz."
        )
    if mass == 0 and np.any(inertia):
        raise ModelError(f"Link '{name}' has zero mass but a nonzero inertia; give its mass.")


def _checked_link(link) -> TreeLink:
    inertial = link.inertial
    if inertial is None:
        return TreeLink(link.name, 0.0, np.eye(4), np.zeros((3, 3)))
    mass = 0.0 if inertial.mass is None else float(inertial.mass)
    if not (np.isfinite(mass) and mass >= 0):
        raise ModelError(f"Link '{link.name}' has the mass {mass}; give a nonnegative finite <mass value>.")
    if inertial.inertia is None:
        raise ModelError(f"Link '{link.name}' has an <inertial> without <inertia>; give ixx ... izz.")
    origin = np.eye(4) if inertial.origin is None else np.asarray(inertial.origin, dtype=float)
    inertia = np.asarray(inertial.inertia, dtype=float)
    _checked_inertia(link.name, mass, inertia)
    return TreeLink(link.name, mass, origin, inertia)


def read_tree(path: str | Path) -> KinematicTree:
    """The kinematic tree of the URDF file ``path``; ModelError names the element for unsupported content."""
    robot = _load(path).robot
    joints = [_checked_joint(j) for j in robot.joints]
    _refuse_colliding_names([j.name for j in joints if j.type in MOVING_JOINT_TYPES])
    links = {link.name: _checked_link(link) for link in robot.links}
    by_child: dict[str, TreeJoint] = {}
    for joint in joints:
        for end in (joint.parent, joint.child):
            if end not in links:
                raise ModelError(f"Joint '{joint.name}' names the link '{end}', which the URDF does not define.")
        if joint.child in by_child:
            raise ModelError(
                f"Link '{joint.child}' is the child of joints '{by_child[joint.child].name}' and '{joint.name}'; "
                f"a URDF must be a tree (closed loops are not supported)."
            )
        by_child[joint.child] = joint
    roots = [name for name in links if name not in by_child]
    if len(roots) != 1:
        raise ModelError(
            f"The URDF has {len(roots)} root links ({', '.join(roots) or 'none: the joints form a loop'}); "
            f"it must have exactly one."
        )
    ordered: list[TreeJoint] = []
    frontier = [roots[0]]
    while frontier:
        parent = frontier.pop(0)
        for joint in joints:
            if joint.parent == parent:
                ordered.append(joint)
                frontier.append(joint.child)
    if len(ordered) != len(joints):
        unreached = sorted({j.name for j in joints} - {j.name for j in ordered})
        raise ModelError(f"Joints {', '.join(unreached)} are not connected to the root link '{roots[0]}' (a loop).")
    tree = KinematicTree(roots[0], tuple(ordered), links)
    _refuse_massless_motion(tree)
    return tree


# The names servocon makes of a moving joint's name: what each means (docs/urdf.md).
GENERATED_NAMES = {
    "{}": "the coordinate",
    "{}_dot": "the velocity",
    "{}_ddot": "the acceleration",
    "tau_{}": "the input",
    "c_{}": "the spring constant",
    "d_{}": "the damper constant",
    "y_{}": "the output",
}


def _refuse_colliding_names(names: list[str]) -> None:
    """Refuse joint names that make the same name twice (``a_dot`` is joint a's velocity), or that the
    expression parser reserves (``sin``, ``pi``, Python keywords)."""
    reserved = set(FUNCTIONS) | set(CONSTANTS)
    made: dict[str, tuple[str, str]] = {}
    for joint in names:
        if joint in reserved or keyword.iskeyword(joint):
            raise ModelError(
                f"Joint name '{joint}' is reserved in servocon's expressions (a function, a constant or a Python "
                f"keyword); rename the joint."
            )
        for pattern, meaning in GENERATED_NAMES.items():
            name = pattern.format(joint)
            if name in made and made[name][0] != joint:
                other, other_meaning = made[name]
                raise ModelError(
                    f"Joints '{other}' and '{joint}' both give the name '{name}' ({other_meaning} of joint "
                    f"'{other}' and {meaning} of joint '{joint}'); rename one of the joints."
                )
            made.setdefault(name, (joint, meaning))


def _refuse_massless_motion(tree: KinematicTree) -> None:
    """A moving joint whose child link carries no mass, with everything beyond it, makes M singular."""
    subtree_mass = {name: link.mass for name, link in tree.links.items()}
    for joint in reversed(tree.joints):  # children before parents
        subtree_mass[joint.parent] += subtree_mass[joint.child]
    for joint in tree.moving_joints:
        if subtree_mass[joint.child] == 0:
            raise ModelError(
                f"Joint '{joint.name}' moves the link '{joint.child}', which with the links beyond it has zero mass: "
                f"the mass matrix would be singular. Give the link an <inertial> with a positive mass, or make the "
                f"joint fixed."
            )
