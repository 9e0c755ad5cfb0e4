"""Robots from URDF files through the whole servocon pipeline: every solve route against the others and against
closed forms, the plant driven by the computed inputs, stable inversion, the exported C, sweeps and tracking.

``servocon.from_urdf`` returns an ordinary ``ServoConstraintProblem``; nothing below knows where it came from.
The comparisons of one route with another (every route against servocon's own Radau IIA at 1 ms, adaptive against
fixed Radau, the C code against the Python solve) are self-consistency: they show that the routes agree, not that
they are right.  What no one tuned: the closed form of a flat two-mass chain written here, the equilibria of the
example robots worked out by hand, the convergence order of the fixed-step methods, and scipy's DOP853 on the
plant driven by the computed inputs.
"""

from __future__ import annotations

import io
import shutil
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip(
    "yourdfpy", reason="servocon.models.urdf reads URDF files with yourdfpy (pip install 'servocon[robotics]')"
)

import servocon  # noqa: E402
from servocon import RestToRest  # noqa: E402
from servocon.exceptions import ControlSingularityError  # noqa: E402
from servocon.models.urdf import from_urdf  # noqa: E402
from servocon.routes.c_export import export_c  # noqa: E402
from servocon.tracking import Plant  # noqa: E402
from servocon.verification.simulate import simulate  # noqa: E402

warnings.filterwarnings("ignore", category=servocon.ServoconWarning)

ROBOTS = Path(__file__).resolve().parents[1] / "examples" / "robots"
T_END = 3.0  # the 2 s maneuvers and 1 s at rest after them
compiler = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")

# Two bodies on a rail along x (no gravity along it): body1 driven by tau_x1, body2 on a spring of 50 N/m at the
# passive relative joint "gap", 0.5 m ahead of body1 when the spring is relaxed.  The output body2.x is flat.
TWO_MASS = """<?xml version="1.0"?>
<robot name="two_mass">
  <link name="rail"/>
  <link name="body1">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="body2">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="2.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="x1" type="prismatic">
    <parent link="rail"/><child link="body1"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-10" upper="10" effort="100" velocity="5"/>
  </joint>
  <joint name="gap" type="prismatic">
    <parent link="body1"/><child link="body2"/><origin xyz="0.5 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="100" velocity="5"/>
  </joint>
</robot>
"""
M1, M2, STIFFNESS, OFFSET = 1.0, 2.0, 50.0, 0.5


def elastic_arm_problem(smoothness=5):
    """elastic_arm3.urdf, j1 and j2 driven to 0.5 and -0.3 rad in 2 s; the damper at j3 makes the internal
    dynamics (the elastic link's swing) stable.  Smoothness 5 lets every method up to Radau IIA keep its order
    (orthogonal realization: smoothness >= order, servocon.routes.smoothness)."""
    return from_urdf(
        ROBOTS / "elastic_arm3.urdf",
        actuated=["j1", "j2"],
        springs={"j3": (10.0, 0.0)},
        dampers={"j3": 0.2},
        outputs=["j1", "j2"],
        trajectory=RestToRest([0.0, 0.0], [0.5, -0.3], 2.0, smoothness=smoothness),
    )


def acrobot_problem():
    """acrobot.urdf, the absolute angle of link 2 from 0 to 0.5 rad in 2 s (marginal internal dynamics); the
    output is an expression, so it is named y1."""
    return from_urdf(
        ROBOTS / "acrobot.urdf",
        actuated=["elbow"],
        outputs=["shoulder + elbow"],
        trajectory=RestToRest([0.0], [0.5], 2.0, smoothness=5),
    )


@pytest.fixture(scope="module")
def elastic_arm():
    return elastic_arm_problem()


@pytest.fixture(scope="module")
def acrobot():
    return acrobot_problem()


@pytest.fixture(scope="module")
def cartpole():
    return from_urdf(
        ROBOTS / "cartpole.urdf", actuated=["cart"], outputs=["cart"], trajectory=RestToRest([0.0], [0.5], 2.0)
    )


@pytest.fixture(scope="module")
def pendubot():
    return from_urdf(
        ROBOTS / "pendubot.urdf",
        actuated=["shoulder"],
        outputs=["atan2(-tip.x, -tip.z)"],
        trajectory=RestToRest([0.0], [0.3], 2.0),
    )


@pytest.fixture(scope="module")
def two_mass(tmp_path_factory):
    path = tmp_path_factory.mktemp("urdf") / "two_mass.urdf"
    path.write_text(TWO_MASS)
    # Smoothness 8: BDF-k on this flat problem of index 5 keeps order k for smoothness >= index + k - 2.
    return from_urdf(
        path,
        actuated=["x1"],
        springs={"gap": (STIFFNESS, 0.0)},
        outputs=["body2.x"],
        trajectory=RestToRest([OFFSET], [OFFSET + 1.0], 2.0, smoothness=8),
    )


def _references(problem):
    return problem.solve(formulation="projection", method="radau", t_end=T_END)


@pytest.fixture(scope="module")
def references(elastic_arm, acrobot):
    return {"elastic_arm": (elastic_arm, _references(elastic_arm)), "acrobot": (acrobot, _references(acrobot))}


# -- self-consistency: every route against servocon's Radau IIA --------------------------------------------------------

# (formulation, method, options, bound on max |u - u_Radau| / max |u_Radau|).  Both robots are index 3 with
# orthogonal realization: DAE (15) and (18) have index 1 and ODE (13) is an ODE, so every method keeps its order
# and the error is C dt^k.  Measured at dt = 1 ms (elastic arm / acrobot), the bounds 3-7x above the larger:
ROUTES = [
    ("ode", "bdf3", {}, 1e-7),  # 2.9e-8 / 7.6e-9
    ("projection", "bdf3", {}, 1e-7),  # 3.3e-8 / 2.4e-9
    ("coordinates", "bdf3", {}, 1e-7),  # 2.3e-8 / 4.2e-9
    ("projection", "bdf3", {"compiled": False}, 1e-7),  # the Python loop: the compiled numbers, 3.3e-8 / 2.4e-9
    ("reduced", "bdf3", {}, 1e-7),  # hidden constraints exact, the internal motion by BDF3: 2.3e-8 / 8.0e-9
    ("projection", "euler", {}, 5e-3),  # scheme (19): 1.2e-3 / 4.0e-4
    ("coordinates", "euler", {}, 5e-3),  # scheme (20): 4.1e-4 / 7.6e-4
    ("index3", "euler", {}, 5e-3),  # the initial DAE (11): 1.8e-3 / 4.2e-4
    ("projection", "bdf2", {}, 2e-5),  # 5.6e-6 / 1.1e-6
    ("projection", "bdf4", {}, 2e-9),  # 3.5e-10 / 1.5e-11
    ("projection", "bdf5", {}, 5e-10),  # 9.6e-11 / 1.1e-11, near the reference's own error
    ("ode", "radau", {}, 5e-10),  # the same Radau steps on another formulation: 9.5e-11 / 1.1e-11
    ("coordinates", "radau", {}, 5e-10),  # 9.5e-11 / 1.1e-11
    ("ode", "cvodes", {"rtol": 1e-10, "atol": 1e-12}, 1e-8),  # error control at 1e-10: 1.4e-9 / 2.3e-9
]


@pytest.mark.parametrize("robot", ["elastic_arm", "acrobot"])
@pytest.mark.parametrize(
    "formulation, method, options, bound",
    ROUTES,
    ids=lambda value: (
        "-".join(map(str, value.values())) if isinstance(value, dict) else None if isinstance(value, str) else ""
    ),
)
def test_self_consistency_every_route_agrees_with_radau_and_passes_verification(
    references, robot, formulation, method, options, bound
):
    problem, reference = references[robot]
    r = problem.solve(formulation=formulation, method=method, t_end=T_END, **options)
    assert np.allclose(r.t, reference.t, atol=1e-12)  # every route reports on the 1 ms grid
    scale = np.max(np.abs(reference.u))
    assert np.max(np.abs(r.u - reference.u)) <= bound * scale, r.provenance["route"]
    # Positions are one integration (two for index 3) smoother than the inputs: within the same bound, in rad.
    assert np.max(np.abs(r.q - reference.q)) <= bound
    assert r.verification.ok, r.verification


@compiler
def test_machine_code_gives_the_numbers_of_the_compiled_blocks(acrobot):
    interpreted = acrobot.solve(formulation="projection", method="bdf3", t_end=T_END, compiled=True)
    jit = acrobot.solve(formulation="projection", method="bdf3", t_end=T_END, compiled="jit")
    # The same CasADi functions, interpreted or compiled by the C compiler: rounding only (measured 1.0e-13 N m,
    # 2.7e-14 rad).
    assert np.max(np.abs(jit.u - interpreted.u)) < 1e-10
    assert np.max(np.abs(jit.q - interpreted.q)) < 1e-12
    assert jit.verification.ok, jit.verification


@pytest.mark.parametrize("method, order", [("euler", 1), ("bdf3", 3)])
def test_the_fixed_step_methods_converge_at_their_order_on_a_urdf_model(references, method, order):
    problem, reference = references["elastic_arm"]
    errors = [
        np.max(np.abs(problem.solve(formulation="projection", method=method, dt=dt, t_end=T_END).u - reference.u[::k]))
        for dt, k in ((2e-3, 2), (1e-3, 1))
    ]
    # Measured 2^0.99 (euler) and 2^3.0 (BDF3): the errors are the method's, not the model's.
    assert np.log2(errors[0] / errors[1]) == pytest.approx(order, abs=0.25)


def test_self_consistency_adaptive_radau_agrees_with_fixed_radau_and_passes_verification(references):
    problem, reference = references["acrobot"]
    r = problem.solve(formulation="projection", method="radau", adaptive=True, rtol=1e-8, atol=1e-10, t_end=T_END)
    assert r.stats.steps < len(reference.t) / 5  # steps up to 0.12 s where the motion allows
    # Local tolerance 1e-8: the solution itself is right (measured 2.4e-9 rad, 7.5e-9 N m against the reference
    # interpolated at the adaptive times).
    index = np.searchsorted(reference.t, r.t - 1e-9)
    exact = np.abs(reference.t[index] - r.t) < 1e-12
    assert np.max(np.abs(r.q[exact] - reference.q[index[exact]])) < 1e-7
    # The check's own differentiation error on steps of 0.12 s is estimated on the internal oscillation too
    # (+-2.83i): |q' - v| 2.4e-5 of its scale was over the 1.5e-5 estimated from y~ alone.
    assert r.verification.ok, r.verification
    assert r.verification.equation_defect > 1e-5  # the check's error on this grid is real, not a rounding floor


# -- the flat case: closed form ------------------------------------------------------------------------------------


def two_mass_closed_form(problem, t):
    """The flat parametrisation of the two-mass chain in the output y = body2.x = x1 + gap + 0.5: body2's
    equation m2 y'' = -c gap gives gap, then x1 = y - 0.5 - gap and tau_x1 = m1 x1'' + m2 y''."""
    s = problem.trajectory.derivatives(t, 4)[:, :, 0]
    gap = -M2 / STIFFNESS * s[2]
    x1 = s[0] - OFFSET - gap
    return np.column_stack([x1, gap]), (M1 + M2) * s[2] + M1 * M2 / STIFFNESS * s[4]


@pytest.mark.parametrize(
    "formulation, method, bound",
    [
        # Pointwise from the derivative array: the closed form to rounding (measured 2.7e-15 N of 8 N).
        ("flat", None, 1e-12),
        ("reduced", None, 1e-12),
        ("auto", None, 1e-12),  # chooses flat
        # Time stepping on DAE (15) of index 3 (DAE 11 has index 5): the positions are fixed algebraically by
        # y~ and y~'' (exact), the input carries the method's error: measured 3.1e-8 (BDF4), 2.2e-2 (Euler).
        ("projection", "bdf4", 2e-7),
        ("projection", "euler", 5e-2),
    ],
)
def test_the_flat_two_mass_chain_matches_its_closed_form(two_mass, formulation, method, bound):
    analysis = two_mass.analysis()
    assert analysis.flat and analysis.index == 5
    r = two_mass.solve(formulation=formulation, method=method, t_end=T_END)
    q, force = two_mass_closed_form(two_mass, r.t)
    assert r.provenance["formulation"] == ("flat" if formulation == "auto" else formulation)
    assert np.max(np.abs(r.q - q)) < 1e-12
    assert np.max(np.abs(r.u[:, 0] - force)) <= bound
    assert r.verification.ok, r.verification


# -- the plant driven by the computed inputs -----------------------------------------------------------------------


@pytest.mark.parametrize("robot", ["elastic_arm", "acrobot", "cartpole"])
def test_the_plant_driven_by_the_computed_inputs_follows_the_outputs(robot, elastic_arm, acrobot, cartpole):
    problem = {"elastic_arm": elastic_arm, "acrobot": acrobot, "cartpole": cartpole}[robot]
    r = problem.solve(formulation="projection", method="bdf4", t_end=T_END)
    sim = simulate(problem, r)  # DOP853 at rtol 1e-10 on M v' = g - k + B u(t), u a cubic spline through r.u
    # BDF4's error (~1e-10 rad) plus the spline's O(dt^4 u'''') between the 1 ms points: measured 2e-10 to 1e-9.
    assert np.max(np.abs(sim.position_residual)) < 1e-7
    assert np.max(np.abs(sim.q - r.q)) < 1e-7


# -- non-minimum phase: stable inversion of the pendubot ------------------------------------------------------------


def test_the_causal_inverse_of_the_pendubot_end_point_fails(pendubot):
    assert pendubot.analysis().internal_dynamics == "unstable"
    # The internal motion grows like exp(5.4 t) until Y = H M^-1 B becomes singular.
    with pytest.raises(ControlSingularityError, match="becomes singular at t = 0.5"):
        pendubot.solve(formulation="projection", method="euler", t_end=T_END)


@pytest.fixture(scope="module")
def pendubot_inverse(pendubot):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "auto chose stable-inversion": asserted below
        return pendubot.solve(dt=1e-3)


def test_the_stable_inverse_of_the_pendubot_is_bounded_and_rests_at_both_ends(pendubot_inverse):
    r, info = pendubot_inverse, pendubot_inverse.provenance
    assert info["formulation"] == "stable-inversion"  # formulation="auto": unstable internal dynamics
    # Zero dynamics at the start, +-5.425 1/s (derived by hand in tests/test_urdf.py): ln(1e8) / 5.425 = 3.396 s
    # of pre-actuation, on the 1 ms grid.
    assert sorted(z.real for z in info["eigenvalues_start"]) == pytest.approx([-5.425, 5.425], abs=1e-3)
    assert info["pre_actuation"] == pytest.approx(np.log(1e8) / 5.425, abs=1e-3)
    assert r.t[0] == pytest.approx(-info["pre_actuation"]) and r.t[-1] > 2.0
    assert np.max(np.abs(r.u[r.t < -0.5])) > 1e-3  # it moves before the maneuver starts
    assert np.max(np.abs(r.position_residual)) <= 1e-6
    # The end point at 0.3 rad at rest: the passive link hangs straight down (elbow = -shoulder), and the tip
    # then sees its angle halved, atan2(sin s, 1 + cos s) = s / 2: shoulder 0.6 rad, elbow -0.6 rad.  Free modes
    # 1e-8 of their size at the ends (tolerance): 1e-7 leaves rounding a factor 10.
    assert np.max(np.abs(r.q[0])) < 1e-7 and np.max(np.abs(r.v[0])) < 1e-7
    assert np.max(np.abs(r.q[-1] - [0.6, -0.6])) < 1e-7 and np.max(np.abs(r.v[-1])) < 1e-7
    assert np.max(np.abs(r.u)) < 10.0  # bounded: measured 8.3 N m
    assert r.verification.ok, r.verification


def test_the_stable_inverse_drives_the_pendubot_along_the_maneuver(pendubot, pendubot_inverse):
    # Open loop over the maneuver from the inverse's state at its start.  The hanging pendubot itself is not
    # unstable (its linearisation is undamped swings), so what is left is the trapezoidal rule's O(dt^2) error:
    # measured 2.4e-7 rad at 2 ms and 6.0e-8 at 1 ms.
    errors = {}
    for dt in (2e-3, 1e-3):
        r = pendubot_inverse if dt == 1e-3 else pendubot.solve(formulation="stable-inversion", dt=dt, verify=False)
        i0, i1 = np.searchsorted(r.t, [-1e-9, 2.0 - 1e-9])
        sim = simulate(
            pendubot, r, t_span=(r.t[i0], r.t[i1]), initial_state=(r.q[i0], r.v[i0]), t_eval=r.t[i0 : i1 + 1]
        )
        errors[dt] = np.max(np.abs(sim.position_residual))
    assert errors[1e-3] < 3e-7
    assert errors[2e-3] / errors[1e-3] > 3.0  # second order: the inverse's error, not growth


# -- C export ------------------------------------------------------------------------------------------------------


@compiler
@pytest.mark.parametrize(
    "robot, formulation", [("acrobot", "projection"), ("cartpole", "projection"), ("elastic_arm", "coordinates")]
)
def test_the_exported_c_step_reproduces_the_python_solution(
    robot, formulation, elastic_arm, acrobot, cartpole, tmp_path
):
    problem = {"elastic_arm": elastic_arm, "acrobot": acrobot, "cartpole": cartpole}[robot]
    export_c(problem, tmp_path, formulation=formulation, t_end=T_END)
    subprocess.run(["make", "-s", "-C", str(tmp_path)], check=True, capture_output=True)
    out = subprocess.run([str(tmp_path / "harness")], check=True, capture_output=True, text=True).stdout
    header = out.splitlines()[0].split(",")
    table = np.loadtxt(io.StringIO(out), delimiter=",", skiprows=1)
    reference = problem.solve(formulation=formulation, method="euler", t_end=T_END, compiled=False)
    assert header == reference.columns[: len(header)]
    f = problem.n_coordinates
    assert table.shape == (len(reference.t), 1 + 2 * f + problem.n_inputs)
    # The same scheme solved in C (the cart-pole's trajectory of smoothness "auto" is the one the solve chose):
    # positions to rounding, inputs to the index-3 rounding noise of the Newton solves (measured <= 8e-13).
    assert np.max(np.abs(table[:, 1 : 1 + f] - reference.q)) < 1e-10
    assert np.max(np.abs(table[:, 1 + f : 1 + 2 * f] - reference.v)) < 1e-8
    assert np.max(np.abs(table[:, 1 + 2 * f :] - reference.u)) < 1e-6 * np.max(np.abs(reference.u))


# -- sweeps --------------------------------------------------------------------------------------------------------


def test_a_sweep_over_the_spring_and_damper_constants_gives_the_single_solves(elastic_arm):
    # c_j3 and d_j3 are parameters of the URDF model: each point is the problem with those values.
    grid = {"c_j3": [5.0, 10.0, 40.0], "d_j3": [0.2, 1.0]}
    table = servocon.sweep(elastic_arm, grid=grid, metrics=["peak"], executor="serial", progress=False)
    assert table["ok"].all(), table["error"].tolist()
    for row in table.itertuples():
        single = elastic_arm.with_parameters(c_j3=row.c_j3, d_j3=row.d_j3).solve(verify=False)
        # The same plan and data: equal up to the rounding of the batched route (measured 0).
        assert row.peak_tau_j1 == pytest.approx(np.max(np.abs(single.u[:, 0])), rel=1e-8)
    # A stiffer spring holds the elastic link closer to the arm: the peaks differ from point to point.
    assert table["peak_tau_j2"].nunique() == len(table)


def test_a_sweep_over_the_maneuver_of_a_urdf_problem_gives_the_single_solves(elastic_arm):
    grid = {"tau": [1.5, 2.0, 3.0], "end_y_j1": [0.3, 0.5]}
    table = servocon.sweep(elastic_arm, grid=grid, workers=2, progress=False)  # forked: the problem object
    assert table["ok"].all(), table["error"].tolist()
    assert (table["realization"] == "orthogonal").all() and (table["internal_dynamics"] == "stable").all()
    t_end = 3.0 * 1.5  # every point runs to the longest maneuver's default end (docs/sweeps.md)
    for row in table.itertuples():
        maneuver = RestToRest([0.0, 0.0], [row.end_y_j1, -0.3], row.tau, smoothness=5)
        single = elastic_arm.with_trajectory(maneuver).solve(t_end=t_end, verify=False)
        peaks = np.max(np.abs(single.u), axis=0)
        # The same plan on the same data, batched or not: the same numbers up to the Newton tolerance.
        assert [row.peak_tau_j1, row.peak_tau_j2] == pytest.approx(peaks, rel=1e-8)
        assert row.final_error < 1e-9
    # Plausible: a faster or larger maneuver needs more torque at the driven shoulder.
    peak = table.set_index(["tau", "end_y_j1"])["peak_tau_j1"]
    assert peak[1.5, 0.5] > peak[2.0, 0.5] > peak[3.0, 0.5] and peak[2.0, 0.5] > peak[2.0, 0.3]


def test_a_sweep_takes_a_function_returning_the_urdf_problem_and_its_unnamed_output(acrobot):
    table = servocon.sweep(
        acrobot_problem, grid={"end_y1": [0.25, 0.5]}, metrics=["Y_start", "peak"], executor="serial", progress=False
    )
    assert table["ok"].all(), table["error"].tolist()
    # Y = H M^-1 B at rest hanging down, by hand: link inertias 1/12 about the centres at 1/2, so M11 = 8/3,
    # M12 = 5/6, M22 = 1/3 (det 7/36); H = [1, 1], B = [0, 1]: Y = (M11 - M12) / det = 66/7.
    assert table["Y_start"].tolist() == pytest.approx([66 / 7, 66 / 7], rel=1e-12)
    single = acrobot.solve(verify=False)  # end_y1 = 0.5 is the problem's own maneuver, to its default end
    assert table.loc[1, "peak_tau_elbow"] == pytest.approx(np.max(np.abs(single.u)), rel=1e-8)
    assert table.loc[0, "peak_tau_elbow"] < table.loc[1, "peak_tau_elbow"]


# -- tracking ------------------------------------------------------------------------------------------------------


# The sampled DAE loop (4-5 s here; tested on the built-in models in tests/test_tracking.py) only with -m slow.
@pytest.mark.parametrize("controller", ["computed-input", pytest.param("dae", marks=pytest.mark.slow)])
def test_feedback_removes_the_error_of_a_plant_offset_that_feedforward_keeps(elastic_arm, controller):
    plant = Plant(offset={"j1": 0.02, "j3": 0.05})
    ff = servocon.track(elastic_arm, controller="feedforward", plant=plant).metrics
    closed = servocon.track(elastic_arm, controller=controller, plant=plant).metrics
    # Feedforward keeps the 0.02 rad offset of j1 (measured 0.023 at the end of the maneuver) and the swing of
    # the elastic link disturbs j2 (0.0095 rad); the loop removes both (measured <= 9e-5).
    assert ff["end_error_y_j1"] > 0.01 and ff["end_error_y_j2"] > 0.005
    for output in ("y_j1", "y_j2"):
        assert closed[f"end_error_{output}"] * 10 <= ff[f"end_error_{output}"], (output, closed)


@pytest.mark.parametrize(
    "controller, bound",
    [
        # The feedforward (BDF4 on DAE 15 of index 1) as input, a cubic spline between the 1 ms points, DOP853 at
        # rtol 1e-9: measured 4.5e-11 rad.
        ("feedforward", 1e-8),
        # Law (12) inside the right-hand side: exact up to the integration tolerance (measured 1.9e-11).
        ("computed-input", 1e-8),
        # (The sampled "dae" loop: with a plant offset above.)
    ],
)
def test_every_controller_tracks_the_perfect_urdf_model_to_the_integration_accuracy(elastic_arm, controller, bound):
    result = servocon.track(elastic_arm, controller=controller, t_end=T_END)
    for name in result.output_names:
        assert result.metrics[f"max_error_{name}"] <= bound, result.metrics


def test_state_feedback_keeps_the_stable_inverse_of_the_pendubot_under_a_perturbation(pendubot, pendubot_inverse):
    plant = Plant(offset={"elbow": 0.01})
    runs = {
        name: servocon.track(pendubot, controller=name, plant=plant, feedforward=pendubot_inverse).metrics
        for name in ("feedforward", "state-feedback")
    }
    # Open loop the 0.01 rad swing of the passive link stays (the hanging plant is undamped): measured 6.5e-4 rad
    # at the end of the maneuver.  The LQR state feedback around the inverse removes it over the 5.4 s from the
    # start of the pre-actuation (measured 4.8e-8 rad).
    assert runs["feedforward"]["end_error_y1"] > 1e-4
    assert runs["state-feedback"]["end_error_y1"] < 1e-6
    assert runs["state-feedback"]["peak_tau_shoulder"] < 10.0  # bounded: the inverse peaks at 8.3 N m


def test_flat_feedback_on_the_flat_urdf_chain_removes_an_offset_that_feedforward_keeps(two_mass):
    plant = Plant(offset={"x1": 0.01})
    ff = servocon.track(two_mass, controller="feedforward", plant=plant).metrics
    closed = servocon.track(two_mass, controller="flat-feedback", plant=plant).metrics
    # Undamped, the 1 cm offset of body1 keeps body2 swinging by 1 cm (measured 0.0100 at the end); the loop with
    # poles at the default bandwidth leaves 1.5e-5 m at the end of the maneuver, 1.3e-7 m at the end of the run.
    assert ff["end_error_body2_x"] > 5e-3 and ff["final_error_body2_x"] > 5e-3
    assert closed["end_error_body2_x"] < 1e-4 and closed["final_error_body2_x"] < 1e-5


# -- the spatial test robot: the messy rationals of rpy origins and an unaligned axis -----------------------------


# rpy origins, an unaligned axis and a prismatic joint through solve, verification and the exported C.
@compiler
def test_the_spatial_test_robot_solves_verifies_and_exports(tmp_path):
    from test_urdf import SPATIAL  # the robot of the Pinocchio cross-check (skips without Pinocchio)

    path = tmp_path / "spatial.urdf"
    path.write_text(SPATIAL)
    at_rest = from_urdf(
        path, actuated=["j1", "j3"], springs={"j2": (50.0, 0.0)}, dampers={"j2": 1.0}, outputs=["tool0.x", "tool0.z"]
    )
    assert at_rest.analysis().internal_dynamics == "stable"  # the damped prismatic joint (measured -0.65 +- 8.1j)
    start = at_rest.trajectory.start  # the tool at the nominal configuration
    problem = at_rest.with_trajectory(RestToRest(start, start + [0.05, 0.02], 2.0, smoothness=5))
    reference = _references(problem)
    r = problem.solve(formulation="projection", method="bdf3", t_end=T_END)
    # As for the planar robots above (BDF3 against Radau IIA at 1 ms): measured 1.4e-10 in the peak torque.
    assert np.max(np.abs(r.u - reference.u)) <= 1e-7 * np.max(np.abs(reference.u))
    assert r.verification.ok and reference.verification.ok, (r.verification, reference.verification)
    export_c(problem, tmp_path / "c", t_end=T_END)
    subprocess.run(["make", "-s", "-C", str(tmp_path / "c")], check=True, capture_output=True)
    out = subprocess.run([str(tmp_path / "c" / "harness")], check=True, capture_output=True, text=True).stdout
    table = np.loadtxt(io.StringIO(out), delimiter=",", skiprows=1)
    euler = problem.solve(formulation="projection", method="euler", t_end=T_END, compiled=False)
    f = problem.n_coordinates
    # Measured 2.0e-15 m / rad and 3.4e-13 N m.
    assert np.max(np.abs(table[:, 1 : 1 + f] - euler.q)) < 1e-10
    assert np.max(np.abs(table[:, 1 + 2 * f :] - euler.u)) < 1e-6 * np.max(np.abs(euler.u))
