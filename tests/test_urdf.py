"""URDF robots (servocon.models.urdf) cross-checked against Pinocchio, and their analyses derived by hand."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import sympy as sp

pytest.importorskip(
    "yourdfpy", reason="servocon.models.urdf reads URDF files with yourdfpy (pip install 'servocon[robotics]')"
)
pin = pytest.importorskip("pinocchio", reason="the cross-check needs Pinocchio (pip install 'servocon[robotics]')")

from servocon import ModelError, ServoconWarning  # noqa: E402
from servocon.models.urdf import frame_positions, from_urdf  # noqa: E402
from servocon.symbolic.to_casadi import to_casadi  # noqa: E402
from servocon.verification.checks import verify  # noqa: E402

ROBOTS = Path(__file__).resolve().parents[1] / "examples" / "robots"
# Both sides evaluate the same rigid-body dynamics in double precision in a few dozen operations on O(1)
# numbers; 1e-12 of the largest entry leaves room for rounding, but not for any modelling difference.
RTOL = 1e-12
STATES = 100

# A spatial test robot that uses what the planar examples do not: rpy origins, an axis that is not a coordinate
# axis, a prismatic joint, a rotated centre-of-mass frame with products of inertia and a fixed tool frame.
SPATIAL = """<?xml version="1.0"?>
<robot name="spatial">
  <link name="base"/>
  <link name="a">
    <inertial><origin xyz="0.1 -0.2 0.3" rpy="0.3 -0.2 0.5"/><mass value="1.3"/>
      <inertia ixx="0.05" ixy="0.004" ixz="-0.003" iyy="0.07" iyz="0.002" izz="0.04"/></inertial>
  </link>
  <link name="b">
    <inertial><origin xyz="0 0.1 -0.25" rpy="0 0 0"/><mass value="0.7"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="c">
    <inertial><origin xyz="0.2 0 0" rpy="0.1 0.2 0.3"/><mass value="0.4"/>
      <inertia ixx="0.01" ixy="0.001" ixz="0" iyy="0.012" iyz="0" izz="0.008"/></inertial>
  </link>
  <link name="tool0"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="a"/><origin xyz="0 0 0.4" rpy="0.2 0.1 -0.3"/>
    <axis xyz="0.2 0.3 0.9"/><limit lower="-3" upper="3" effort="10" velocity="5"/>
  </joint>
  <joint name="j2" type="prismatic">
    <parent link="a"/><child link="b"/><origin xyz="0.3 0 0.1" rpy="0 0.4 0"/>
    <axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="10" velocity="5"/>
  </joint>
  <joint name="j3" type="continuous">
    <parent link="b"/><child link="c"/><origin xyz="0 0 -0.5" rpy="-0.5 0 0.2"/><axis xyz="0 1 0"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="c"/><child link="tool0"/><origin xyz="0.4 0.05 0" rpy="0 0 0.7"/>
  </joint>
</robot>
"""


@pytest.fixture(scope="module")
def spatial_urdf(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("urdf") / "spatial.urdf"
    path.write_text(SPATIAL)
    return path


def _chain(n: int) -> str:
    """The spatial n-joint chain of examples/robots/chain.py (the size study's robot)."""
    spec = importlib.util.spec_from_file_location("chain", ROBOTS / "chain.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.chain_urdf(n)


@pytest.fixture(scope="module")
def chain12_urdf(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("urdf") / "chain12.urdf"
    path.write_text(_chain(12))
    return path


def _robots(spatial_urdf, chain12_urdf):
    return {
        "arm6": (ROBOTS / "arm6.urdf", ["j1", "j3", "j4", "j5", "j6"], "tool0"),
        "chain12": (chain12_urdf, [f"j{i}" for i in range(1, 12)], "tool0"),
        "acrobot": (ROBOTS / "acrobot.urdf", ["elbow"], "tip"),
        "pendubot": (ROBOTS / "pendubot.urdf", ["shoulder"], "tip"),
        "cartpole": (ROBOTS / "cartpole.urdf", ["cart"], "tip"),
        "elastic_arm3": (ROBOTS / "elastic_arm3.urdf", ["j1", "j2"], "tool0"),
        "spatial": (spatial_urdf, ["j1", "j3"], "tool0"),
    }


def _pinocchio_state(model, names, q, v):
    """Pinocchio's configuration and velocity vectors of the joint values q, v (continuous joints: cos, sin)."""
    q_pin, v_pin = np.zeros(model.nq), np.zeros(model.nv)
    for name, qi, vi in zip(names, q, v, strict=True):
        joint = model.joints[model.getJointId(name)]
        if joint.nq == 2:
            q_pin[joint.idx_q : joint.idx_q + 2] = np.cos(qi), np.sin(qi)
        else:
            q_pin[joint.idx_q] = qi
        v_pin[joint.idx_v] = vi
    return q_pin, v_pin


def _pinocchio_order(model, names):
    return [model.joints[model.getJointId(n)].idx_v for n in names]


def _close(actual, expected):
    scale = max(1.0, float(np.max(np.abs(expected))))
    np.testing.assert_allclose(actual, expected, rtol=RTOL, atol=RTOL * scale)


@pytest.mark.parametrize(
    "robot",
    [
        "acrobot",
        "pendubot",
        "cartpole",
        "elastic_arm3",
        "arm6",
        "chain12",
        # rpy origins, an unaligned axis, a prismatic joint and rotated inertias with products of inertia.
        "spatial",
    ],
)
def test_dynamics_and_frames_agree_with_pinocchio(robot, spatial_urdf, chain12_urdf):
    path, actuated, tool = _robots(spatial_urdf, chain12_urdf)[robot]
    model = from_urdf(path, actuated=actuated, dampers={}).model
    q, v = list(model.coordinates), list(model.velocities)
    names = model.coordinate_names
    # Evaluated through servocon's translation to CasADi, as every solve does (the expressions are graphs that
    # sympy's printers, hence lambdify, would write out as trees).
    _, positions = frame_positions(path)
    qx, vx = ca.SX.sym("q", len(q)), ca.SX.sym("v", len(q))
    symbols = dict(zip(q + v, ca.vertsplit(ca.vertcat(qx, vx)), strict=True))
    # The URDF's <dynamics damping> (parameters d_<joint>) at 0: Pinocchio's RNEA has no joint friction.
    symbols.update({s: ca.SX(0) for s in model.parameters})
    # Pinocchio's nonlinear effects C(q, v) v + g(q) are servocon's k - g (g holds the applied forces).
    terms = [model.mass_matrix, model.dynamic_forces - model.applied_forces, positions[tool]]
    numeric = ca.Function("terms", [qx, vx], [to_casadi(t, symbols) for t in terms])

    reference = pin.buildModelFromUrdf(str(path))
    data = reference.createData()
    order = _pinocchio_order(reference, names)
    tool_frame = reference.getFrameId(tool)
    rng = np.random.default_rng(17 + len(robot))
    for _ in range(STATES):
        qs, vs = rng.uniform(-np.pi, np.pi, len(q)), rng.uniform(-3, 3, len(q))
        q_pin, v_pin = _pinocchio_state(reference, names, qs, vs)
        M_pin = pin.crba(reference, data, q_pin)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T  # crba fills the upper triangle
        M, effects, position = (np.array(x) for x in numeric(qs, vs))
        _close(M, M_pin[np.ix_(order, order)])
        nle = pin.rnea(reference, data, q_pin, v_pin, np.zeros(reference.nv))
        _close(effects.ravel(), nle[order])
        pin.framesForwardKinematics(reference, data, q_pin)
        _close(position.ravel(), data.oMf[tool_frame].translation)


def _link_data():
    """Mass, length, centre offset and inertia about the centre (joint axis) of both links of the examples."""
    return 1.0, 1.0, 0.5, 1.0 / 12


def test_acrobot_absolute_angle_of_link_2_is_marginal():
    problem = from_urdf(ROBOTS / "acrobot.urdf", actuated=["elbow"], outputs=["shoulder + elbow"])
    analysis = problem.analyze()
    m, l, s, J = _link_data()
    g = 9.81
    # H M^-1 B = (M11 - M12) / det M with M11 - M12 = J1 + m1 s1^2 + m2 l1^2 + m2 l1 s2 cos(elbow) > 0: p = m = 1.
    assert (analysis.p, analysis.realization, analysis.index) == (1, "orthogonal", 3)
    assert analysis.internal_dynamics_dim == 2
    # Link 2 held: (M11 - M12) shoulder'' = -(m1 s1 + m2 l1) g shoulder, an undamped oscillation.
    omega = np.sqrt((m * s + m * l) * g / (J + m * s**2 + m * l**2 + m * l * s))
    eigenvalues = sorted(analysis.zero_dynamics_eigenvalues, key=lambda z: z.imag)
    np.testing.assert_allclose(eigenvalues, [-1j * omega, 1j * omega], atol=1e-8)
    assert analysis.internal_dynamics == "marginal"


def test_pendubot_end_point_angle_is_non_minimum_phase():
    with pytest.warns(Warning, match="non-minimum phase"):
        problem = from_urdf(
            ROBOTS / "pendubot.urdf", actuated=["shoulder"], outputs=['atan2(-frame("tip").x, -frame("tip").z)']
        )
        analysis = problem.analyze()
    m, l, s, J = _link_data()
    g, kappa = 9.81, 0.5  # to first order the end-point angle is shoulder + kappa elbow, kappa = l2 / (l1 + l2)
    assert (analysis.p, analysis.realization, analysis.index) == (1, "orthogonal", 3)
    assert analysis.internal_dynamics_dim == 2
    # End point held: (M22 - kappa M21) elbow'' = -m2 s2 g (1 - kappa) elbow, and M22 - kappa M21 < 0 at rest.
    M22, M21 = J + m * s**2, J + m * s**2 + m * l * s
    assert M22 - kappa * M21 < 0
    rate = np.sqrt(m * s * g * (1 - kappa) / (kappa * M21 - M22))
    eigenvalues = sorted(analysis.zero_dynamics_eigenvalues, key=lambda z: z.real)
    np.testing.assert_allclose(eigenvalues, [-rate, rate], atol=1e-8)
    assert analysis.internal_dynamics == "unstable"


def test_cartpole_cart_position_leaves_a_marginal_pendulum():
    analysis = from_urdf(ROBOTS / "cartpole.urdf", actuated=["cart"], outputs=["cart"]).analyze()
    m, l, s, g = 0.5, 1.0, 0.5, 9.81
    # H M^-1 B = (M^-1)_11 > 0 (M is positive definite): p = m = 1.
    assert (analysis.p, analysis.realization, analysis.index, analysis.internal_dynamics_dim) == (1, "orthogonal", 3, 2)
    # Cart held: the pole is a physical pendulum about its pivot, J_pivot = m l^2 / 3.
    omega = np.sqrt(m * g * s / (m * l**2 / 3))
    eigenvalues = sorted(analysis.zero_dynamics_eigenvalues, key=lambda z: z.imag)
    np.testing.assert_allclose(eigenvalues, [-1j * omega, 1j * omega], atol=1e-8)
    assert analysis.internal_dynamics == "marginal"


def test_elastic_arm_with_driven_joints_as_outputs_leaves_the_elastic_link_swinging():
    stiffness = 10.0
    problem = from_urdf(
        ROBOTS / "elastic_arm3.urdf", passive=["j3"], springs={"j3": (stiffness, 0.0)}, outputs=["j1", "j2"]
    )
    analysis = problem.analyze()
    m, l, s, g = 1.0, 0.5, 0.25, 9.81
    # H = [I 0]: H M^-1 B is the upper 2x2 block of M^-1, positive definite: p = m = 2.
    assert (analysis.p, analysis.realization, analysis.index, analysis.internal_dynamics_dim) == (2, "orthogonal", 3, 2)
    # j1, j2 held: link 3 swings about j3 against the spring and gravity, J_pivot = m l^2 / 3.
    omega = np.sqrt((stiffness + m * g * s) / (m * l**2 / 3))
    eigenvalues = sorted(analysis.zero_dynamics_eigenvalues, key=lambda z: z.imag)
    np.testing.assert_allclose(eigenvalues, [-1j * omega, 1j * omega], atol=1e-8)
    assert analysis.internal_dynamics == "marginal"


def test_outputs_name_joints_and_frame_components():
    problem = from_urdf(ROBOTS / "acrobot.urdf", passive=["shoulder"], outputs=["tip.x"])
    shoulder, elbow = problem.model.coordinates
    # Rotations about +y take the hanging point (0, 0, -l) to (-l sin, 0, -l cos).
    assert sp.simplify(problem.output_function[0] - (-sp.sin(shoulder) - sp.sin(shoulder + elbow))) == 0


@pytest.mark.parametrize("joint_type", ["floating", "planar"])
def test_unsupported_joint_types_are_refused_by_name(tmp_path, joint_type):
    text = (
        (ROBOTS / "acrobot.urdf")
        .read_text()
        .replace('name="elbow" type="continuous"', f'name="elbow" type="{joint_type}"')
    )
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    with pytest.raises(ModelError, match=f"Joint 'elbow' has type '{joint_type}'"):
        from_urdf(path, actuated=["shoulder"])


def test_actuated_and_passive_are_checked():
    with pytest.raises(ModelError, match="either actuated"):
        from_urdf(ROBOTS / "acrobot.urdf", actuated=["elbow"], passive=["shoulder"])
    with pytest.raises(ModelError, match="wrist"):
        from_urdf(ROBOTS / "acrobot.urdf", actuated=["wrist"])


def test_missing_files_unknown_frames_and_massless_inertia_are_refused(tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        from_urdf(tmp_path / "none.urdf", actuated=["elbow"])
    with pytest.raises(ModelError, match="names the frame 'gripper'"):
        from_urdf(ROBOTS / "acrobot.urdf", actuated=["elbow"], outputs=['frame("gripper").x'])
    text = (ROBOTS / "acrobot.urdf").read_text().replace('<mass value="1.0"/>', '<mass value="0"/>', 1)
    path = tmp_path / "massless.urdf"
    path.write_text(text)
    with pytest.raises(ModelError, match="Link 'link1' has zero mass but a nonzero inertia"):
        from_urdf(path, actuated=["elbow"])


def test_from_urdf_is_a_lazy_attribute_of_servocon():
    import servocon

    model = servocon.from_urdf(ROBOTS / "acrobot.urdf", actuated=["elbow"]).model
    assert (model.coordinate_names, model.input_names) == (["shoulder", "elbow"], ["tau_elbow"])


def test_from_urdf_returns_a_problem_whose_outputs_default_to_the_actuated_joints():
    import servocon

    problem = from_urdf(ROBOTS / "elastic_arm3.urdf", passive=["j3"], springs={"j3": (10.0, 0.0)})
    assert isinstance(problem, servocon.ServoConstraintProblem)
    assert isinstance(problem.model, servocon.MechanicalModel)
    assert problem.output_names == ["y_j1", "y_j2"] and problem.model.input_names == ["tau_j1", "tau_j2"]
    # At rest at the nominal configuration; Y = (M^-1) of the actuated joints is positive definite: orthogonal.
    np.testing.assert_array_equal(problem.trajectory.start, problem.model.nominal_configuration[:2])
    assert problem.analyze().realization == "orthogonal"


def test_a_urdf_model_solves_a_rest_to_rest_motion_and_passes_verification():
    from servocon import RestToRest

    problem = from_urdf(
        ROBOTS / "acrobot.urdf",
        actuated=["elbow"],
        outputs=["shoulder + elbow"],
        trajectory=RestToRest([0.0], [0.5], 2.0),
    )
    result = problem.solve(t_end=3.0)
    assert result.verification.ok, result.verification.reasons
    # The servo-constraint holds along the solution: link 2's absolute angle follows the reference.
    shoulder, elbow = result.q[:, 0], result.q[:, 1]
    np.testing.assert_allclose(shoulder + elbow, result.y_ref[:, 0], atol=1e-9)
    assert abs(result.y_ref[-1, 0] - 0.5) < 1e-12


def _bad_urdf(tmp_path, old: str, new: str, count: int = 1) -> Path:
    path = tmp_path / "bad.urdf"
    path.write_text((ROBOTS / "acrobot.urdf").read_text().replace(old, new, count))
    return path


def test_malformed_urdfs_are_refused_naming_the_element(tmp_path):
    inertia = '<inertia ixx="0.08333333333333333" ixy="0" ixz="0" iyy="0.08333333333333333" iyz="0" izz="0.001"/>'
    with pytest.raises(ModelError, match="Link 'link1' has an <inertial> without <inertia>"):
        from_urdf(_bad_urdf(tmp_path, inertia, ""), actuated=["elbow"])
    # Link 2 (the only link beyond the elbow) without mass and inertia: M would be singular.
    text = (ROBOTS / "acrobot.urdf").read_text()
    head, link2 = text.split('<link name="link2">')
    massless = inertia.replace("0.08333333333333333", "0").replace("0.001", "0")
    link2 = link2.replace('<mass value="1.0"/>', '<mass value="0"/>', 1).replace(inertia, massless, 1)
    no_mass = tmp_path / "massless.urdf"
    no_mass.write_text(head + '<link name="link2">' + link2)
    with pytest.raises(ModelError, match="Joint 'elbow' moves the link 'link2', which with the links beyond"):
        from_urdf(no_mass, actuated=["elbow"])
    with pytest.raises(ModelError, match="Link 'link1' is the child of joints 'shoulder' and 'elbow'"):
        from_urdf(_bad_urdf(tmp_path, '<child link="link2"/>', '<child link="link1"/>'), actuated=["elbow"])


def test_xml_entities_are_refused_before_they_are_expanded(tmp_path):
    laughs = "".join(f'<!ENTITY e{i} "{f"&e{i - 1};" * 10 if i else "ha"}">' for i in range(9))
    text = (ROBOTS / "acrobot.urdf").read_text().replace("<robot ", f"<!DOCTYPE robot [{laughs}]>\n<robot ", 1)
    path = tmp_path / "laughs.urdf"
    path.write_text(text.replace('name="acrobot"', 'name="&e8;"'))
    # libxml2 stops the amplification itself, or servocon refuses the declarations: ModelError either way.
    with pytest.raises(ModelError, match="laughs.urdf.*(entity amplification|declares the XML entities)"):
        from_urdf(path, actuated=["elbow"])
    # One small entity is not amplified, but is refused all the same (yourdfpy would expand it).
    path.write_text(
        text.replace(f"[{laughs}]", '[<!ENTITY name "acrobot">]').replace('name="acrobot"', 'name="&name;"')
    )
    with pytest.raises(ModelError, match="declares the XML entities name"):
        from_urdf(path, actuated=["elbow"])


def test_joint_limits_that_exclude_zero_move_the_nominal_configuration(tmp_path):
    text = (
        (ROBOTS / "elastic_arm3.urdf").read_text().replace('lower="-3.14" upper="3.14"', 'lower="0.5" upper="1.5"', 1)
    )
    path = tmp_path / "limited.urdf"
    path.write_text(text)
    model = from_urdf(path, passive=["j3"], springs={"j3": (10.0, 0.0)}).model
    assert model.nominal_configuration == (1.0, 0.0, 0.0)  # the middle of j1's limits, zero for the others
    path.write_text(text.replace('lower="0.5" upper="1.5"', 'lower="1.5" upper="0.5"'))
    with pytest.raises(ModelError, match=r"Joint 'j1' has the limits \[1.5, 0.5\]"):
        from_urdf(path, passive=["j3"])


def test_import_servocon_does_not_import_yourdfpy_or_pinocchio():
    import subprocess
    import sys

    code = "import servocon, sys; print(sorted(m for m in ('yourdfpy', 'pinocchio', 'lxml') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


ARM6 = {
    "passive": ["j2"],
    "springs": {"j2": (50.0, 0.0)},
    "dampers": {"j2": 1.0},
    "configuration": {"j1": 0.3, "j2": 0.4, "j3": -0.9, "j4": 0.6, "j5": 0.2},
    "outputs": ["tool0.x", "tool0.y", "tool0.z", "j5", "j6"],
}


def test_the_spatial_arm_with_an_elastic_shoulder_moves_its_tool_and_passes_verification():
    from servocon import RestToRest

    problem = from_urdf(ROBOTS / "arm6.urdf", **ARM6)
    assert problem.output_names == ["tool0_x", "tool0_y", "tool0_z", "y_j5", "y_j6"]
    start = np.array(problem.trajectory.start)
    problem = problem.with_trajectory(RestToRest(start, start + [0.05, 0.03, 0.03, 0.2, -0.2], 2.0))
    analysis = problem.analyze()
    # The expected analysis documented in arm6.urdf: orthogonal, index 3, one swinging passive coordinate.
    assert (analysis.p, analysis.realization, analysis.index, analysis.internal_dynamics_dim) == (5, "orthogonal", 3, 2)
    assert analysis.internal_dynamics == "stable"
    result = problem.solve(t_end=3.0)
    assert result.verification.ok, result.verification.reasons
    # The tool reaches the end point and stays there (the maneuver is over at 2 s), and the passive shoulder
    # is held by its spring alone: no input acts on it.
    np.testing.assert_allclose(result.y[-1], start + [0.05, 0.03, 0.03, 0.2, -0.2], atol=1e-9)
    np.testing.assert_allclose(result.y[:, :3], result.y_ref[:, :3], atol=1e-9)


def test_spring_and_damper_constants_are_parameters_of_the_model():
    problem = from_urdf(
        ROBOTS / "elastic_arm3.urdf",
        passive=["j3"],
        springs={"j3": (10.0, 0.0)},
        dampers={"j3": 0.0},
        outputs=["j1", "j2"],
    )
    assert problem.model.parameter_names == ["c_j3", "d_j3"]
    assert problem.model.units["c_j3"] == "N m/rad" and problem.model.units["d_j3"] == "N m s/rad"
    m, l, s, g = 1.0, 0.5, 0.25, 9.81
    stiffer = problem.with_parameters(c_j3=30.0).analyze()
    # j1, j2 held: link 3 swings about j3, J_pivot omega^2 = c + m g s (as in the test above, another c).
    omega = np.sqrt((30.0 + m * g * s) / (m * l**2 / 3))
    np.testing.assert_allclose(sorted(np.imag(stiffer.zero_dynamics_eigenvalues)), [-omega, omega], atol=1e-8)
    with pytest.raises(ModelError, match="c_j3"):
        problem.with_parameters(c_j3=-1.0)


def test_joint_limits_are_enforced_on_prescribed_and_computed_motions(tmp_path):
    from servocon import RestToRest
    from servocon.exceptions import PhysicalValidityError

    text = (ROBOTS / "elastic_arm3.urdf").read_text()
    limits = 'lower="-3.14" upper="3.14"'
    text = text.replace(limits, 'lower="-0.3" upper="0.3"', 2).replace(limits, 'lower="-0.1" upper="0.1"')
    path = tmp_path / "limited.urdf"
    path.write_text(text)
    options = {"passive": ["j3"], "springs": {"j3": (10.0, 0.0)}, "dampers": {"j3": 0.5}, "outputs": ["j1", "j2"]}
    # Within the limits the motion solves (j3 swings to 0.05 rad); j1, an output, prescribed to 0.4 rad is refused
    # before any solve (its limit q - 0.3 is the output minus a number).
    inside = from_urdf(path, trajectory=RestToRest([0.0, 0.0], [0.2, -0.1], 1.0), **options)
    assert inside.solve(t_end=1.5).verification.ok
    with pytest.raises(
        PhysicalValidityError,
        match="The prescribed motion .* violates 'j1 upper limit > 0'.*joint 'j1' is beyond its URDF upper limit 0.3",
    ):
        from_urdf(path, trajectory=RestToRest([0.0, 0.0], [0.4, 0.0], 1.0), **options).solve(t_end=1.5)
    # j3 is not an output: j2 swung by 0.25 rad in 0.5 s throws it past its 0.1 rad limit.
    with pytest.raises(PhysicalValidityError, match="j3 lower limit"):
        from_urdf(path, trajectory=RestToRest([0.0, 0.0], [0.1, 0.25], 0.5), **options).solve(t_end=1.0)
    with pytest.raises(ModelError, match="joint 'j1' the value 0.5, outside its URDF limits"):
        from_urdf(path, configuration={"j1": 0.5}, **options)


def test_a_12_joint_spatial_chain_analyzes_and_solves(chain12_urdf):
    from servocon import RestToRest

    outputs = [f"j{i}" for i in range(1, 13) if i != 2]
    problem = from_urdf(
        chain12_urdf,
        passive=["j2"],
        springs={"j2": (20.0, 0.0)},
        dampers={"j2": 0.5},
        outputs=outputs,
        trajectory=RestToRest([0.0] * 11, [0.3] * 11, 2.0),
    )
    analysis = problem.analyze()
    # H = [I 0] in the actuated joints: Y is a block of M^-1, invertible; the passive joint is the internal motion.
    assert (analysis.p, analysis.realization, analysis.index, analysis.internal_dynamics_dim) == (
        11,
        "orthogonal",
        3,
        2,
    )
    assert analysis.internal_dynamics == "stable"
    result = problem.solve(t_end=3.0, verify=False)
    # The servo-constraints hold to Newton's tolerance; the equations of motion to backward Euler's O(dt) defect
    # (benchmarks/results-urdf.md: the open-loop plant is unstable here, so the simulation check cannot confirm).
    np.testing.assert_allclose(result.y, result.y_ref, atol=1e-9)
    check = verify(problem, result, simulate=False)
    assert check.equation_defect < check.tolerance["equation"] and check.tracking_error < check.tolerance["tracking"]
    assert check.simulation_error is None


def test_outputs_have_names_and_units_of_their_own():
    problem = from_urdf(ROBOTS / "acrobot.urdf", actuated=["elbow"], outputs=["tip.x"])
    assert problem.output_names == ["tip_x"] and problem.model.units["tip_x"] == "m"
    problem = from_urdf(ROBOTS / "acrobot.urdf", actuated=["elbow"], outputs=["shoulder"])
    # The joint's own name is the coordinate's column: the output is y_shoulder, in the joint's unit.
    assert problem.output_names == ["y_shoulder"]
    from servocon.model.units import unit_of

    assert unit_of(problem, "y_shoulder") == "rad"


def test_springs_and_dampers_must_be_finite_numbers():
    for springs, dampers, message in (
        ({"j3": (float("nan"), 0.0)}, {}, r"springs\['j3'\] must be \(stiffness, rest\), two finite numbers"),
        ({"j3": 10.0}, {}, r"springs\['j3'\] must be \(stiffness, rest\)"),
        ({"j3": (10.0, float("inf"))}, {}, r"springs\['j3'\] must be"),
        ({}, {"j3": float("inf")}, r"dampers\['j3'\] must be a finite number"),
    ):
        with pytest.raises(ModelError, match=message):
            from_urdf(ROBOTS / "elastic_arm3.urdf", passive=["j3"], springs=springs, dampers=dampers)
    with pytest.raises(ModelError, match="Output 'nosuch.x' names the frame 'nosuch', which is no link"):
        from_urdf(ROBOTS / "elastic_arm3.urdf", passive=["j3"], outputs=["nosuch.x", "j1"])


def test_conditions_fixed_by_an_output_up_to_a_sign_and_a_number_are_found():
    from servocon.model.conditions import _matching_outputs

    q, p = sp.symbols("q p", real=True)
    outputs = sp.Matrix([p, q])
    expressions = sp.Matrix([sp.Rational(3, 10) - q, q + sp.Rational(1, 10), q**2 - 1, 2 * q, p * q])
    # upper - q = -Phi_2 + 0.3; q - lower = Phi_2 + 0.1; a square, a scaled output and a product are not affine
    # in one output with sign +-1.
    assert _matching_outputs(expressions, outputs) == [[1, -1, 0.3], [1, 1, 0.1], None, None, None]


def test_load_sets_the_spring_and_damper_constants_of_a_urdf_robot():
    import servocon

    problem = servocon.load(
        str(ROBOTS / "elastic_arm3.urdf"), passive=["j3"], springs={"j3": (10.0, 0.0)}, outputs=["j1", "j2"], c_j3=30.0
    )
    assert problem.parameters["c_j3"] == 30.0
    with pytest.raises(ModelError, match="has no parameter 'm1': its parameters are the spring and damper constants"):
        servocon.load(str(ROBOTS / "elastic_arm3.urdf"), passive=["j3"], outputs=["j1", "j2"], m1=2.0)


# -- URDF content: refused naming the element, before yourdfpy reads it --------------------------------------------
@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        ('<origin xyz="0 0 -1" rpy="0 0 0"/>', '<origin xyz="0 nan -1" rpy="0 0 0"/>', r"joint 'elbow', <origin xyz=\"0 nan -1\">: xyz must be finite"),  # noqa: E501
        ('<origin xyz="0 0 -1" rpy="0 0 0"/>', '<origin xyz="0 0 -1" rpy="0 inf 0"/>', r"joint 'elbow', <origin rpy=\"0 inf 0\">: rpy must be finite"),  # noqa: E501
        ('<origin xyz="0 0 -1" rpy="0 0 0"/>', '<origin xyz="0 0" rpy="0 0 0"/>', r"joint 'elbow', <origin xyz=\"0 0\">: xyz must be 3 numbers"),  # noqa: E501
        ('<axis xyz="0 1 0"/>', '<axis xyz="0 NaN 0"/>', r"joint 'shoulder', <axis xyz=\"0 NaN 0\">: xyz must be finite"),  # noqa: E501
        ('<mass value="1.0"/>', '<mass value="nan"/>', r"link 'link1', <mass value=\"nan\">: value must be finite"),
        ('<mass value="1.0"/>', '<mass value="heavy"/>', r"link 'link1', <mass value=\"heavy\">: value must be 1 number"),  # noqa: E501
        ('ixx="0.08333333333333333"', 'ixx="-inf"', r"link 'link1', <inertia ixx=\"-inf\">: ixx must be finite"),
    ],
    ids=["origin-xyz-nan", "origin-rpy-inf", "origin-two-numbers", "axis-nan", "mass-nan", "mass-text", "inertia-inf"],
)  # fmt: skip
def test_numeric_attributes_that_are_not_finite_numbers_are_refused_naming_the_element(tmp_path, old, new, pattern):
    with pytest.raises(ModelError, match=pattern):
        from_urdf(_bad_urdf(tmp_path, old, new), actuated=["elbow"])


def _cartpole_with(tmp_path, old: str, new: str) -> Path:
    text = (ROBOTS / "cartpole.urdf").read_text()
    assert old in text
    path = tmp_path / "cart.urdf"
    path.write_text(text.replace(old, new, 1))
    return path


def test_limits_nan_and_one_sided_are_never_dropped(tmp_path):
    limit = '<limit lower="-2" upper="2" effort="100" velocity="5"/>'
    with pytest.raises(ModelError, match=r"<limit upper=\"nan\">: upper must be finite"):
        from_urdf(
            _cartpole_with(tmp_path, limit, '<limit lower="-2" upper="nan" effort="100" velocity="5"/>'),
            passive=["pole"],
        )  # noqa: E501
    # URDF's default for a missing lower is 0: applied, said in a warning, and the limit binds.
    one_sided = _cartpole_with(tmp_path, limit, '<limit upper="2" effort="100" velocity="5"/>')
    with pytest.warns(
        ServoconWarning, match=r"without lower; the URDF specification's default 0 is used: limits \[0, 2\]"
    ):  # noqa: E501
        problem = from_urdf(one_sided, passive=["pole"])
    names = [c.name for c in problem.model.conditions]
    assert names == ["cart lower limit", "cart upper limit"], names
    assert problem.model.nominal_configuration[0] == 1.0  # 0 is on the limit: the middle of [0, 2]
    # Both missing: [0, 0], a joint that cannot move, is refused.
    with pytest.raises(
        ModelError, match=r"Joint 'cart' has the limits \[0, 0\] \(URDF reads a missing lower or upper as 0\)"
    ):  # noqa: E501
        from_urdf(_cartpole_with(tmp_path, limit, '<limit effort="100" velocity="5"/>'), passive=["pole"])


def _link1_inertia(tmp_path, ixx: str, iyy: str, izz: str, ixy: str = "0") -> Path:
    inertia = '<inertia ixx="0.08333333333333333" ixy="0" ixz="0" iyy="0.08333333333333333" iyz="0" izz="0.001"/>'
    return _bad_urdf(tmp_path, inertia, f'<inertia ixx="{ixx}" ixy="{ixy}" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/>')


def test_non_physical_inertia_is_refused_naming_the_link_and_the_eigenvalue(tmp_path):
    with pytest.raises(ModelError, match=r"Link 'link1' has an inertia tensor with the negative eigenvalue -0\.5 "):
        from_urdf(_link1_inertia(tmp_path, "-0.5", "1", "1"), actuated=["elbow"])
    # Positive diagonal, indefinite tensor: the eigenvalues of [[1, 2], [2, 1]] are -1 and 3.
    with pytest.raises(ModelError, match=r"Link 'link1' has an inertia tensor with the negative eigenvalue -1 "):
        from_urdf(_link1_inertia(tmp_path, "1", "1", "1", ixy="2"), actuated=["elbow"])
    # Positive definite but no body: 3 > 1 + 1 breaks the triangle inequality of the principal moments.
    with pytest.raises(
        ModelError, match=r"Link 'link1' has the principal moments of inertia 1, 1, 3: the largest exceeds"
    ):  # noqa: E501
        from_urdf(_link1_inertia(tmp_path, "1", "1", "3"), actuated=["elbow"])
    # A thin rod (the largest moment equal to the sum of the others, written to 7 digits) is a body.
    from_urdf(_link1_inertia(tmp_path, "0.0833333", "0.0833334", "0.0000001"), actuated=["elbow"])


def test_joint_names_that_collide_with_generated_names_are_refused_naming_both(tmp_path):
    def renamed(old_new: dict[str, str]) -> Path:
        text = (ROBOTS / "acrobot.urdf").read_text()
        for old, new in old_new.items():
            text = text.replace(f'joint name="{old}"', f'joint name="{new}"')
        path = tmp_path / "renamed.urdf"
        path.write_text(text)
        return path

    with pytest.raises(
        ModelError,
        match=r"Joints 'a' and 'a_dot' both give the name 'a_dot' \(the velocity of joint 'a' and the coordinate of "
        r"joint 'a_dot'\)",
    ):
        from_urdf(renamed({"shoulder": "a", "elbow": "a_dot"}), actuated=["a_dot"])
    with pytest.raises(
        ModelError,
        match=r"Joints 'tau_elbow' and 'elbow' both give the name 'tau_elbow' \(the coordinate of joint "
        r"'tau_elbow' and the input",
    ):
        from_urdf(renamed({"shoulder": "tau_elbow"}), actuated=["elbow"])
    with pytest.raises(ModelError, match=r"Joint name 'sin' is reserved"):
        from_urdf(renamed({"shoulder": "sin"}), actuated=["elbow"])


def test_an_entity_used_in_an_attribute_is_refused_at_the_declaration_naming_it(tmp_path, monkeypatch):
    import lxml.etree

    text = (ROBOTS / "acrobot.urdf").read_text()
    laughs = "".join(f'<!ENTITY e{i} "{f"&e{i - 1};" * 10 if i else "ha"}">' for i in range(9))
    path = tmp_path / "laughs.urdf"
    path.write_text(
        text.replace("<robot ", f"<!DOCTYPE robot [{laughs}]>\n<robot ", 1).replace('name="acrobot"', 'name="&e8;"')
    )  # noqa: E501
    seen = []
    monkeypatch.setattr(lxml.etree, "parse", lambda *a, **k: seen.append(a) or pytest.fail("lxml saw the file"))
    with pytest.raises(ModelError, match=r"laughs\.urdf' declares the XML entities e0 \(<!ENTITY e0 \.\.\.>\)"):
        from_urdf(path, actuated=["elbow"])
    assert seen == []
