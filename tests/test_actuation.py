"""Fully actuated (m = f) and overactuated (m > f) models: the paper's eqs. (4)-(7) pointwise, and allocation.

The references are computed here without servocon's solver: the closed-form inverse kinematics of a planar
two-link arm, its velocities and accelerations from the arm's own Jacobian written here, and Pinocchio's RNEA
for the torques; the pseudo-inverse of the thrusters' directions and :func:`scipy.optimize.lsq_linear` (and the
closed-form minimum along the one-dimensional null space) for the point mass; the workspace boundary and the
first time the thrusters fall short, found by :func:`scipy.optimize.brentq` on closed forms.
"""

from __future__ import annotations

import functools
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize
import sympy as sp

import servocon
from servocon.exceptions import ControlSingularityError, ModelError, OptionError, RealizationError

pin = pytest.importorskip("pinocchio", reason="Pinocchio (pip install pin) is the reference for the arm's torques")

warnings.filterwarnings("ignore", category=servocon.ServoconWarning)

L1, L2, M1, M2, J1, J2, G = 1.0, 0.8, 2.0, 1.5, 0.1, 0.08, 9.81
# The tool's path: inside the workspace (0.2 < r < 1.8), on the elbow-up branch of the nominal configuration.
TOOL_PATH = {"x": "1.1 - 0.4*sin(pi*t/2)**2", "y": "0.3 + 0.6*sin(pi*t/4)**2"}
DURATION = 2.0


def arm_model(l1=L1, l2=L2):
    """Two links turning in the vertical x-y plane (gravity along -y), joint angles q1 (absolute) and q2
    (relative), both driven; the links' mass centres at their middles."""
    (q1, q2), (w1, w2) = servocon.make_symbols(["q1", "q2"])
    l1s, l2s, m1, m2, j1, j2, g = sp.symbols("l1 l2 m1 m2 J1 J2 g0", real=True)
    centres = [
        (l1s / 2 * sp.cos(q1), l1s / 2 * sp.sin(q1)),
        (l1s * sp.cos(q1) + l2s / 2 * sp.cos(q1 + q2), l1s * sp.sin(q1) + l2s / 2 * sp.sin(q1 + q2)),
    ]

    def speed2(point):
        return sum((sp.diff(c, q1) * w1 + sp.diff(c, q2) * w2) ** 2 for c in point)

    T = m1 * speed2(centres[0]) / 2 + m2 * speed2(centres[1]) / 2 + j1 * w1**2 / 2 + j2 * (w1 + w2) ** 2 / 2
    V = g * (m1 * centres[0][1] + m2 * centres[1][1])
    t1, t2 = sp.symbols("tau1 tau2", real=True)
    model = servocon.MechanicalModel.from_lagrangian(
        [q1, q2], [w1, w2], [t1, t2], T, V, input_forces=[t1, t2],
        parameters=dict(l1=l1, l2=l2, m1=M1, m2=M2, J1=J1, J2=J2, g0=G), nominal_configuration=[0.3, 1.0],
    )  # fmt: skip
    tool = [l1s * sp.cos(q1) + l2s * sp.cos(q1 + q2), l1s * sp.sin(q1) + l2s * sp.sin(q1 + q2)]
    return model, tool


def arm_problem(path=TOOL_PATH, t_end=DURATION):
    model, tool = arm_model()
    return servocon.ServoConstraintProblem(model, tool, servocon.Expression(path, t_end=t_end), output_names=["x", "y"])


@functools.cache
def _path_functions(x: str, y: str):
    s = sp.Symbol("t")
    exprs = [sp.sympify(text, locals={"t": s}) for text in (x, y)]  # the test's own text, not user input
    return [[sp.lambdify(s, sp.diff(e, s, order), "numpy") for order in range(3)] for e in exprs]


def path_derivatives(path, t):
    """The tool path and its first two derivatives at ``t``, differentiated by sympy here: (3, N, 2)."""
    out = np.zeros((3, len(t), 2))
    for j, functions in enumerate(_path_functions(path["x"], path["y"])):
        for order, function in enumerate(functions):
            out[order, :, j] = function(t) * np.ones_like(t)
    return out


def pinocchio_arm():
    """The same arm as a Pinocchio model: revolute joints about z, the second at (l1, 0, 0) of the first."""
    model = pin.Model()
    model.gravity.linear = np.array([0.0, -G, 0.0])
    joint = 0
    for i, (length, mass, inertia) in enumerate(((L1, M1, J1), (L2, M2, J2))):
        placement = pin.SE3(np.eye(3), np.array([L1 if i else 0.0, 0.0, 0.0]))
        joint = model.addJoint(joint, pin.JointModelRZ(), placement, f"j{i + 1}")
        body = pin.Inertia(mass, np.array([length / 2, 0.0, 0.0]), np.diag([inertia, inertia, inertia]))
        model.appendBodyToJoint(joint, body, pin.SE3.Identity())
    return model


def closed_form_torques(path, t, l1=L1, l2=L2, model=None):
    """Torques along the path by the arm's closed-form inverse kinematics (elbow up), its Jacobian written
    here, and Pinocchio's recursive Newton-Euler algorithm."""
    y = path_derivatives(path, t)
    x, z = y[0].T
    c2 = (x**2 + z**2 - l1**2 - l2**2) / (2 * l1 * l2)
    q2 = np.arccos(c2)
    q1 = np.arctan2(z, x) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    model = pinocchio_arm() if model is None else model
    data = model.createData()
    torques = []
    for i in range(len(t)):
        a, b = q1[i], q1[i] + q2[i]
        J = np.array(
            [[-l1 * np.sin(a) - l2 * np.sin(b), -l2 * np.sin(b)], [l1 * np.cos(a) + l2 * np.cos(b), l2 * np.cos(b)]]
        )
        v = np.linalg.solve(J, y[1, i])
        wa, wb = v[0], v[0] + v[1]
        # d/dt(J) v: the tool's acceleration at zero joint acceleration.
        bias = np.array(
            [-l1 * np.cos(a) * wa**2 - l2 * np.cos(b) * wb**2, -l1 * np.sin(a) * wa**2 - l2 * np.sin(b) * wb**2]
        )
        acc = np.linalg.solve(J, y[2, i] - bias)
        torques.append(pin.rnea(model, data, np.array([q1[i], q2[i]]), v, acc).copy())
    return np.array(torques), np.column_stack([q1, q2])


def test_fully_actuated_arm_torques_equal_pinocchio_rnea():
    problem = arm_problem()
    analysis = problem.analyze()
    assert analysis.actuation == "fully actuated" and analysis.fully_specified
    assert analysis.internal_dynamics_dim == 0 and analysis.internal_dynamics == "none"
    assert "fully specified" in str(analysis)
    result = problem.solve(dt=1e-2)
    reference, Q = closed_form_torques(TOOL_PATH, result.t)
    # Pointwise: the inverse kinematics converges to rounding, so only rounding of the two solves with H and
    # of the torques (~1e-15 relative, times cond(H) <= ~10 on this path) separates them: 1e-9 relative leaves
    # room for the path's conditioning while any discretisation (a step of 1e-2 s) would show at 1e-4.
    scale = np.max(np.abs(reference))
    assert np.max(np.abs(result.u - reference)) <= 1e-9 * scale
    assert np.max(np.abs(result.q - Q)) <= 1e-12
    assert result.verification.ok, result.verification.reasons
    assert result.provenance["actuation"] == "fully actuated"


def test_the_arm_through_the_workspace_boundary_is_refused_at_the_stretching_time():
    # The tool reaches r = l1 + l2 (the stretched arm, rank H = 1) when x^2 + y^2 = 1.8^2.
    path = {"x": "1.0 + 0.5*t", "y": "0.1*t"}
    reach = scipy.optimize.brentq(lambda t: (1 + 0.5 * t) ** 2 + (0.1 * t) ** 2 - (L1 + L2) ** 2, 0.0, 2.0)
    problem = arm_problem(path)
    with pytest.raises(ControlSingularityError, match="kinematic singularity") as error:
        problem.solve(dt=1e-2)
    reported = float(str(error.value).split("at t = ")[1].split(" s")[0])
    # Bisected to 2^-50 of a step on "a regular configuration exists": the singular value is ~sqrt(t* - t) there,
    # and falls below the singularity threshold 1e-8 within ~1e-16 s of t*: 1e-6 s is the printed digits' size.
    assert abs(reported - reach) <= 1e-6


def test_a_path_touching_the_boundary_is_refused_where_it_touches():
    # x = 1.8 - 0.3 (t - 1)^2 with y = 0.1 t touches r = 1.8 first where x^2 + y^2 = 3.24; the path is out
    # of reach just after, so the refusal names the first time it reaches the boundary.
    path = {"x": "1.8 - 0.3*(t - 1)**2", "y": "0.1*t"}
    reach = scipy.optimize.brentq(lambda t: (1.8 - 0.3 * (t - 1) ** 2) ** 2 + (0.1 * t) ** 2 - 1.8**2, 0.0, 1.0)
    with pytest.raises(ControlSingularityError) as error:
        arm_problem(path).solve(dt=3e-3)
    reported = float(str(error.value).split("at t = ")[1].split(" s")[0])
    assert abs(reported - reach) <= 1e-6  # as above


def test_the_analysis_names_a_kinematic_singularity_on_the_motion():
    analysis = arm_problem({"x": "1.0 + 0.5*t", "y": "0.1*t"}).analyze()
    assert analysis.crossings and analysis.crossings[0].kind == "kinematic"
    assert "kinematic singularity" in str(analysis)


def test_plans_of_a_fully_actuated_arm_run_other_parameters():
    """prepare/run/run_many: a heavier second link needs other torques, as the reference says."""
    problem = arm_problem()
    plan = problem.prepare(dt=2e-2)
    heavy = plan.run(parameters={"m2": 3.0})
    model = pinocchio_arm()
    model.inertias[2] = pin.Inertia(3.0, np.array([L2 / 2, 0.0, 0.0]), np.diag([J2, J2, J2]))
    reference, _ = closed_form_torques(TOOL_PATH, heavy.t, model=model)
    assert np.max(np.abs(heavy.u - reference)) <= 1e-9 * np.max(np.abs(reference))  # as in the arm test
    summaries = plan.run_many([{"m2": 1.5}, {"m2": 3.0}])
    assert all(s.ok and s.verified for s in summaries)
    assert summaries[1].peak_inputs["tau2"] == pytest.approx(np.max(np.abs(reference[:, 1])), rel=1e-9)


# -- overactuated: a point mass in the vertical plane with three thrusters -----------------------------------
ANGLES = np.deg2rad([90.0, 210.0, 330.0])
DIRECTIONS = np.vstack([np.cos(ANGLES), np.sin(ANGLES)])  # columns: the thrust directions
MASS = 2.0
HOVER_PATH = {"px": "0.5*(1 - cos(pi*t/2))", "py": "0.25*(1 - cos(pi*t/2))"}


def thruster_problem(path=HOVER_PATH):
    model = servocon.MechanicalModel.from_matrices(
        ["x", "y"], ["u1", "u2", "u3"], [["m", 0], [0, "m"]], [0, 0], [0, "-m*g0"], DIRECTIONS.tolist(),
        parameters=dict(m=MASS, g0=G),
    )  # fmt: skip
    trajectory = servocon.Expression(path, t_end=2.0)
    return servocon.ServoConstraintProblem(model, ["x", "y"], trajectory, output_names=["px", "py"])


def required_force(t, path=HOVER_PATH):
    """What the thrusters must supply: m a + (0, m g), from the path differentiated here."""
    y = path_derivatives({"x": path["px"], "y": path["py"]}, t)
    return MASS * y[2] + np.array([0.0, MASS * G])


def test_overactuated_minimum_norm_is_the_pseudo_inverse():
    problem = thruster_problem()
    assert problem.analyze().actuation == "overactuated"
    result = problem.solve(dt=1e-2, allocation="minimum-norm")
    reference = required_force(result.t) @ np.linalg.pinv(DIRECTIONS).T
    # Constant B and M: one pseudo-inverse each, rounding only (~1e-15 of the force of ~20 N).
    assert np.max(np.abs(result.u - reference)) <= 1e-12 * np.max(np.abs(reference))
    assert result.verification.ok
    # Weighted: u = W^-1 B^T (B W^-1 B^T)^-1 tau, the weighted minimum-norm solution written out here.
    weights = np.array([1.0, 4.0, 0.25])
    weighted = problem.solve(dt=1e-2, weights={"u1": 1.0, "u2": 4.0, "u3": 0.25})
    Winv = np.diag(1 / weights)
    gain = Winv @ DIRECTIONS.T @ np.linalg.inv(DIRECTIONS @ Winv @ DIRECTIONS.T)
    expected = required_force(weighted.t) @ gain.T
    assert np.max(np.abs(weighted.u - expected)) <= 1e-12 * np.max(np.abs(expected))  # as above


def null_space_reference(tau, lo, hi, preferred):
    """The nearest-preferred u with B u = tau and lo <= u <= hi, in closed form: u = u0 + n s along the one null
    direction n of B, the quadratic in s clamped to the interval the bounds leave."""
    n = scipy.linalg.null_space(DIRECTIONS)[:, 0]
    u0 = np.linalg.pinv(DIRECTIONS) @ tau
    s_best = n @ (preferred - u0)
    with np.errstate(divide="ignore"):
        ends = np.sort(np.vstack([(lo - u0) / n, (hi - u0) / n]), axis=0)
    s_lo, s_hi = np.max(ends[0]), np.min(ends[1])
    assert s_lo <= s_hi
    return u0 + n * np.clip(s_best, s_lo, s_hi)


def test_overactuated_bounded_allocation_equals_lsq_linear():
    problem = thruster_problem()
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([40.0, 15.0, 15.0])  # thrusters push only
    preferred = np.array([0.0, 2.0, 2.0])
    allocation = servocon.Allocation(
        bounds={f"u{i + 1}": (lo[i], hi[i]) for i in range(3)}, preferred={"u2": 2.0, "u3": 2.0}
    )
    result = problem.solve(dt=2e-2, allocation=allocation)
    assert np.all(result.u >= lo) and np.all(result.u <= hi)
    taus = required_force(result.t)
    for u, tau in zip(result.u, taus, strict=True):
        # scipy's bounded least squares on [rho B; I] u = [rho tau; preferred]: as rho grows its solution tends
        # to that of B u = tau exactly, with an offset ~ |multiplier| / rho^2; rho = 1e7 puts it below 1e-12 N.
        rho = 1e7
        A = np.vstack([rho * DIRECTIONS, np.eye(3)])
        b = np.concatenate([rho * tau, preferred])
        ls = scipy.optimize.lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-15).x
        # 1e-8 relative to the ~20 N thrusts: the penalty's offset and lsq_linear's tolerance, far below any
        # other choice of the free thrust (the null direction moves all three by the same order).
        assert np.max(np.abs(u - ls)) <= 1e-8 * np.max(np.abs(ls))
        assert np.max(np.abs(u - null_space_reference(tau, lo, hi, preferred))) <= 1e-10 * np.max(np.abs(ls))
    assert result.verification.ok


def test_bounds_no_allocation_can_meet_are_refused_at_the_first_time():
    # Thruster 1 points up and the others down-and-sideways: the vertical force u1 - (u2 + u3)/2 with u2, u3 >= 0
    # needs u1 >= F_y + |F_x| / sqrt(3) (the least u2 + u3 for the sideways force 2|F_x|/sqrt(3)).
    # A climb from rest whose acceleration grows from 0: hovering (19.6 N) fits below u1_max, the climb does not.
    u1_max = 21.5
    path = {"px": "0.3*(t - sin(pi*t)/pi)", "py": "0.5*(t - sin(pi*t)/pi)"}
    problem = thruster_problem(path)
    bounds = {"u1": (0.0, u1_max), "u2": (0.0, math.inf), "u3": (0.0, math.inf)}

    def shortfall(t):
        F = required_force(np.array([t]), path)[0]
        return F[1] + abs(F[0]) / math.sqrt(3) - u1_max

    times = np.linspace(0, 2, 2001)
    F = required_force(times, path)
    first = np.flatnonzero(F[:, 1] + np.abs(F[:, 0]) / math.sqrt(3) - u1_max > 0)[0]
    exact = scipy.optimize.brentq(shortfall, times[first - 1], times[first])
    with pytest.raises(RealizationError, match="No allocation") as error:
        problem.solve(dt=1e-2, allocation=servocon.Allocation(bounds=bounds))
    message = str(error.value)
    reported = float(message.split("from t = ")[1].split(" s")[0])
    # Bisected pointwise to 2^-50 of a step between the grid points; the feasibility test (relative residual
    # 1e-9) moves the boundary by ~1e-9 N / (dF/dt ~ 10 N/s): 1e-6 s is far above both.
    assert abs(reported - exact) <= 1e-6
    assert "u1 = 21.5 (its upper bound)" in message
    assert exact > 0.05  # a time inside the motion, not its start


def test_fully_actuated_urdf_with_a_tool_frame_output(tmp_path):
    pytest.importorskip("yourdfpy", reason="from_urdf reads URDF files with yourdfpy")
    urdf = f"""<?xml version="1.0"?>
<robot name="arm2">
  <link name="base"/>
  <link name="link1"><inertial><origin xyz="{L1 / 2} 0 0"/><mass value="{M1}"/>
    <inertia ixx="{J1}" ixy="0" ixz="0" iyy="{J1}" iyz="0" izz="{J1}"/></inertial></link>
  <link name="link2"><inertial><origin xyz="{L2 / 2} 0 0"/><mass value="{M2}"/>
    <inertia ixx="{J2}" ixy="0" ixz="0" iyy="{J2}" iyz="0" izz="{J2}"/></inertial></link>
  <link name="tool"/>
  <joint name="q1" type="revolute"><parent link="base"/><child link="link1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="200" velocity="10"/></joint>
  <joint name="q2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="{L1} 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="200" velocity="10"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="link2"/><child link="tool"/><origin xyz="{L2} 0 0"/></joint>
</robot>
"""
    path = tmp_path / "arm2.urdf"
    path.write_text(urdf)
    problem = servocon.from_urdf(
        path, passive=[], gravity=(0.0, -G, 0.0), outputs=["tool.x", "tool.y"],
        trajectory=servocon.Expression({"tool_x": TOOL_PATH["x"], "tool_y": TOOL_PATH["y"]}, t_end=DURATION),
        configuration={"q1": 0.3, "q2": 1.0},
    )  # fmt: skip
    assert problem.model.actuation == "fully actuated"
    result = problem.solve(dt=2e-2)
    # Pinocchio reads the same file as its own model: its RNEA on the closed-form inverse kinematics.
    reference_model = pin.buildModelFromXML(urdf)
    reference_model.gravity.linear = np.array([0.0, -G, 0.0])
    reference, _ = closed_form_torques(TOOL_PATH, result.t, model=reference_model)
    assert np.max(np.abs(result.u - reference)) <= 1e-9 * np.max(np.abs(reference))  # as in the arm test


# -- refusals ------------------------------------------------------------------------------------------------
def test_the_number_of_outputs_of_a_fully_specified_model_is_f():
    model, tool = arm_model()
    with pytest.raises(ModelError, match=r"give f = 2 independent outputs"):
        servocon.ServoConstraintProblem(model, tool[:1], servocon.RestToRest([1.0], [1.1], 1.0))


def test_an_underactuated_model_with_more_inputs_than_outputs_is_refused():
    problem = servocon.load("crane2d")
    with pytest.raises(ModelError, match="one output per input"):
        servocon.ServoConstraintProblem(
            problem.model, problem.output_function[:1, :], servocon.RestToRest([0], [1], 1.0)
        )


@pytest.mark.parametrize(
    ("allocation", "weights", "match"),
    [
        (servocon.Allocation(bounds={"u9": (0, 1)}), None, "unknown inputs u9"),
        (servocon.Allocation(bounds={"u1": (2, 1)}), None, "lo > hi"),
        (servocon.Allocation(bounds={"u1": (0, math.nan)}), None, r"must be \(lo, hi\)"),
        (servocon.Allocation(weights={"u1": 0.0}), None, "positive finite"),
        (servocon.Allocation(preferred={"u1": math.inf}), None, "finite number"),
        ("least-squares", None, "must be 'minimum-norm'"),
        ("minimum-norm", {"u1": -1.0}, "positive finite"),
        (servocon.Allocation(), {"u1": 1.0}, "inside the Allocation"),
    ],
)
def test_bad_allocations_are_refused_before_work(allocation, weights, match):
    with pytest.raises(OptionError, match=match):
        thruster_problem().prepare(allocation=allocation, weights=weights)


def test_allocation_of_unique_inputs_and_options_that_do_not_apply_are_refused():
    with pytest.raises(OptionError, match="its inputs are unique"):
        arm_problem().prepare(allocation="minimum-norm")
    with pytest.raises(OptionError, match="takes no method"):
        arm_problem().prepare(method="bdf2")
    with pytest.raises(OptionError, match="solved pointwise"):
        arm_problem().prepare(formulation="projection")
    with pytest.raises(OptionError, match="takes no initial_state"):
        arm_problem().solve(dt=0.1, initial_state=([0.3, 1.0], [0.0, 0.0]))


def test_an_overactuated_model_that_leaves_a_coordinate_undriven_is_refused():
    # Three inputs that all push along (1, 2): y - 2 x is never driven, whatever the allocation.
    model = servocon.MechanicalModel.from_matrices(
        ["x", "y"], ["u1", "u2", "u3"], sp.eye(2), [0, 0], [0, 0], [[1, 2, 3], [2, 4, 6]]
    )
    with pytest.raises(ModelError, match=r"rank 1 < f = 2 .*drive every coordinate"):
        servocon.ServoConstraintProblem(model, ["x", "y"], servocon.RestToRest([0, 0], [1, 1], 1.0))


def test_the_actuation_example_does_what_it_says(capsys):
    import runpy

    example = runpy.run_path(str(Path(__file__).resolve().parents[1] / "examples" / "actuation.py"))
    example["main"](["--dt", "0.01"])
    out = capsys.readouterr().out
    assert "fully actuated (fully specified" in out
    assert out.count("verification ok") == 3
    assert "push only:    least thrust 0.000 N" in out
    assert "u1 = 20.5 (its upper bound)" in out


def test_the_command_line_solves_a_fully_actuated_urdf_unchanged(tmp_path):
    """``servocon solve`` with every joint driven: the table has the torques the Python solve gives."""
    pytest.importorskip("yourdfpy", reason="from_urdf reads URDF files with yourdfpy")
    import pandas as pd
    from typer.testing import CliRunner

    from servocon.cli.app import app

    robot = str(Path(__file__).resolve().parents[1] / "examples" / "robots" / "pendubot.urdf")
    out = tmp_path / "pendubot.csv"
    arguments = ["solve", robot, "--actuated", "shoulder,elbow", "--output", "tip.x", "--output", "tip.z"]
    arguments += ["--configuration", "shoulder=-0.5,elbow=1.0", "--start", "0.6,-1.5", "--end", "-0.6,-1.5"]
    result = CliRunner().invoke(app, [*arguments, "--tau", "2", "--dt", "0.01", "--out", str(out)])
    assert result.exit_code == 0, result.output
    table = pd.read_csv(out)
    python = servocon.from_urdf(
        robot, actuated=["shoulder", "elbow"], outputs=["tip.x", "tip.z"],
        trajectory=servocon.RestToRest([0.6, -1.5], [-0.6, -1.5], 2.0), configuration={"shoulder": -0.5, "elbow": 1.0},
    ).solve(dt=0.01)  # fmt: skip
    # The same solve, written as text with 17 significant digits and read back.
    assert np.allclose(table[["tau_shoulder", "tau_elbow"]].to_numpy(), python.u, rtol=1e-12, atol=1e-12)


def test_the_check_is_sharp_on_a_rest_to_rest_move_of_the_smoothness_a_pointwise_solve_chooses():
    """A pointwise solve (index 3) needs y~'' continuous: "auto" chooses smoothness 2, whose third derivative
    jumps at the ends.  The check differentiates only q and v (built from y~, y~'), so its own error estimate
    stays at rounding there, its equation tolerance far below the 10 % cap, and 1 % more thrust on one
    thruster is caught."""
    import dataclasses

    move = servocon.RestToRest([0.0, 0.0], [0.5, 0.25], 2.0)
    problem = thruster_problem().with_trajectory(move)
    result = problem.solve(dt=1e-2)
    assert result.provenance["smoothness"]["value"] == 2
    verification = result.verification
    assert verification.ok
    # Rounding: the 7-point differences of degree-5 polynomial pieces are exact up to ~1e-13 relative; 1e-9
    # leaves four orders, far below the ~1 relative error the jump of y~''' at the ends would give.
    assert verification.details["check_error"] < 1e-9
    assert verification.tolerance["equation"] < 1e-5  # what a 1 % error (~1e-2 of the scale) must exceed
    solved = problem.with_trajectory(move.with_smoothness(2))  # the maneuver the solve ran
    assert servocon.verify(solved, result).ok
    U = result.u.copy()
    U[:, 1] *= 1.01
    wrong = servocon.verify(solved, dataclasses.replace(result, u=U))
    assert not wrong.ok and wrong.details["dynamic_defect"] > 1e-3


def test_the_independent_check_fails_wrong_inputs_of_a_fully_specified_solve():
    """The check stays live without the plant simulation: 1 % more thrust on one thruster breaks the equations
    of motion, a configuration moved by 1e-6 m breaks the tracking."""
    import dataclasses

    problem = thruster_problem()
    result = problem.solve(dt=1e-2)
    assert servocon.verify(problem, result).ok
    U = result.u.copy()
    U[:, 1] *= 1.01
    assert not servocon.verify(problem, dataclasses.replace(result, u=U)).ok
    assert not servocon.verify(problem, dataclasses.replace(result, q=result.q + 1e-6)).ok


# -- the allocation from model files and the command line ------------------------------------------------------
THRUSTER_FILE = """\
name: thrusters
coordinates: {x: {unit: m}, y: {unit: m}}
inputs: {u1: {unit: N}, u2: {unit: N}, u3: {unit: N}}
parameters: {m: 2.0, g0: 9.81}
kinetic_energy: m*(x_dot**2 + y_dot**2)/2
potential_energy: m*g0*y
generalized_forces: {x: -sqrt(3)/2*u2 + sqrt(3)/2*u3, y: u1 - u2/2 - u3/2}
outputs: {px: x, py: y}
maneuver: {expression: {px: 0.5*(1 - cos(pi*t/2)), py: 0.25*(1 - cos(pi*t/2))}, t_end: 2.0}
"""
PUSH_ONLY = "allocation:\n  bounds: {u1: {low: 0, high: 40}, u2: {low: 0, high: 15}, u3: {low: 0}}\n"
PUSH_ONLY += "  preferred: {u2: 2, u3: 2}\n"


def bounded_reference(t):
    """The nearest-preferred thrusts within the push-only bounds (u3 unbounded above), in closed form."""
    lo, hi, preferred = np.zeros(3), np.array([40.0, 15.0, np.inf]), np.array([0.0, 2.0, 2.0])
    return np.array([null_space_reference(tau, lo, hi, preferred) for tau in required_force(t)])


def weighted_reference(t, weights):
    """u = W^-1 B^T (B W^-1 B^T)^-1 tau, the weighted minimum-norm thrusts."""
    Winv = np.diag(1 / np.asarray(weights))
    return required_force(t) @ (Winv @ DIRECTIONS.T @ np.linalg.inv(DIRECTIONS @ Winv @ DIRECTIONS.T)).T


def test_a_model_file_allocation_in_yaml_and_toml_equals_the_closed_form(tmp_path):
    path = tmp_path / "thrusters.yaml"
    path.write_text(THRUSTER_FILE + PUSH_ONLY, encoding="utf-8")
    result = servocon.load(str(path)).solve(dt=2e-2)
    reference = bounded_reference(result.t)
    free = np.array(
        [null_space_reference(tau, -np.inf, np.inf, np.array([0, 2.0, 2.0])) for tau in required_force(result.t)]
    )
    assert np.max(np.abs(free - reference)) > 0.1  # the bounds bind (a thruster would pull without them)
    # 1e-10 of the ~20 N thrusts: the polished bounded solve to rounding (as in the lsq_linear test).
    assert np.max(np.abs(result.u - reference)) <= 1e-10 * np.max(np.abs(reference))
    # TOML, weights only: the weighted minimum norm; a solve's own allocation= overrides the file's.
    toml = tmp_path / "thrusters.toml"
    toml.write_text(
        'name = "thrusters"\ncoordinates = {x = {}, y = {}}\ninputs = {u1 = {}, u2 = {}, u3 = {}}\n'
        'parameters = {m = 2.0, g0 = 9.81}\nkinetic_energy = "m*(x_dot**2 + y_dot**2)/2"\n'
        'potential_energy = "m*g0*y"\n'
        'generalized_forces = {x = "-sqrt(3)/2*u2 + sqrt(3)/2*u3", y = "u1 - u2/2 - u3/2"}\n'
        'outputs = {px = "x", py = "y"}\n'
        'maneuver = {expression = {px = "0.5*(1 - cos(pi*t/2))", py = "0.25*(1 - cos(pi*t/2))"}, t_end = 2.0}\n'
        "[allocation]\nweights = {u2 = 4}\n",
        encoding="utf-8",
    )
    problem = servocon.load(str(toml))
    weighted = problem.solve(dt=2e-2)
    expected = weighted_reference(weighted.t, [1.0, 4.0, 1.0])
    assert np.max(np.abs(weighted.u - expected)) <= 1e-12 * np.max(np.abs(expected))  # as the pseudo-inverse
    plain = problem.solve(dt=2e-2, allocation="minimum-norm", weights={"u1": 1.0})
    expected = weighted_reference(plain.t, [1.0, 1.0, 1.0])
    assert np.max(np.abs(plain.u - expected)) <= 1e-12 * np.max(np.abs(expected))


def test_the_command_line_chooses_the_allocation(tmp_path):
    from typer.testing import CliRunner

    from servocon.cli.app import app
    from servocon.files.table_reading import read_table

    path = tmp_path / "thrusters.yaml"
    path.write_text(THRUSTER_FILE, encoding="utf-8")
    runner = CliRunner()
    out = tmp_path / "bounded.csv"
    bounds = ["--bound", "u1=0:40", "--bound", "u2=0:15", "--bound", "u3=0:inf"]
    preferred = ["--preferred", "u2=2", "--preferred", "u3=2"]
    solved = runner.invoke(app, ["solve", str(path), "--dt", "0.02", *bounds, *preferred, "--out", str(out)])
    assert solved.exit_code == 0, solved.output
    table = read_table(out)
    t, U = table.column("t"), np.column_stack([table.column(f"u{i}") for i in (1, 2, 3)])
    # 1e-9: the table's 12 significant digits of ~20 N thrusts, above the solve's 1e-10.
    assert np.max(np.abs(U - bounded_reference(t))) <= 1e-9 * np.max(np.abs(U))
    out = tmp_path / "weighted.csv"
    weighted = ["--allocation", "minimum-norm", "--weight", "u2=4"]
    assert runner.invoke(app, ["solve", str(path), "--dt", "0.02", *weighted, "--out", str(out)]).exit_code == 0
    table = read_table(out)
    t, U = table.column("t"), np.column_stack([table.column(f"u{i}") for i in (1, 2, 3)])
    assert np.max(np.abs(U - weighted_reference(t, [1.0, 4.0, 1.0]))) <= 1e-9 * np.max(np.abs(U))  # as above


@pytest.mark.parametrize(
    "section, message",
    [
        ("allocation:\n  weights: {u4: 1}\n", r"allocation.weights.u4.*unknown inputs u4; the inputs are u1, u2, u3"),
        ("allocation:\n  weights: {u1: -1}\n", r"allocation.weights.u1.*must be a positive finite number"),
        ("allocation:\n  bounds: {u1: {low: 5, high: 1}}\n", r"allocation.bounds.u1.*lo > hi"),
        ("allocation:\n  preferred: {u1: .nan}\n", r"allocation.preferred.u1.*must be a finite number"),
        ("allocation:\n  bounds: {u1: {lo: 0}}\n", r"allocation.bounds.u1"),
    ],
)
def test_a_bad_model_file_allocation_is_refused_with_its_entry(tmp_path, section, message):
    path = tmp_path / "thrusters.yaml"
    path.write_text(THRUSTER_FILE + section, encoding="utf-8")
    with pytest.raises(servocon.ModelFileError, match=message):
        servocon.load(str(path))


def test_an_allocation_where_the_inputs_are_unique_is_refused(tmp_path):
    from typer.testing import CliRunner

    from servocon.cli.app import app

    model, _ = arm_model()
    with pytest.raises(ModelError, match="its inputs are unique; an allocation is for an overactuated model"):
        model.with_allocation(weights={"tau1": 2.0})
    crane = Path(__file__).resolve().parents[1] / "examples" / "models" / "crane2d.yaml"
    path = tmp_path / "crane.yaml"
    path.write_text(crane.read_text(encoding="utf-8") + "\nallocation:\n  weights: {F: 2}\n", encoding="utf-8")
    with pytest.raises(servocon.ModelFileError, match="key 'allocation'.*an allocation is for an overactuated"):
        servocon.load(str(path))
    runner = CliRunner()
    refused = runner.invoke(app, ["solve", "crane2d", "--weight", "F=2"])
    assert refused.exit_code != 0 and "its inputs are unique" in refused.output
    assert "expected minimum-norm, got 'lsq'" in runner.invoke(app, ["solve", "crane2d", "--allocation", "lsq"]).output
    assert "expected LO:HI" in runner.invoke(app, ["solve", "crane2d", "--bound", "F=1"]).output
