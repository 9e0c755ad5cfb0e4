"""Waypoints paths where plans take trajectories: ``plan.run_many``, ``servocon.sweep`` over a waypoint's
coordinate and time, and stable inversion of a non-minimum-phase arm along a path with a stop.  References: the
pointwise flat solve (no discretisation), single solves of paths built by hand, and an open-loop simulation of
the plant driven by the computed inputs."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import servocon
from servocon.routes.plans import compilations
from servocon.verification.simulate import simulate

DT = 0.01
CRANE_FILE = Path(__file__).resolve().parents[1] / "examples" / "models" / "crane2d.yaml"
# Backward Euler's peak force against the exact one at dt = 10 ms: the scheme's O(dt) error, measured 1.0 to
# 1.9 % on these paths (the peaks themselves differ by 2 to 4 %; their order is checked separately).
RUN_MANY_RTOL = 0.03
TIMES = [0.0, 1.5, 3.0]


def crane_force_newton(path, t, p):
    """The trolley force F along a load path from Newton's laws (the load hangs from the trolley at xT; see
    tests/test_trajectories.py::crane_inputs_newton), from the path's own derivatives up to the fourth."""
    d = path.derivatives(t, 4)  # (order, time, output)
    x, z = d[:, :, 0], d[:, :, 1]
    g, mT, mL = p["g"], p["mT"], p["mL"]
    # xT = x + x'' z / (g - z''): differentiate u / c twice with u = x'' z and c = g - z''.
    u = x[2] * z[0]
    u1 = x[3] * z[0] + x[2] * z[1]
    u2 = x[4] * z[0] + 2 * x[3] * z[1] + x[2] * z[2]
    c, c1, c2 = g - z[2], -z[3], -z[4]
    xT2 = x[2] + u2 / c - 2 * u1 * c1 / c**2 - u * c2 / c**2 + 2 * u * c1**2 / c**3
    return mT * xT2 + mL * x[2]


class SympyJet:
    """A load path's derivatives by sympy, as ``crane_force_newton`` reads them (not servocon's)."""

    def __init__(self, outputs, t):
        self.functions = [[sp_lambdify(t, output, k) for output in outputs] for k in range(5)]

    def derivatives(self, times, order):
        return np.array(
            [[np.broadcast_to(f(times), times.shape) for f in row] for row in self.functions[: order + 1]]
        ).transpose(0, 2, 1)


def sp_lambdify(t, expression, k):
    import sympy as sp

    return sp.lambdify(t, sp.diff(expression, t, k), "numpy")


def crane_path(via_z: float = 3.0, via_t: float = 1.5, end_t: float = 3.0) -> servocon.Waypoints:
    return servocon.Waypoints([0.0, via_t, end_t], [[0.0, 4.0], [2.0, via_z], [5.0, 1.5]])


@pytest.fixture(scope="module")
def crane():
    return servocon.load("crane2d").with_trajectory(crane_path())


def test_run_many_on_waypoint_paths_compiles_nothing_and_matches_newtons_laws(crane):
    plan = crane.prepare(dt=DT, compiled="jit")
    plan.run(verify=False)
    paths = [crane_path(via_z=z) for z in (2.8, 3.0, 3.2)]
    before = compilations()
    summaries = plan.run_many(trajectories=paths, verify=False)
    assert compilations() == before  # the same number of points: new data for the same block
    assert all(s.ok for s in summaries), [s.error for s in summaries]
    peaks = [s.peak_inputs["F"] for s in summaries]
    # A higher via point (smaller z) needs more force, in the batch as by Newton's laws (546, 527, 514 N).
    assert np.all(np.diff(peaks) < 0)
    t = np.linspace(0.0, 3.0, 3001)
    exact = [np.max(np.abs(crane_force_newton(path, t, crane.parameters))) for path in paths]
    assert np.all(np.diff(exact) < 0)
    for summary, reference in zip(summaries, exact, strict=True):
        # Newton's laws on the path's exact derivatives; backward Euler's inputs carry its O(dt) error.
        assert summary.peak_inputs["F"] == pytest.approx(reference, rel=RUN_MANY_RTOL)
        assert summary.final_error <= 1e-6  # at rest at the last point


def test_the_flat_parametrisation_of_a_waypoint_path_at_a_coarse_step_matches_newtons_laws(crane):
    """At dt = 10 ms the predictor of each point is far off in the array's high derivatives, and simplified
    Newton contracts linearly (0.08 per iteration at t = 0.22 s): it used to run out of its ten iterations at a
    residual of 1e-7.  Where simplified Newton fails, full Newton from the predictor now solves the point."""
    r = crane.solve(formulation="flat", dt=DT, verify=False)
    exact = crane_force_newton(crane.trajectory, r.t, crane.parameters)
    # No discretisation error: the pointwise Newton solves eq. (21) to its 1e-11 increment test; measured 2.4e-14.
    assert np.max(np.abs(r.u[:, 0] - exact)) <= 1e-9 * np.max(np.abs(exact))


def test_bdf2_on_a_waypoint_path_follows_the_smoothness_it_chose_to_second_order(crane):
    """BDF2's peak force looked 17-24 % too high at dt = 10 ms against backward Euler's 1-2 %: it was compared
    with the wrong path.  With smoothness "auto" each solve fits the spline its method needs (BDF2 on the crane:
    C^5, degree 11; backward Euler: C^4, degree 9), a different motion through the same points; the result
    names it in ``provenance["smoothness"]``, and against that path BDF2 has its order."""
    errors = []
    for dt in (DT, DT / 2):
        r = crane.solve(method="bdf2", dt=dt, t_end=3.0, verify=False)
        chosen = r.provenance["smoothness"]["value"]
        assert chosen == 5 and r.provenance["smoothness"]["chosen"] == "auto"  # index 5 + order 2 - 2
        exact = crane_force_newton(crane.trajectory.with_smoothness(chosen), r.t, crane.parameters)
        errors.append(np.max(np.abs(r.u[:, 0] - exact)) / np.max(np.abs(exact)))
    # Second order: measured 1.85e-3 and 4.6e-4 (ratio 4.0); 3e-3 at 10 ms and a ratio above 3.
    assert errors[0] < 3e-3 and errors[0] / errors[1] > 3.0, errors
    # The path of the object itself (C^4, what backward Euler follows) needs 18 % less peak force: the gap was
    # the two paths, not the method.
    k4 = crane_force_newton(crane.trajectory.with_smoothness(4), r.t, crane.parameters)
    assert np.max(np.abs(exact)) / np.max(np.abs(k4)) == pytest.approx(1.185, abs=0.01)


def test_self_consistency_a_sweep_over_a_waypoint_coordinate_and_time_gives_the_single_solves(crane):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", servocon.ServoconWarning)
        # Two rows, each with a coordinate and a time other than the prepared path's (z = 3, t = 1.5).
        table = servocon.sweep(crane, grid={"z@1": [2.8, 3.2], "t@1": [1.6]}, executor="serial", dt=DT)
    assert len(table) == 2 and np.all(table["t@1"] == 1.6)
    assert table["ok"].all(), table["error"].tolist()
    for _, row in table.iterrows():
        # A path built by hand from the row's values, solved alone: the sweep set the point it names.
        single = crane.with_trajectory(crane_path(via_z=row["z@1"], via_t=row["t@1"])).solve(dt=DT, verify=False)
        # The same route and steps; the batch's Newton stops within 1e-10 relative of the single run's.
        assert row["peak_F"] == pytest.approx(np.max(np.abs(single.u[:, 0])), rel=1e-8)


def test_a_sweep_of_the_last_waypoint_time_runs_every_point_to_its_end(crane):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", servocon.ServoconWarning)
        table = servocon.sweep(crane, grid={"t@2": [3.0, 4.0]}, executor="serial", dt=DT)
        bad = servocon.sweep(crane, grid={"t@1": [3.5]}, executor="serial", dt=DT)
    # Each run ends at rest at the last point, also the one whose path ends 1 s later than the prepared one.
    assert table["ok"].all() and np.all(table["final_error"] <= 1e-6)
    assert not bad["ok"].iloc[0] and "strictly increasing" in bad["error"].iloc[0]  # t@1 after t@2: that row


def test_waypoint_names_of_a_sweep_are_checked():
    rest = servocon.load("crane2d")
    with pytest.raises(servocon.OptionError, match="'x@1' is not a parameter of 'crane2d' nor a datum"):
        servocon.sweep(rest, grid={"x@1": [1.0]}, executor="serial")
    with pytest.raises(servocon.OptionError, match="x@0, x@1, x@2"):
        servocon.sweep(rest.with_trajectory(crane_path()), grid={"x@3": [1.0]}, executor="serial")


def test_stable_inversion_of_a_waypoint_path_with_a_stop_drives_the_plant():
    """The arm's end point (kappa = 0.5, unstable zero dynamics) through a stop at 90 deg: the stable inverse
    pre-actuates before each move, and open loop the plant follows the path to the inverse's discretisation error."""
    arm = servocon.load("arm", kappa=0.5)
    problem = arm.with_trajectory(servocon.Waypoints([0.0, 5.0, 10.0], [[0.0], [np.pi / 2], [np.pi]], stops=[1]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", servocon.ServoconWarning)
        r = problem.solve(formulation="stable-inversion", dt=8e-3, pre=3.0, post=3.0)
    assert r.verification.ok, r.verification
    assert r.t[0] < -2.9 and r.t[-1] > 12.9
    # beta stays clear of the 48.2 deg where Y = 0 (measured 26 deg); the ends rest to exp(-sqrt(6) 3 s) =
    # 6.4e-4 of the internal motion (measured 4.5e-5 rad), within 1e-4.
    assert np.degrees(np.max(np.abs(r.q[:, 1] - r.q[:, 0]))) < 40.0
    assert np.max(np.abs(r.q[0])) < 1e-4 and np.max(np.abs(r.q[-1] - np.pi)) < 1e-4
    assert np.max(np.abs(r.u[r.t < -0.5])) > 1e-3  # pre-actuation: the inverse is non-causal
    i0, i1 = np.searchsorted(r.t, [-1e-9, 10.0 - 1e-9])
    sim = simulate(problem, r, t_span=(r.t[i0], r.t[i1]), initial_state=(r.q[i0], r.v[i0]), t_eval=r.t[i0 : i1 + 1])
    # Undamped, the plant grows an error at most linearly, so what is left is the trapezoidal inverse's
    # second-order discretisation error: measured 7.7e-6 rad at 8 ms and 1.9e-6 at 4 ms (the ratio 4 of second
    # order); run at 8 ms (half the steps), held to twice the measured error, 1.6e-5, the margin the bound of
    # 4e-6 at 4 ms had.  A causal inverse would have left the path (the zero dynamics' +2.4 1/s over 10 s:
    # a factor 2.6e10).
    assert np.max(np.abs(sim.position_residual)) < 1.6e-5


# -- servocon sweep on a path ---------------------------------------------------------------------------------
def _invoke(arguments):
    return _invoke_on("crane2d", arguments)


def _invoke_on(model: str, arguments):
    from typer.testing import CliRunner

    from servocon.cli.app import app

    return CliRunner().invoke(app, ["sweep", model, *arguments, "--workers", "1", "--no-progress"])


def test_the_sweep_command_sweeps_a_waypoint_of_a_path_file(tmp_path, crane):
    import pandas as pd

    path = tmp_path / "path.csv"
    path.write_text("t,x,z\n0,0,4\n1.5,2,3\n3,5,1.5\n")
    out = tmp_path / "via.csv"
    arguments = ["--waypoints", str(path), "--grid", "z@1=2.8:3.2", "--count", "2", "--dt", "0.01"]
    result = _invoke([*arguments, "--out", str(out)])
    assert result.exit_code == 0, result.output
    table = pd.read_csv(out)
    assert table["ok"].all() and len(table) == 2 and np.all((table["z@1"] > 2.8) & (table["z@1"] < 3.2))
    # The command's points are the library's: the same drawn heights, the same paths, the same peaks.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", servocon.ServoconWarning)
        library = servocon.sweep(crane, samples={"z@1": (2.8, 3.2)}, count=2, executor="serial", dt=DT)
    assert table["z@1"].tolist() == pytest.approx(library["z@1"].tolist(), rel=1e-12)
    assert table["peak_F"].tolist() == pytest.approx(library["peak_F"].tolist(), rel=1e-12)


def test_the_sweep_command_solves_an_expression_path_as_single_solves_and_newtons_laws(tmp_path):
    """``servocon sweep --expression`` through to the solves: the expression's parameter mL is swept, so each row
    has its own path (1.5 s of it, still accelerating: the peaks are no rest-to-rest values).  The model file
    asks for the flat parametrisation (no discretisation error), so a row can be held to Newton's laws of the
    trolley and the load, with the path's derivatives taken by sympy."""
    import pandas as pd
    import sympy as sp

    model = tmp_path / "crane.yaml"
    text = CRANE_FILE.read_text(encoding="utf-8")
    assert "formulation: projection" in text, "the crane file's solve section moved"
    model.write_text(text.replace("formulation: projection", "formulation: flat"), encoding="utf-8")
    x, z = "5*sin(pi*t/6)**6", "4 - mL/50*sin(pi*t/6)**6"
    out = tmp_path / "masses.csv"
    arguments = ["--expression", f"x={x}", "--expression", f"z={z}", "--grid", "mL=80:120:2", "--t-end", "1.5"]
    result = _invoke_on(str(model), [*arguments, "--dt", str(DT), "--out", str(out)])
    assert result.exit_code == 0, result.output
    table = pd.read_csv(out)
    assert table["ok"].all() and table["mL"].tolist() == [80.0, 120.0], table
    for _, row in table.iterrows():
        mass = row["mL"]
        path = servocon.Expression({"x": x, "z": z.replace("mL", f"{mass:g}")}, t_end=1.5)
        single = servocon.load("crane2d", mL=mass).with_trajectory(path)
        r = single.solve(formulation="flat", dt=DT, t_end=1.5, verify=False)
        # Self-consistency: the row is the single solve of its path (the same pointwise Newton, which stops at
        # increments of 1e-11 relative; the sweep's path keeps mL a symbol, so the last bits may differ).
        assert row["peak_F"] == pytest.approx(np.max(np.abs(r.u[:, 0])), rel=1e-9)
        assert row["peak_Mw"] == pytest.approx(np.max(np.abs(r.u[:, 1])), rel=1e-9)
    # The heavier load against Newton's laws on the same grid, from derivatives of the path taken here by sympy.
    mass = table["mL"].iloc[-1]
    t = sp.Symbol("t")
    load = [5 * sp.sin(sp.pi * t / 6) ** 6, 4 - sp.Rational(int(mass), 50) * sp.sin(sp.pi * t / 6) ** 6]
    jet = SympyJet(load, t)
    exact = crane_force_newton(jet, r.t, {**servocon.load("crane2d").parameters, "mL": mass})
    # Pointwise solves of eq. (21) carry no discretisation error: rounding only (1e-11 increments).
    assert table["peak_F"].iloc[-1] == pytest.approx(np.max(np.abs(exact)), rel=1e-9)


def test_the_old_spelling_of_the_number_of_drawn_points_is_refused_with_the_new_one(tmp_path):
    result = _invoke(["--grid", "mL=90:110", "--samples", "10", "--out", str(tmp_path / "t.csv")])
    assert result.exit_code == 2
    assert "--count 10" in result.output and not (tmp_path / "t.csv").exists()
    both = _invoke(
        ["--waypoints", "a.csv", "--expression", "x=t", "--grid", "mL=1:2:2", "--out", str(tmp_path / "u.csv")]
    )
    assert both.exit_code == 2 and "exclude each other" in both.output


# -- the analysis of steep paths -------------------------------------------------------------------------------
STEEP_TIMES = [0.0, 1.0, 1.8, 3.0, 4.2, 5.0]
STEEP_POINTS = [[0.0, 4.0], [1.0, 3.0], [2.0, 2.8], [3.0, 3.5], [4.0, 2.0], [5.0, 2.5]]


def test_a_steep_path_resting_at_every_point_is_analysed_as_the_crane_is():
    """Resting at every waypoint makes each stretch a fast rest-to-rest move: at the test point (t = 2 s) the
    load accelerates at 3.1 and 2.2 m/s^2, and the static guess of the state is far from the consistent one.
    Every downward acceleration of the load stays below g, so the motion is possible and the verdict must be
    the crane's own (Sect. 4.2: flat, index 5), not 'cannot be realized'."""
    path = servocon.Waypoints(STEEP_TIMES, STEEP_POINTS, stops="all", smoothness=4)
    z_acceleration = path.derivatives(np.linspace(0.0, 5.0, 5001), 2)[2, :, 1]
    assert np.max(z_acceleration) < servocon.load("crane2d").parameters["g"]  # possible, if only just
    analysis = servocon.load("crane2d").with_trajectory(path).analysis()
    assert (analysis.realization, analysis.index, analysis.internal_dynamics) == ("mixed", 5, "none")


def test_a_path_that_accelerates_the_load_downward_faster_than_gravity_is_refused_with_the_reason():
    crane = servocon.load("crane2d")
    path = servocon.Waypoints([0.0, 1.0], [[0.0, 1.5], [3.0, 4.0]], smoothness=4)  # 2.5 m down in 1 s
    z_acceleration = path.derivatives(np.array([0.4]), 2)[2, 0, 1]  # at the analysis' test point, 0.4 of the move
    with pytest.raises(servocon.TrajectoryError, match=r"too fast at t = 0\.4 s.*up to (\d+) % of its speed") as info:
        crane.with_trajectory(path).analysis()
    # The same path run s times as fast accelerates the load by s^2 z''; the state is singular where that
    # reaches g (the trolley would be infinitely far to the side): s = sqrt(g / z''), 75 % here.  The
    # continuation halves its steps down to 1/1024, and the message rounds to a percent.
    reported = float(re.search(r"up to (\d+) %", str(info.value)).group(1))
    assert reported == pytest.approx(100 * np.sqrt(crane.parameters["g"] / z_acceleration), abs=1.0)
    assert "rope's tension falls to zero" in str(info.value)


def test_an_expression_path_travels_to_the_sweeps_workers():
    import pickle

    from servocon.cli.common import ManeuverOptions
    from servocon.cli.maneuver import path_source
    from servocon.sweeps.worker import problem_of

    options = ManeuverOptions(expression=["x=5*sin(pi*t/6)**6", "z=4-mL/50*sin(pi*t/6)**6"])
    source = path_source(("crane2d", {"parameters": {"mL": 90.0}}), options, t_end=3.0)
    # Local processes fork, Dask pickles: the source must survive pickling and build the same path.
    problem = problem_of(pickle.loads(pickle.dumps(source)))
    assert isinstance(problem.trajectory, servocon.Expression) and problem.default_t_end == 3.0
    t = np.array([0.0, 1.5, 3.0])
    expected = np.column_stack([5 * np.sin(np.pi * t / 6) ** 6, 4 - 90 / 50 * np.sin(np.pi * t / 6) ** 6])
    assert np.max(np.abs(problem.trajectory(t) - expected)) <= 1e-12  # mL = 90 from the source's parameters
    assert path_source("crane2d", ManeuverOptions(), None) == "crane2d"  # no path: the source itself


# -- the flat route on a steep path ------------------------------------------------------------------------------
def _steep_crane(smoothness):
    """The three-point path resting at every point: the rope swings to 74 deg (the projection route's peak F is
    3182 N).  Along it the flat route's equation system, chosen once at t = 0, became near singular (condition
    number 1e11..1e18) and Newton ran away (residual inf at t = 1.777 s)."""
    path = servocon.Waypoints(TIMES, [[0.0, 4.0], [2.0, 3.0], [5.0, 1.5]], stops="all", smoothness=smoothness)
    return servocon.load("crane2d").with_trajectory(path)


def test_the_flat_route_on_a_steep_path_resting_at_every_point_matches_newtons_laws():
    crane = _steep_crane(4)
    r = crane.solve(formulation="flat", dt=0.001, verify=False)
    exact = crane_force_newton(crane.trajectory, r.t, crane.parameters)
    # The route keeps the condition number of its square system below NOISE_FLOOR / eps (it chooses the system
    # anew where it passes that), so rounding stays below 1e-6 relative; measured 4.9e-9 (it was a ConvergenceError).
    assert np.max(np.abs(r.u[:, 0] - exact)) <= 1e-6 * np.max(np.abs(exact))
    assert np.max(np.abs(exact)) == pytest.approx(3182.95, rel=1e-5)  # the motion is the steep one


def test_the_flat_route_refuses_a_steep_path_whose_equation_system_stays_near_singular():
    """At smoothness 6 the same path brings the load's downward acceleration to 8.8 m/s^2, close to g: Newton's
    laws ask F = 1.17e5 N near t = 2.47 s.  The flat solve's equation system reaches condition number 8.5e11 there
    even when chosen anew (its rounding alone could reach 1e-4 relative), so the route refuses at that time and
    says why, instead of returning inputs only the verification flagged."""
    crane = _steep_crane(6)
    with pytest.raises(servocon.ConvergenceError, match=r"near singular at t = ([\d.]+) s: condition number") as info:
        crane.solve(formulation="flat", dt=0.001, verify=False)
    t = float(re.search(r"at t = ([\d.]+) s", str(info.value)).group(1))
    assert 0.0 < t < TIMES[-1]  # a time inside the path
    assert "formulation='projection'" in str(info.value)
