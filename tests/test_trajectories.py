"""Waypoints, Expression and Samples: against references derived here (Newton's laws, eq. (32)), the spline's
own properties, and through the routes, verification, plans and tracking."""

from __future__ import annotations

import io
import shutil
import subprocess
import warnings

import numpy as np
import pytest
import sympy as sp

import servocon
from servocon.exceptions import ServoconWarning, TrajectoryError
from servocon.routes.plans import compilations

T = sp.Symbol("t", real=True)
OMEGA = sp.pi / 8
# The crane's load path: at rest only at t = 0 (sin^6 has its first five derivatives zero there, not at t = 4).
X_PATH = 2 * sp.sin(OMEGA * T) ** 6
Z_PATH = 4 - sp.Rational(3, 2) * sp.sin(OMEGA * T) ** 6
T_END = 4.0
DT = 0.01


def crane_inputs_newton(x, z, p):
    """F and Mw of the crane from Newton's laws of the trolley, the load and the winch (not servocon's model).

    The load (mass mL) at (x, z), z downward from the rail, hangs on a rope of length l from the trolley at xT; the
    rope pulls it towards the trolley with tension T: mL x'' = -T (x - xT) / l, mL z'' = mL g - T z / l.  The
    trolley: mT xT'' = F + T (x - xT) / l.  The winch (inertia JW, radius rW, turned by l / rW, Mw hoisting):
    JW l'' / rW = T rW - Mw.
    """
    g, mL, mT, JW, rW = (p[k] for k in ("g", "mL", "mT", "JW", "rW"))
    xdd, zdd = sp.diff(x, T, 2), sp.diff(z, T, 2)
    xT = x + xdd * z / (g - zdd)  # the x-equation divided by the z-equation
    length = sp.sqrt((x - xT) ** 2 + z**2)
    tension = mL * (g - zdd) * length / z
    F = mT * sp.diff(xT, T, 2) + mL * xdd
    Mw = tension * rW - JW * sp.diff(length, T, 2) / rW
    return sp.lambdify(T, [F, Mw], "numpy")


def _relative(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


@pytest.fixture(scope="module")
def crane():
    return servocon.load("crane2d")


@pytest.fixture(scope="module")
def crane_expression(crane):
    return crane.with_trajectory(servocon.Expression({"x": X_PATH, "z": str(Z_PATH)}, t_end=T_END))


def test_expression_on_the_crane_matches_newtons_laws(crane_expression):
    result = crane_expression.solve(formulation="reduced", dt=DT, verify=False)
    exact = np.array(
        [
            np.broadcast_to(v, result.t.shape)
            for v in crane_inputs_newton(X_PATH, Z_PATH, crane_expression.parameters)(result.t)
        ]
    ).T
    # Pointwise flat solve from exact derivatives: rounding of the derivative array, far below 1e-9.
    assert _relative(result.u[:, 0], exact[:, 0]) <= 1e-9
    assert _relative(result.u[:, 1], exact[:, 1]) <= 1e-9
    assert result.t[-1] == pytest.approx(T_END)  # an expression's solve ends where it ends


def test_expression_on_the_two_mass_system_matches_eq_32():
    problem = servocon.load("two-mass")
    s = sp.Rational(1, 2) + sp.Rational(5, 2) * sp.sin(sp.pi * T / 12) ** 6
    result = problem.with_trajectory(servocon.Expression([s], t_end=6.0)).solve(
        formulation="reduced", dt=DT, verify=False
    )
    p = problem.parameters
    F = p["m1"] * p["m2"] / p["c"] * sp.diff(s, T, 4) + (p["m1"] + p["m2"]) * sp.diff(s, T, 2)  # eq. (32)
    x1 = p["m2"] / p["c"] * sp.diff(s, T, 2) + s - p["l0"]
    assert _relative(result.u[:, 0], sp.lambdify(T, F)(result.t)) <= 1e-9  # rounding, as above
    assert _relative(result.q[:, 0], sp.lambdify(T, x1)(result.t)) <= 1e-9


def test_expression_with_a_problem_parameter_is_bound_and_rebound_without_compiling(crane):
    path = servocon.Expression({"x": "2*sin(pi*t/8)**6", "z": "4 - 0.1*mL/100*sin(pi*t/8)**6"}, 4.0, parameters=["mL"])
    bound = crane.with_trajectory(path)
    assert bound.trajectory.data().tolist() == [100.0]
    heavier = bound.with_parameters(mL=200.0)
    assert heavier.trajectory.data().tolist() == [200.0]
    assert heavier.trajectory(np.array([4.0]))[0, 1] == pytest.approx(4 - 0.2 * np.sin(np.pi / 2) ** 6)


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (({"x": "2*sin(w*t)", "z": "4"}, 4.0), "'w'"),
        (({"x": "__import__('os')", "z": "4"}, 4.0), "__import__"),
        (({"x": "t", "z": "4"}, float("nan")), "finite"),
        (({"x": "t", "z": "4"}, -1.0), "after t0"),
    ],
)
def test_expression_refusals(arguments, message):
    with pytest.raises(TrajectoryError, match=message):
        servocon.Expression(*arguments)


def test_expression_binding_refuses_unknown_and_missing_outputs(crane):
    with pytest.raises(TrajectoryError, match="names an output 'y'"):
        crane.with_trajectory(servocon.Expression({"x": "t", "y": "4"}, 4.0))
    with pytest.raises(TrajectoryError, match="no motion for the outputs \\['z'\\]"):
        crane.with_trajectory(servocon.Expression({"x": "t"}, 4.0))


def test_moving_start_with_internal_dynamics_is_refused():
    damped = servocon.load("two-mass", parameters={"d": 1.0})
    moving = damped.with_trajectory(servocon.Expression(["0.5 + t**2/10"], t_end=2.0))
    with pytest.raises(TrajectoryError, match="initial_state"):
        moving.solve(dt=DT, verify=False)


# -- Waypoints ---------------------------------------------------------------------------------------------
TIMES = np.array([0.0, 1.0, 1.8, 3.0, 4.2, 5.0])
POINTS = np.array([[0.0, 4.0], [1.0, 3.0], [2.0, 2.8], [3.0, 3.5], [4.0, 2.0], [5.0, 2.5]])


@pytest.mark.parametrize("k", [2, 4])
def test_waypoints_pass_through_points_are_smooth_and_rest_at_stops(k):
    path = servocon.Waypoints(TIMES, POINTS, stops=[3], smoothness=k)
    assert np.max(np.abs(path(TIMES) - POINTS)) <= 1e-12  # the points are the local coefficients, exact
    d = path.derivatives(TIMES, 2 * k + 1)
    scale = np.max(np.abs(path.derivatives(np.linspace(0, 5, 501), 2 * k)), axis=1)  # per derivative order
    for i in path.stops:
        # Clamped derivatives: exact on the right of a stop, the linear solve's rounding on its left.
        left = path.derivatives(TIMES[i] - 1e-13, k)[1:, 0]
        assert np.max(np.abs(d[1 : k + 1, i])) == 0.0 or i == len(TIMES) - 1
        assert np.all(np.abs(left) <= 1e-9 * scale[1 : k + 1])
    eps = 1e-9
    for i in (1, 2, 4):  # via points: C^(2k) by the spline's own derivatives...
        jumps = path.derivatives(TIMES[i] + eps, 2 * k)[:, 0] - path.derivatives(TIMES[i] - eps, 2 * k)[:, 0]
        # a jump would be O(scale); continuity leaves the next derivative times eps (and rounding)
        assert np.all(np.abs(jumps) <= 1e-5 * scale)
    # ... and one-sided differences of the values: the k-th derivative from the left and right agree.
    h = 1e-3
    for i in (1, 2, 3, 4):
        for j in range(1, k + 1):
            right = np.diff(path(TIMES[i] + h * np.arange(j + 1)), n=j, axis=0)[0] / h**j
            left = np.diff(path(TIMES[i] - h * np.arange(j + 1)[::-1]), n=j, axis=0)[0] / h**j
            # each one-sided difference is first-order accurate: they differ by O(h) times y~^(j+1)
            assert np.all(np.abs(right - left) <= 4 * j * h * scale[j + 1] + 1e-6 * scale[j])


def test_waypoints_template_equals_numpy_and_two_points_are_rest_to_rest():
    path = servocon.Waypoints(TIMES, POINTS, stops="all", smoothness=4)
    t = np.linspace(-0.5, 5.5, 37)
    template = path.symbolic_template(3)
    stacked = np.hstack([np.array(template(ti, path.data())) for ti in t])
    assert np.max(np.abs(stacked.T.reshape(t.size, 4, 2).transpose(1, 0, 2) - path.derivatives(t, 3))) <= 1e-10
    move = servocon.Waypoints([0.0, 3.0], [[0.0, 4.0], [5.0, 1.5]], smoothness=4)
    reference = servocon.RestToRest([0.0, 4.0], [5.0, 1.5], duration=3.0, smoothness=4)
    t = np.linspace(0, 3, 31)
    assert np.max(np.abs(move.derivatives(t, 4) - reference.derivatives(t, 4))) <= 1e-9  # degree 9: rounding


@pytest.mark.parametrize(
    ("times", "points", "stops", "message"),
    [
        ([0, 2, 1], [[0, 4]] * 3, "ends", "strictly increasing"),
        ([0, np.inf], [[0, 4]] * 2, "ends", "finite"),
        ([0, 1], [[0, 4]] * 3, "ends", "one row per time"),
        ([0, 1], [[0, np.nan]] * 2, "ends", "finite"),
        ([0, 1, 2], [[0, 4]] * 3, [7], "not indices"),
        ([0, 1, 2], [[0, 4]] * 3, "some", "'ends', 'all'"),
    ],
)
def test_waypoints_refusals(times, points, stops, message):
    with pytest.raises(TrajectoryError, match=message):
        servocon.Waypoints(times, points, stops=stops)


PICK_AND_PLACE = servocon.Waypoints(
    [0.0, 1.5, 2.5, 4.0, 5.5, 6.5, 8.0],
    [[0.0, 4.0], [0.8, 2.5], [2.0, 2.5], [3.0, 3.5], [4.0, 2.5], [5.0, 2.5], [6.0, 3.5]],
    stops=[3],
)


def test_crane_pick_and_place_solves_verifies_and_ends_at_rest(crane):
    problem = crane.with_trajectory(PICK_AND_PLACE)
    result = problem.solve(method="bdf2", dt=DT, t_end=9.0)
    assert result.verification.ok, result.verification
    assert np.max(np.abs(result.v[-1])) <= 1e-6  # after the last stop the state is static (BDF2 settles exactly)
    static_F, static_Mw = 0.0, problem.parameters["mL"] * problem.parameters["g"] * problem.parameters["rW"]
    assert abs(result.u[-1, 0] - static_F) <= 1e-6 * static_Mw
    assert result.u[-1, 1] == pytest.approx(static_Mw, rel=1e-8)


def test_moved_via_points_compile_nothing(crane):
    plan = crane.with_trajectory(PICK_AND_PLACE).prepare(dt=DT, t_end=9.0, compiled="jit")
    plan.run(verify=False)
    moved = PICK_AND_PLACE.points.copy()
    moved[[1, 2, 4, 5], 1] -= 0.01  # the via points 1 cm lower
    before = compilations()
    result = plan.run(trajectory=servocon.Waypoints(PICK_AND_PLACE.times, moved, stops=[3]), verify=False)
    assert compilations() == before
    assert result.provenance["block"] == "reused"
    assert np.max(np.abs(result.y[-1] - moved[-1])) <= 1e-8


# -- Samples -----------------------------------------------------------------------------------------------
def _crane_samples(noise: float, seed: int = 0):
    t = np.arange(0.0, T_END + 1e-9, 0.01)  # 100 Hz
    path = sp.lambdify(T, [X_PATH, Z_PATH])
    y = np.column_stack([np.broadcast_to(v, t.shape) for v in path(t)])
    return t, y + np.random.default_rng(seed).normal(0.0, noise, y.shape) if noise else y


def _flat_inputs(crane, samples):
    problem = crane.with_trajectory(samples)
    result = problem.solve(formulation="reduced", dt=DT, verify=False)
    exact = np.array(crane_inputs_newton(X_PATH, Z_PATH, crane.parameters)(result.t)).T
    return result, exact


def test_noise_free_samples_give_the_exact_inputs(crane):
    t, y = _crane_samples(0.0)
    result, exact = _flat_inputs(crane, servocon.Samples(t, y))
    # An interpolating spline of degree 9 through 100 Hz samples: error ~h^6 in y~'''' (measured 1e-6 of the peak).
    assert _relative(result.u[:, 0], exact[:, 0]) <= 1e-3


def test_millimetre_noise_warns_with_the_amplification(crane):
    t, y = _crane_samples(1e-3)
    samples = servocon.Samples(t, y, noise=1e-3)
    # C_p leaves the noise in the residual: its RMS is sigma sqrt(1 - dof / N), dof ~ 11 of 401 samples.
    assert np.all(np.abs(samples.fit_residual / 1e-3 - 1) <= 0.1)
    with pytest.warns(ServoconWarning, match=r"amplified to [0-9.e+-]+ of the peak of y~\^\(4\)"):
        try:
            crane.with_trajectory(samples).solve(formulation="reduced", dt=DT, verify=False)
        except servocon.ServoconError:
            pass  # the inputs of such data may also fail to solve: the warning came first and said why


@pytest.mark.parametrize("seed", [1])
def test_micrometre_noise_gives_the_inputs_within_five_percent(crane, seed):
    """1 um noise at 100 Hz: the fit's noise in y~^(4) is about 1 % of its peak (noise_amplification, from the
    linear smoother), the smoothing's bias there at most 6 % near the ends, and F, whose peak is mostly the
    load's mL x'' with the mT-weighted y~^(4) term a fraction of it, about 0.5 %."""
    t, y = _crane_samples(1e-6, seed)
    samples = servocon.Samples(t, y, noise=1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ServoconWarning)  # 1 um is no reason to warn
        result, exact = _flat_inputs(crane, samples)
    assert np.all(samples.with_smoothness(4).noise_amplification(4) <= 0.02)
    assert _relative(result.u[:, 0], exact[:, 0]) <= 0.05  # the requirement, relative to the peak
    assert _relative(result.u[:, 1], exact[:, 1]) <= 0.05


def test_estimated_noise_is_the_true_noise():
    t, y = _crane_samples(1e-4, seed=3)
    samples = servocon.Samples(t, y, noise="estimate")
    # GCV's residual variance has a relative standard deviation of about 1 / sqrt(2 (N - dof)) ~ 4 % for
    # N = 401 samples: 15 % is more than three of them.
    assert np.all(np.abs(samples.noise / 1e-4 - 1) <= 0.15)
    with pytest.raises(TrajectoryError, match="'estimate'"):
        servocon.Samples(t, y, noise="guess")


def test_samples_from_csv_and_refusals(tmp_path):
    t, y = _crane_samples(0.0)
    path = tmp_path / "load.csv"
    path.write_text("t,z,x\n" + "\n".join(f"{a},{c},{b}" for a, b, c in zip(t, y[:, 0], y[:, 1], strict=True)))
    samples = servocon.Samples.from_csv(path, outputs=["x", "z"])
    assert np.max(np.abs(samples(t) - y)) <= 1e-12
    with pytest.raises(TrajectoryError, match="no column 't'"):
        (tmp_path / "bad.csv").write_text("time,x\n0,1\n1,2\n")
        servocon.Samples.from_csv(tmp_path / "bad.csv")
    with pytest.raises(TrajectoryError, match="lacks the output columns \\['w'\\]"):
        servocon.Samples.from_csv(path, outputs=["x", "w"])
    with pytest.raises(TrajectoryError, match="strictly increasing"):
        servocon.Samples(t[::-1], y)
    with pytest.raises(TrajectoryError, match="noise"):
        servocon.Samples(t, y, noise=-1.0)


# -- every route on a Waypoints path -------------------------------------------------------------------------
CRANE_PATH = servocon.Waypoints([0.0, 1.5, 3.0], [[0.0, 4.0], [2.0, 3.0], [5.0, 1.5]])
# The damped arm (orthogonal realization, stable internal dynamics): the routes the crane has not.
ARM_PATH = servocon.Waypoints([0.0, 2.5, 6.0], [[0.0], [1.2], [np.pi]])
# At rest at the last point to Newton's tolerance; ODE (13) holds only the acceleration level, so its position
# drifts like CVODES' rtol (1e-6) times the 6 s of motion.
ROUTES = [
    ("crane2d", {"formulation": "projection", "method": "euler"}, 1e-6),
    ("crane2d", {"formulation": "projection", "method": "bdf2", "compiled": "jit"}, 1e-6),
    ("crane2d", {"formulation": "projection", "method": "radau"}, 1e-6),
    ("crane2d", {"formulation": "coordinates", "method": "euler"}, 1e-6),
    ("arm", {"formulation": "ode", "method": "cvodes"}, 6e-6),
    ("arm", {"formulation": "ode", "method": "bdf3"}, 1e-6),
    ("arm", {"formulation": "index3", "method": "euler"}, 1e-6),
]


@pytest.mark.parametrize(
    ("model", "options", "at_rest"),
    ROUTES,
    ids=lambda o: "-".join(str(v) for v in o.values()) if isinstance(o, dict) else None,
)
def test_every_route_verifies_on_a_waypoints_path(crane, model, options, at_rest):
    if model == "crane2d":
        problem = crane.with_trajectory(CRANE_PATH)
    else:
        problem = servocon.load("arm", d=0.2).with_trajectory(ARM_PATH)
    result = problem.solve(dt=DT, **options)
    assert result.verification.ok, result.verification  # the equations of motion and a plant simulation
    end = problem.trajectory.points[-1]
    assert np.max(np.abs(result.y[-1] - end)) <= at_rest


def test_track_follows_a_waypoints_path(crane):
    problem = crane.with_trajectory(servocon.Waypoints([0.0, 1.5, 3.0], [[0.0, 4.0], [2.0, 3.0], [5.0, 1.5]]))
    tracked = servocon.track(problem, dt=DT)
    error = np.max(np.abs(tracked.y - problem.trajectory(tracked.t)))
    # The exact plant with backward-Euler feedforward at dt = 10 ms: the O(dt) error of the scheme, 1e-3 of the
    # 5 m move, is left for the feedback.
    assert error <= 1e-3 * 5.0


GENTLE = servocon.Waypoints([0.0, 2.0, 4.0], [[0.0, 4.0], [2.0, 3.0], [5.0, 1.5]])


@pytest.mark.parametrize(
    "options",
    [
        {"formulation": "flat", "dt": 1e-3},  # pointwise: the step only sets the grid
        {"formulation": "reduced", "dt": 1e-3},  # Newton on the derivative array, warm-started step to step
        {"formulation": "projection", "method": "radau", "adaptive": True, "dt": DT},
    ],
    ids=["flat", "reduced", "radau-adaptive"],
)
def test_pointwise_and_adaptive_routes_verify_on_a_waypoints_path(crane, options):
    result = crane.with_trajectory(GENTLE).solve(**options)
    assert result.verification.ok, result.verification
    assert np.max(np.abs(result.y[-1] - [5.0, 1.5])) <= 1e-6  # at rest at the last point (the route's tolerance)


def test_adaptive_fixed_step_methods_are_refused_before_any_work(crane):
    with pytest.raises(servocon.OptionError, match="adaptive=True needs method='radau'"):
        crane.with_trajectory(GENTLE).solve(method="bdf3", adaptive=True, dt=DT)


def test_kinks_are_the_ends_and_the_stops():
    assert servocon.RestToRest([0.0], [1.0], duration=2.0, t0=1.0).kinks == (1.0, 3.0)
    assert servocon.Waypoints(TIMES, POINTS, stops=[3]).kinks == (0.0, 3.0, 5.0)
    t, y = _crane_samples(0.0)
    assert servocon.Samples(t, y).kinks == (0.0, T_END)


def test_samples_template_costs_the_same_for_any_number_of_intervals():
    t, y = _crane_samples(0.0)
    long, short = servocon.Samples(t, y, smoothness=2), servocon.Samples(t[::40], y[::40], smoothness=2)
    assert len(long.breaks) - 1 > 300 and len(short.breaks) - 1 < 12
    template = long.symbolic_template(3)
    # The interval is a lookup and its coefficients an indexed read: the graph does not grow with the intervals.
    assert template.n_instructions() == short.symbolic_template(3).n_instructions()
    times = np.concatenate([np.linspace(-0.5, 4.5, 41), t[::37]])  # outside, inside and at the breaks
    stacked = np.array(template.map(times.size)(times[None, :], long.data()[:, None])).T
    # The same Horner sums on the same coefficients as scipy's PPoly: rounding of degree-5 polynomials.
    reference = long.derivatives(times, 3)
    scale = np.max(np.abs(reference), axis=1, keepdims=True)
    assert np.all(np.abs(stacked.reshape(times.size, 4, 2).transpose(1, 0, 2) - reference) <= 1e-10 * scale)


@pytest.mark.skipif(shutil.which("make") is None or shutil.which("cc") is None, reason="no C compiler")
@pytest.mark.parametrize("kind", ["waypoints", "samples"])
def test_exported_c_step_reproduces_the_solve_on_a_piecewise_path(crane, tmp_path, kind):
    from servocon.routes.c_export import export_c

    if kind == "waypoints":
        trajectory = GENTLE
    else:
        t, y = _crane_samples(0.0)
        trajectory = servocon.Samples(t, y)  # 400 intervals: the C looks its interval up
    problem = crane.with_trajectory(trajectory)
    export_c(problem, tmp_path, dt=DT)
    subprocess.run(["make", "-s", "-C", str(tmp_path)], check=True, capture_output=True)
    out = subprocess.run([str(tmp_path / "harness")], check=True, capture_output=True, text=True).stdout
    table = np.loadtxt(io.StringIO(out), delimiter=",", skiprows=1)
    reference = problem.solve(method="euler", dt=DT, compiled=False, verify=False)
    f = problem.n_coordinates
    assert table.shape[0] == reference.t.size
    # The same scheme (19) in C and in Python: positions to rounding, inputs to the Newton solves' rounding
    # amplified by the index-3 differences (eps dt^-2 |u|, ~1e-8 relative).
    assert np.max(np.abs(table[:, 1 : 1 + f] - reference.q)) < 1e-10
    assert np.max(np.abs(table[:, 1 + 2 * f :] - reference.u)) < 1e-6 * np.max(np.abs(reference.u))


@pytest.mark.parametrize("kind", ["expression", "waypoints"])
def test_the_mapped_template_compiles_without_warnings(tmp_path, monkeypatch, kind):
    """The template mapped over a block, as the compiled loop maps it: its generated C must compile cleanly.  An
    expression of t alone had an empty data input, and CasADi's map then passed the integer ``0+ i*0`` where
    ``casadi_copy`` takes a pointer (gcc's -Wint-conversion)."""
    import casadi as ca

    path = {
        "expression": servocon.Expression({"x": str(X_PATH), "z": str(Z_PATH)}, t_end=T_END),
        "waypoints": CRANE_PATH,
    }[kind]
    template = path.symbolic_template(4)
    times, data = ca.MX.sym("T", 1, 16), ca.MX.sym("trajectory", path.data().size)
    block = ca.Function("template_block", [times, data], [template.map(16)(times, ca.repmat(data, 1, 16))])
    monkeypatch.chdir(tmp_path)  # CasADi writes the generated C into the working directory
    source = tmp_path / block.generate("template_block.c")
    assert "casadi_copy(0," not in source.read_text()
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        pytest.skip("no C compiler")
    build = [compiler, "-c", "-Wall", "-Werror=int-conversion", str(source), "-o", str(tmp_path / "block.o")]
    run = subprocess.run(build, capture_output=True, text=True)
    assert run.returncode == 0 and "warning" not in run.stderr, run.stderr
    # The same values as the path's own derivatives (the unused datum changes nothing).
    grid = np.linspace(0.0, T_END, 16)
    values = np.array(block(grid[None, :], path.data()), dtype=float)
    assert np.max(np.abs(values.T.reshape(16, 5, 2).transpose(1, 0, 2) - path.derivatives(grid, 4))) <= 1e-12 * max(
        1.0, np.max(np.abs(path.derivatives(grid, 4)))
    )
