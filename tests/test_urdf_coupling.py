"""URDF ``<mimic>`` joints as passive constraints and ``from_urdf(locked=...)``, cross-checked against the same
robot reduced by hand and against Pinocchio (its mimic joints and its ``buildReducedModel``)."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

pytest.importorskip(
    "yourdfpy", reason="servocon.models.urdf reads URDF files with yourdfpy (pip install 'servocon[robotics]')"
)
pin = pytest.importorskip("pinocchio", reason="the cross-check needs Pinocchio (pip install 'servocon[robotics]')")

import servocon  # noqa: E402
from servocon import ModelError, RestToRest  # noqa: E402
from servocon.models.urdf import from_urdf  # noqa: E402
from servocon.symbolic.to_casadi import to_casadi  # noqa: E402
from test_urdf import ROBOTS, STATES, _close  # noqa: E402  (1e-12 of the largest entry: rounding only)

_INERTIAL = (
    '<inertial><origin xyz="{c}" rpy="{r}"/><mass value="{m}"/>'
    '<inertia ixx="{i}" ixy="{p}" ixz="{t}" iyy="{j}" iyz="{s}" izz="{k}"/></inertial>'
)


def _link(name: str, m: float, c: str = "0.1 0.05 -0.1", r: str = "0.2 -0.1 0.3") -> str:
    moments = dict(i=0.05 * m, j=0.06 * m, k=0.04 * m, p=0.003 * m, t=-0.002 * m, s=0.001 * m)
    return f'<link name="{name}">' + _INERTIAL.format(c=c, r=r, m=m, **moments) + "</link>"


def _joint(name, kind, parent, child, xyz, rpy, axis, limits="-2 2", mimic="") -> str:
    lower, upper = limits.split()
    limit = "" if kind == "continuous" else f'<limit lower="{lower}" upper="{upper}" effort="50" velocity="4"/>'
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>{limit}{mimic}</joint>'
    )


def _mimic(joint: str, multiplier: float, offset: float) -> str:
    return f'<mimic joint="{joint}" multiplier="{multiplier}" offset="{offset}"/>'


# A spatial robot: a revolute joint j2 that mimics j1 (unaligned axes, negative multiplier, an offset), a
# prismatic joint j4 that mimics the prismatic j3, and a free revolute j5 at the end, with a fixed tool frame.
# j1 = (q_r[0]), j2 = -0.7 j1 + 0.2, j3 = q_r[1], j4 = 2 j3 - 0.1, j5 = q_r[2].
MULTIPLIERS = {"j2": ("j1", -0.7, 0.2), "j4": ("j3", 2.0, -0.1)}
FREE = ["j1", "j3", "j5"]
ALL = ["j1", "j2", "j3", "j4", "j5"]


def _coupled_robot(with_mimics: bool = True) -> str:
    mimic = {j: _mimic(*spec) if with_mimics else "" for j, spec in MULTIPLIERS.items()}
    return (
        '<?xml version="1.0"?><robot name="coupled"><link name="base"/>'
        + "".join(_link(n, m) for n, m in (("a", 1.3), ("b", 0.9), ("c", 0.7), ("d", 0.5), ("e", 0.4)))
        + '<link name="tool0"/>'
        + _joint("j1", "revolute", "base", "a", "0 0 0.3", "0.1 0.2 -0.3", "0.2 0.3 0.9")
        + _joint("j2", "revolute", "a", "b", "0.4 0 0.1", "-0.2 0 0.4", "0 1 1", mimic=mimic["j2"])
        + _joint("j3", "prismatic", "b", "c", "0.3 0.1 0", "0 0.3 0", "1 0 0", "-0.5 0.5")
        + _joint("j4", "prismatic", "c", "d", "0 0.2 0", "0.3 0 0", "0 1 0", "-1 1", mimic=mimic["j4"])
        + _joint("j5", "revolute", "d", "e", "0.2 0 -0.1", "0 0 0.5", "1 0 0")
        + '<joint name="tool_joint" type="fixed"><parent link="e"/><child link="tool0"/>'
        '<origin xyz="0.3 0 0" rpy="0 0 0"/></joint></robot>'
    )


def _reduction() -> tuple[np.ndarray, np.ndarray]:
    """q = J q_r + offset: the mimic relations of the coupled robot written out by hand."""
    J, offset = np.zeros((len(ALL), len(FREE))), np.zeros(len(ALL))
    for row, joint in enumerate(ALL):
        if joint in MULTIPLIERS:
            followed, multiplier, b = MULTIPLIERS[joint]
            J[row, FREE.index(followed)], offset[row] = multiplier, b
        else:
            J[row, FREE.index(joint)] = 1.0
    return J, offset


def _write(directory: Path, text: str, name: str = "robot.urdf") -> Path:
    path = directory / name
    path.write_text(text, encoding="utf-8")
    return path


def _terms(model):
    """(q, v) -> (M, k - g, c, C) of a servocon model, through servocon's translation to CasADi (as every solve)."""
    q, v = list(model.coordinates), list(model.velocities)
    qx, vx = ca.SX.sym("q", len(q)), ca.SX.sym("v", len(q))
    symbols = dict(zip(q + v, ca.vertsplit(ca.vertcat(qx, vx)), strict=True))
    symbols.update({s: ca.SX(0) for s in model.parameters})  # the dampers d_<joint>: Pinocchio has none
    c = model.constraints
    terms = [model.mass_matrix, model.dynamic_forces, model.applied_forces, c, c.jacobian(q)]
    M, k, g, c, C = (to_casadi(t, symbols) for t in terms)
    # k - g subtracted by CasADi: sympy would evaluate the difference of the two shared graphs as trees.
    return ca.Function("terms", [qx, vx], [M, k - g, c, C])


def _pinocchio_mass_and_effects(model, data, q, v):
    """Pinocchio's M (from RNEA columns, valid for mimic models too) and nonlinear effects C(q, v) v + g(q)."""
    zero = np.zeros(model.nv)
    effects = pin.rnea(model, data, q, v, zero)
    gravity = pin.rnea(model, data, q, zero, zero)
    M = np.column_stack([pin.rnea(model, data, q, zero, e) - gravity for e in np.eye(model.nv)])
    return M, effects


@pytest.fixture(scope="module")
def coupled(tmp_path_factory):
    directory = tmp_path_factory.mktemp("coupled")
    return _write(directory, _coupled_robot(), "coupled.urdf"), _write(directory, _coupled_robot(False), "free.urdf")


def test_mimic_joints_become_constraints_and_take_no_input(coupled):
    model = from_urdf(coupled[0], passive=[]).model
    assert model.coordinate_names == ALL
    assert model.constraint_names == ("mimic_j2", "mimic_j4")
    # passive=[] drives every joint that moves on its own; the problem's (augmented) model adds the reactions.
    assert model.input_names == [*(f"tau_{j}" for j in FREE), "mimic_j2", "mimic_j4"]
    assert model.reactions == ("mimic_j2", "mimic_j4") and model.n_actuators == 3
    assert (model.n_coordinates, model.n_constraints, model.n_degrees_of_freedom) == (5, 2, 3)
    assert model.units["mimic_j2"] == "N m" and model.units["mimic_j4"] == "N"
    # The nominal configuration satisfies the relations (j1 = j3 = 0: j2 = 0.2, j4 = -0.1).
    np.testing.assert_allclose(model.nominal_configuration, [0.0, 0.2, 0.0, -0.1, 0.0], atol=1e-15)


def test_a_mimic_robot_equals_the_robot_with_the_relation_substituted_by_hand(coupled):
    """M_r = J^T M J and the forces J^T (k - g) at q = J q_r + offset, v = J v_r: of servocon's mimic robot,
    against Pinocchio's model of the same file with its mimic joints (mimic=True), at 100 random states."""
    mimic_path, free_path = coupled
    model = from_urdf(mimic_path, passive=[]).model
    free = from_urdf(free_path, passive=[]).model  # the same tree without <mimic>: no constraints
    assert free.n_constraints == 0
    J, offset = _reduction()
    mimic_terms, free_terms = _terms(model), _terms(free)
    reference = pin.buildModelFromUrdf(str(mimic_path), mimic=True)
    assert (reference.nq, reference.nv) == (3, 3)  # Pinocchio's mimic joints have no coordinate of their own
    order = [reference.joints[reference.getJointId(n)].idx_v for n in FREE]
    data = reference.createData()
    rng = np.random.default_rng(25)
    for _ in range(STATES):
        q_r, v_r = rng.uniform(-0.4, 0.4, 3), rng.uniform(-3, 3, 3)
        q, v = J @ q_r + offset, J @ v_r
        M, effects, c, C = (np.array(x) for x in mimic_terms(q, v))
        # The constraints are the relations: they hold on q = J q_r + offset and their gradients annihilate J.
        _close(c.ravel(), np.zeros(2))
        _close(C @ J, np.zeros((2, 3)))
        # The mimic tags change nothing but the constraints: the tree's M, k - g are those of the free robot.
        M_free, effects_free, _, _ = (np.array(x) for x in free_terms(q, v))
        _close(M, M_free)
        _close(effects, effects_free)
        q_pin = np.zeros(reference.nq)
        q_pin[order], v_pin = q_r, np.zeros(reference.nv)
        v_pin[order] = v_r
        M_pin, effects_pin = _pinocchio_mass_and_effects(reference, data, q_pin, v_pin)
        _close(J.T @ M @ J, M_pin[np.ix_(order, order)])
        _close(J.T @ effects.ravel(), effects_pin[order])


def test_the_solved_inputs_of_a_mimic_robot_are_the_inverse_dynamics_of_the_robot_reduced_by_hand(coupled):
    """The free joints prescribed (fully actuated: solved pointwise), the inputs are J^T (M J a_r + k - g) of the
    robot without mimics at q = J q_r + offset, and Pinocchio's RNEA of its mimic model; the reactions close each
    mimic joint's own equation, M q'' + k - g + C^T lambda = B u."""
    mimic_path, free_path = coupled
    trajectory = RestToRest([0.0, 0.0, 0.0], [0.3, -0.2, 0.5], duration=1.0, smoothness=3)
    result = from_urdf(mimic_path, passive=[], trajectory=trajectory).solve()
    assert result.input_names == [f"tau_{j}" for j in FREE]
    assert result.reaction_names == ["mimic_j2", "mimic_j4"]
    J, offset = _reduction()
    free_terms = _terms(from_urdf(free_path, passive=[]).model)
    reference = pin.buildModelFromUrdf(str(mimic_path), mimic=True)
    order = [reference.joints[reference.getJointId(n)].idx_v for n in FREE]
    data = reference.createData()
    jet = trajectory.derivatives(result.t, 2)  # (order, time, output): the free joints' values and rates
    for i in range(0, len(result.t), 50):
        q_r, v_r, a_r = jet[0][i], jet[1][i], jet[2][i]
        M, effects, _, _ = (np.array(x) for x in free_terms(J @ q_r + offset, J @ v_r))
        by_hand = J.T @ (M @ J @ a_r + effects.ravel())
        _close(result.u[i], by_hand)
        q_pin, v_pin, a_pin = (np.zeros(reference.nv) for _ in range(3))
        q_pin[order], v_pin[order], a_pin[order] = q_r, v_r, a_r
        _close(result.u[i], pin.rnea(reference, data, q_pin, v_pin, a_pin)[order])
        # The mimic joints' rows: C = [[0.7, 1, 0, 0, 0], [0, 0, -2, 1, 0]] (from the relations by hand).
        C = np.array([[0.7, 1, 0, 0, 0], [0, 0, -2.0, 1, 0]])
        B = np.eye(5)[:, [0, 2, 4]]  # the inputs drive j1, j3, j5
        _close(M @ J @ a_r + effects.ravel() + C.T @ result.reactions[i], B @ result.u[i])


# A parallel gripper as the Franka Panda's hand: two prismatic fingers, the second mimicking the first.
PANDA_HAND = """<?xml version="1.0"?>
<robot name="hand">
  <link name="base"/>
  {arm}{hand}{left}{right}
  {j7}
  <joint name="panda_finger_joint1" type="prismatic"><parent link="panda_hand"/><child link="panda_leftfinger"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit effort="100" lower="0.0" upper="0.04" velocity="0.2"/></joint>
  <joint name="panda_finger_joint2" type="prismatic"><parent link="panda_hand"/><child link="panda_rightfinger"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit effort="100" lower="0.0" upper="0.04" velocity="0.2"/>
    <mimic joint="panda_finger_joint1"/></joint>
</robot>
"""


def _panda_hand() -> str:
    return PANDA_HAND.format(
        arm=_link("panda_link7", 0.7),
        hand=_link("panda_hand", 0.73, "0 0 0.03", "0 0 0"),
        left=_link("panda_leftfinger", 0.015, "0 0.01 0.02", "0 0 0"),
        right=_link("panda_rightfinger", 0.015, "0 -0.01 0.02", "0 0 0"),
        j7=_joint("panda_joint7", "revolute", "base", "panda_link7", "0 0 0", "0 0 0", "0 0 1", "-2.9 2.9")
        + '<joint name="panda_hand_joint" type="fixed"><parent link="panda_link7"/><child link="panda_hand"/>'
        '<origin xyz="0 0 0.107" rpy="0 0 -0.785"/></joint>',
    )


# The PR2's gripper: the left finger joint drives the right finger and both finger tips (three mimics of one).
PR2_GRIPPER = (
    '<?xml version="1.0"?><robot name="gripper"><link name="base"/>'
    + "".join(_link(n, 0.1) for n in ("palm", "l_finger", "r_finger", "l_tip", "r_tip"))
    + _joint("wrist_roll", "continuous", "base", "palm", "0 0 0", "0 0 0", "1 0 0")
    + _joint("l_finger_joint", "revolute", "palm", "l_finger", "0.07 0.01 0", "0 0 0", "0 0 1", "0 0.548")
    + _joint("r_finger_joint", "revolute", "palm", "r_finger", "0.07 -0.01 0", "0 0 0", "0 0 -1", "0 0.548",
             _mimic("l_finger_joint", 1, 0))
    + _joint("l_tip_joint", "revolute", "l_finger", "l_tip", "0.09 0.005 0", "0 0 0", "0 0 -1", "0 0.548",
             _mimic("l_finger_joint", 1, 0))
    + _joint("r_tip_joint", "revolute", "r_finger", "r_tip", "0.09 -0.005 0", "0 0 0", "0 0 1", "0 0.548",
             _mimic("l_finger_joint", 1, 0))
    + "</robot>"
)  # fmt: skip


def test_grippers_whose_fingers_mimic_each_other_load_as_written(tmp_path):
    panda = from_urdf(_write(tmp_path, _panda_hand(), "hand.urdf"), passive=[]).model
    assert panda.constraint_names == ("mimic_panda_finger_joint2",)
    assert panda.input_names[: panda.n_actuators] == ["tau_panda_joint7", "tau_panda_finger_joint1"]
    # The fingers' limits [0, 0.04] exclude 0 from their inside: both start in the middle, as the relation says.
    np.testing.assert_allclose(panda.nominal_configuration, [0.0, 0.02, 0.02], atol=1e-15)

    pr2 = from_urdf(_write(tmp_path, PR2_GRIPPER, "gripper.urdf"), actuated=["l_finger_joint"]).model
    assert pr2.constraint_names == ("mimic_r_finger_joint", "mimic_l_tip_joint", "mimic_r_tip_joint")
    assert (pr2.n_coordinates, pr2.n_degrees_of_freedom) == (5, 2)
    assert pr2.input_names[: pr2.n_actuators] == ["tau_l_finger_joint"]
    start = dict(zip(pr2.coordinate_names, pr2.nominal_configuration, strict=True))
    assert start["r_finger_joint"] == start["l_tip_joint"] == start["r_tip_joint"] == start["l_finger_joint"]


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (('<mimic joint="j1"', '<mimic joint="j9"'), r"Joint 'j2' mimics 'j9', which the URDF does not define; its moving joints: j1, j2, j3, j4, j5"),  # noqa: E501
        (('<mimic joint="j1"', '<mimic joint="j2"'), r"Joint 'j2' mimics 'j2', itself"),
        (('<mimic joint="j1"', '<mimic joint="tool_joint"'), r"Joint 'j2' mimics 'tool_joint', a fixed joint, which has no coordinate to follow"),  # noqa: E501
        # j2 follows j4 and j4 follows j2.
        (('<mimic joint="j1"', '<mimic joint="j4"', '<mimic joint="j3" multiplier="2.0"', '<mimic joint="j2" multiplier="2.0"'), r"The mimic joints j2 -> j4 -> j2 follow each other in a cycle"),  # noqa: E501
        (('<mimic joint="j1" multiplier="-0.7" offset="0.2"/>', '<mimic multiplier="-0.7" offset="0.2"/>'), r"joint 'j2': <mimic> has no joint attribute"),  # noqa: E501
        (('<mimic joint="j1" multiplier="-0.7" offset="0.2"/>', '<mimic joint="j1"/><mimic joint="j3"/>'), r"joint 'j2' has 2 <mimic> elements"),  # noqa: E501
        (('<mimic joint="j1" multiplier="-0.7"', '<mimic joint="j1" multiplier="nan"'), r"joint 'j2', <mimic multiplier=\"nan\">: multiplier must be finite"),  # noqa: E501
        (('<origin xyz="0.3 0 0" rpy="0 0 0"/></joint>', '<origin xyz="0.3 0 0" rpy="0 0 0"/><mimic joint="j5"/></joint>'), r"Joint 'tool_joint' mimics 'j5', but it is a fixed joint"),  # noqa: E501
    ],
    ids=["unknown", "itself", "fixed-joint-followed", "cycle", "no-joint-attribute", "two-mimics", "nan",
         "fixed-joint-mimics"],
)  # fmt: skip
def test_bad_mimics_are_refused_naming_the_joints(tmp_path, edit, pattern):
    text = _coupled_robot()
    for old, new in zip(edit[::2], edit[1::2], strict=True):
        assert old in text, old
        text = text.replace(old, new, 1)
    with pytest.raises(ModelError, match=pattern):
        from_urdf(_write(tmp_path, text), passive=[])


def test_a_mimic_joint_takes_no_input_and_no_configuration_of_its_own(coupled):
    with pytest.raises(ModelError, match=r"actuated names joint 'j2', which mimics 'j1'.*Drive 'j1' instead"):
        from_urdf(coupled[0], actuated=["j1", "j2", "j5"])
    with pytest.raises(ModelError, match=r"configuration gives joint 'j4' a value, but it mimics 'j3'"):
        from_urdf(coupled[0], passive=[], configuration={"j4": 0.3})
    # Listing a mimic joint as passive says what it is anyway.
    model = from_urdf(coupled[0], passive=["j2", "j5"]).model
    assert model.input_names[: model.n_actuators] == ["tau_j1", "tau_j3"]


# -- locked joints: Pinocchio's buildReducedModel -----------------------------------------------------------------
def _pinocchio_configuration(model, values: dict) -> np.ndarray:
    """Pinocchio's configuration vector of joint values by name (continuous joints: cos, sin)."""
    q = pin.neutral(model)
    for name, value in values.items():
        joint = model.joints[model.getJointId(name)]
        q[joint.idx_q : joint.idx_q + joint.nq] = [np.cos(value), np.sin(value)] if joint.nq == 2 else [value]
    return q


def _compare_with_reduced_model(path: Path, locked: dict, reference_values: dict, seed: int) -> None:
    """servocon's M and k - g of ``from_urdf(path, locked=locked)`` against Pinocchio's buildReducedModel of the
    file (without mimic joints) locked at ``reference_values``, at 100 random states."""
    model = from_urdf(path, passive=[], locked=locked).model
    assert not set(reference_values) & set(model.coordinate_names)
    full = pin.buildModelFromUrdf(str(path))
    ids = [full.getJointId(name) for name in reference_values]
    reduced = pin.buildReducedModel(full, ids, _pinocchio_configuration(full, reference_values))
    data, terms = reduced.createData(), _terms(model)
    names = model.coordinate_names
    order = [reduced.joints[reduced.getJointId(n)].idx_v for n in names]
    rng = np.random.default_rng(seed)
    for _ in range(STATES):
        q, v = rng.uniform(-0.5, 0.5, len(names)), rng.uniform(-3, 3, len(names))
        M, effects, _, _ = (np.array(x) for x in terms(q, v))
        q_pin = _pinocchio_configuration(reduced, dict(zip(names, q, strict=True)))
        v_pin = np.zeros(reduced.nv)
        v_pin[order] = v
        M_pin, effects_pin = _pinocchio_mass_and_effects(reduced, data, q_pin, v_pin)
        _close(M, M_pin[np.ix_(order, order)])
        _close(effects.ravel(), effects_pin[order])


def test_locked_joints_give_pinocchios_reduced_model():
    # The 6-joint arm with its shoulder lift and a wrist joint locked: 4 joints stay.
    locked = {"j2": 0.4, "j5": -1.1}
    _compare_with_reduced_model(ROBOTS / "arm6.urdf", locked, locked, 6)


def test_a_locked_prismatic_joint_and_a_locked_joint_that_others_mimic_give_pinocchios_reduced_model(coupled):
    # Locking j3 (prismatic) locks j4, which mimics it, at 2 * 0.3 - 0.1 = 0.5; j1 and j2 stay coupled and are
    # compared below as free joints of the file without mimics, j5 as well.
    free_path = coupled[1]
    _compare_with_reduced_model(free_path, {"j3": 0.3, "j1": 0.2}, {"j3": 0.3, "j1": 0.2}, 7)
    model = from_urdf(coupled[0], passive=[], locked={"j3": 0.3}).model
    assert model.coordinate_names == ["j1", "j2", "j5"] and model.constraint_names == ("mimic_j2",)
    # The locked robot with mimics equals the free file locked at j3 = 0.3 and j4 = 2 * 0.3 - 0.1 by Pinocchio.
    reference = from_urdf(free_path, passive=[], locked={"j3": 0.3, "j4": 0.5}).model
    terms, reference_terms = _terms(model), _terms(reference)
    rng = np.random.default_rng(8)
    for _ in range(10):
        q, v = rng.uniform(-0.5, 0.5, 3), rng.uniform(-3, 3, 3)
        for actual, expected in zip(terms(q, v)[:2], reference_terms(q, v)[:2], strict=True):
            _close(np.array(actual), np.array(expected))
    _compare_with_reduced_model(free_path, {"j3": 0.3, "j4": 0.5}, {"j3": 0.3, "j4": 0.5}, 9)


@pytest.mark.parametrize(
    ("locked", "pattern"),
    [
        ({"j9": 0.0}, r"locked names j9, which are no moving joints of the URDF; its moving joints: j1, j2, j3, j4, j5"),  # noqa: E501
        ({"tool_joint": 0.0}, r"locked names tool_joint, which are no moving joints"),
        ({"j3": 0.7}, r"Joint 'j3' would be locked at 0.7, outside its URDF limits \[-0.5, 0.5\]"),
        # j3 = -0.5 is on j3's limit, but j4 = 2 * (-0.5) - 0.1 = -1.1 is beyond j4's [-1, 1].
        ({"j3": -0.5}, r"Joint 'j4' would be locked at -1.1 \(it mimics 'j3': 2 \* -0.5 \+ -0.1\), outside its URDF limits \[-1, 1\]"),  # noqa: E501
        ({"j1": float("nan")}, r"locked\['j1'\] must be a finite number"),
        ({"j1": float("inf")}, r"locked\['j1'\] must be a finite number"),
        ({"j1": "0.1"}, r"locked\['j1'\] must be a finite number"),
        ({"j2": 0.1}, r"locked names joint 'j2', which mimics 'j1'.*Lock 'j1' instead"),
        ({"j1": 0.1, "j3": 0.1, "j5": 0.1}, r"locked fixes every moving joint \(j1, j2, j3, j4, j5\): nothing would move"),  # noqa: E501
        ([("j1", 0.1)], r"locked must be a mapping \{joint: value\}, got list"),
    ],
    ids=["unknown", "fixed", "beyond-limits", "mimic-beyond-limits", "nan", "inf", "text", "mimic", "every-joint", "list"],  # noqa: E501
)  # fmt: skip
def test_bad_locks_are_refused(coupled, locked, pattern):
    with pytest.raises(ModelError, match=pattern):
        from_urdf(coupled[0], passive=[], locked=locked)


def test_load_passes_locked_to_from_urdf(coupled):
    problem = servocon.load(str(coupled[0]), passive=[], outputs=["j1", "j5"], locked={"j3": 0.3})
    assert problem.model.coordinate_names == ["j1", "j2", "j5"]
    assert problem.model.constraint_names == ("mimic_j2",)


def test_the_command_lines_maneuver_options_move_a_mimic_robot(coupled, tmp_path):
    """--end and --tau take one value per output the user names (not the constraints' c(q) = 0, which the problem
    holds at zero), and the rest-to-rest maneuver they change is the one inside the constrained problem's."""
    from typer.testing import CliRunner

    from servocon.cli.app import app

    out = tmp_path / "coupled.csv"
    arguments = ["solve", str(coupled[0]), "--actuated", "j1,j3,j5", "--output", "j1,j3,j5"]
    arguments += ["--end", "0.3,0.2,-0.1", "--tau", "1", "--t-end", "1.5", "--out", str(out)]
    run = CliRunner().invoke(app, arguments)
    assert run.exit_code == 0, run.output
    header, *rows = [line.split(",") for line in out.read_text().splitlines()]
    final = dict(zip(header, map(float, rows[-1]), strict=True))
    # The outputs reach --end; the mimics follow by their relations (j2 = -0.7 j1 + 0.2, j4 = 2 j3 - 0.1).
    for joint, value in {"j1": 0.3, "j3": 0.2, "j5": -0.1}.items():
        assert final[joint] == pytest.approx(value, abs=1e-12)  # the flat route's pointwise Newton, to rounding
    assert final["j2"] == pytest.approx(-0.7 * 0.3 + 0.2, abs=1e-12)
    assert final["j4"] == pytest.approx(2.0 * 0.2 - 0.1, abs=1e-12)
    assert "mimic_j2" in header and "c_mimic_j2" in header
