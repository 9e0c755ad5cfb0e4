"""Any prescribed motion from files and the command line: model files with a ``maneuver:`` section (waypoints,
an expression of time, samples from a CSV file) and ``servocon solve --waypoints/--samples/--expression`` load,
solve and write a table; every bad path is refused before any work, naming the line, row or option."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import servocon
from servocon.cli.app import app
from servocon.exceptions import ModelFileError, TrajectoryError
from servocon.models.files.path_table import read_path_table
from servocon.models.files.problem import load_model_file, read_model_file
from servocon.models.files.reader import MAX_FILE_BYTES

ROOT = Path(__file__).resolve().parents[1]
CRANE = ROOT / "examples" / "models" / "crane2d.yaml"
runner = CliRunner()

# The crane file's rest-to-rest maneuver, which the files below replace by a maneuver section.
_TRAJECTORY = re.compile(r"^trajectory:\n(?:  .*\n)+", re.M)
WAYPOINTS = """maneuver:
  waypoints:
    - {t: 0, x: 0, z: 4}
    - {t: 1.5, x: 2, z: 2.5}
    - {t: 3, x: 5, z: 1.5}
  stops: ends
"""
EXPRESSION = """maneuver:
  expression:
    x: 2*sin(pi*t/6)**6
    z: 4 - 2*sin(pi*t/6)**6
  t_end: 3
"""
SAMPLES = """maneuver:
  samples: path.csv
"""


def _crane_file(tmp_path: Path, maneuver: str, name: str = "model.yaml") -> Path:
    text = CRANE.read_text(encoding="utf-8")
    assert _TRAJECTORY.search(text), "the crane file's trajectory section moved"
    path = tmp_path / name
    path.write_text(_TRAJECTORY.sub(maneuver, text), encoding="utf-8")
    return path


def _line_of(path: Path, fragment: str) -> int:
    lines = path.read_text(encoding="utf-8").splitlines()
    return next(i for i, line in enumerate(lines, 1) if fragment in line)


def _table(path: Path, t, columns: dict) -> Path:
    pd.DataFrame({"t": t, **columns}).to_csv(path, index=False)
    return path


# -- model files: what is refused, with the line of the key ------------------------------------------------------
@pytest.mark.parametrize(
    ("maneuver", "marker", "pattern"),
    [
        (WAYPOINTS.replace("{t: 1.5,", "{t: 3.5,"), "{t: 3, x: 5", r"key 'maneuver\.waypoints\.2\.t': the times must "
         r"increase: waypoint 2 has t = 3 after t = 3\.5\."),
        (WAYPOINTS.replace("{t: 1.5, x: 2,", "{t: 1.5, y: 2,"), "y: 2", r"key 'maneuver\.waypoints\.1\.y': 'y' is not "
         r"an output; the outputs are x, z"),
        (WAYPOINTS.replace("{t: 1.5, x: 2, z: 2.5}", "{t: 1.5, x: 2}"), "{t: 1.5, x: 2}", r"key "
         r"'maneuver\.waypoints\.1': waypoint 1 gives no z"),
        (WAYPOINTS.replace("{t: 1.5, x: 2, z: 2.5}", "{x: 2, z: 2.5}"), "{x: 2, z: 2.5}", r"waypoint 1 gives no t"),
        (WAYPOINTS.replace("z: 2.5", "z: .nan"), "z: .nan", r"key 'maneuver\.waypoints\.1\.z': .*not a finite number"),
        (WAYPOINTS.replace("x: 2,", "x: .inf,"), "x: .inf", r"key 'maneuver\.waypoints\.1\.x': .*not a finite number"),
        (WAYPOINTS.replace("x: 2,", "x: 2*omega,"), "x: 2*omega", r"unknown name 'omega'"),
        (WAYPOINTS.replace("stops: ends", "stops: [0, 3]"), "stops:", r"key 'maneuver\.stops\.1': 3 is not a "
         r"waypoint; stops are ends, all or indices 0 \.\.\. 2"),
        (WAYPOINTS.replace("stops: ends", "stops: some"), "stops:", r"key 'maneuver\.stops'"),
        ("maneuver:\n  waypoints:\n    - {t: 0, x: 0, z: 4}\n", "waypoints:", r"1 waypoint; a path needs at least 2"),
        (WAYPOINTS + "  t_end: 3\n", "t_end: 3", r"key 'maneuver\.t_end': 't_end' does not apply to a maneuver by "
         r"waypoints; its keys are waypoints, stops, smoothness"),
        (WAYPOINTS + "  samples: path.csv\n", "maneuver:", r"give exactly one of waypoints, expression and samples "
         r"\(got waypoints and samples\)"),
        ("maneuver:\n  stops: all\n", "maneuver:", r"give exactly one of waypoints, expression and samples "
         r"\(got none\)"),
        (WAYPOINTS + "  speed: 2\n", "speed: 2", r"key 'maneuver\.speed': unknown key 'speed'"),
        (EXPRESSION.replace("    z: 4 - 2*sin(pi*t/6)**6\n", ""), "  expression:", r"key 'maneuver\.expression': no "
         r"expression for z; give one per output"),
        (EXPRESSION.replace("    z:", "    w:"), "w: 4", r"key 'maneuver\.expression\.w': 'w' is not an output"),
        (EXPRESSION.replace("pi*t/6)**6\n    z", "pi*tt/6)**6\n    z"), "pi*tt", r"key 'maneuver\.expression\.x': "
         r"the expression: unknown name 'tt'"),
        (EXPRESSION.replace("pi*t/6)**6\n    z", "pi*t/6)**6 + xT\n    z"), "+ xT", r"unknown name 'xT'"),
        (EXPRESSION.replace("  t_end: 3\n", ""), "  expression:", r"a maneuver by expression needs t_end"),
        (EXPRESSION.replace("t_end: 3", "t_end: -1"), "t_end: -1", r"key 'maneuver\.t_end': t_end = -1 s must be after "
         r"t0 = 0 s"),
        (EXPRESSION + "  stops: all\n", "stops: all", r"'stops' does not apply to a maneuver by expression"),
    ],
    ids=["times-not-increasing", "unknown-output", "missing-output", "missing-time", "nan", "inf", "unknown-name",
         "stop-out-of-range", "stops-word", "one-waypoint", "key-of-another-kind", "two-kinds", "no-kind",
         "unknown-key", "expression-missing-output", "expression-unknown-output", "expression-unknown-name",
         "expression-coordinate", "expression-without-end", "expression-end-before-start", "expression-stops"],
)  # fmt: skip
def test_maneuver_refusals_name_the_line_and_key(tmp_path, maneuver, marker, pattern):
    path = _crane_file(tmp_path, maneuver)
    with pytest.raises(ModelFileError, match=pattern) as error:
        load_model_file(path)
    assert str(error.value).startswith(f"{path}, line {_line_of(path, marker)}"), str(error.value)


def test_a_file_gives_its_motion_once(tmp_path):
    both = _crane_file(tmp_path, CRANE.read_text(encoding="utf-8").split("\ntrajectory:", 1)[1].join(
        ["trajectory:", ""]).split("\nsolve:")[0] + "\n" + WAYPOINTS, "both.yaml")  # fmt: skip
    with pytest.raises(ModelFileError, match=r"as trajectory \(rest-to-rest\) or as maneuver .*not both"):
        read_model_file(both)
    neither = _crane_file(tmp_path, "", "neither.yaml")
    with pytest.raises(ModelFileError, match=r"neither\.yaml: give the prescribed motion as trajectory .*not neither"):
        read_model_file(neither)


def test_the_time_t_is_no_name_of_a_model_with_a_maneuver(tmp_path):
    path = _crane_file(tmp_path, WAYPOINTS)
    path.write_text(path.read_text().replace("  g: {value: 9.81", "  t: {value: 9.81"), encoding="utf-8")
    with pytest.raises(ModelFileError, match=r"key 'parameters\.t': the name 't' is the time of the maneuver"):
        read_model_file(path)


@pytest.mark.parametrize(
    ("write", "pattern"),
    [
        (lambda p: _table(p, [0, 2, 1], {"x": [0, 1, 2], "z": [4, 3, 2]}), r"the times must increase from row to row; "
         r"row 3 of data has t = 1 after t = 2"),
        (lambda p: _table(p, [0, 1, 1], {"x": [0, 1, 2], "z": [4, 3, 2]}), r"row 3 of data has t = 1 after t = 1"),
        (lambda p: _table(p, [0, 1], {"x": [0, 1], "z": [4, 3], "w": [0, 0]}), r"unknown column w; a path table has "
         r"the column t and one column per output \(x, z\)"),
        (lambda p: _table(p, [0, 1], {"x": [0, 1]}), r"no column z"),
        (lambda p: _table(p, [0, 1, 2], {"x": [0, "nan", 1], "z": [4, 3, 2]}), r"row 2 of data, column x: 'nan' is "
         r"not a finite number"),
        (lambda p: _table(p, [0, 1, 2], {"x": [0, "1e999", 1], "z": [4, 3, 2]}), r"column x: '1e999' is not a finite"),
        (lambda p: _table(p, [0, 1, 2], {"x": [0, "", 1], "z": [4, 3, 2]}), r"row 2 of data, column x: '' is not"),
        (lambda p: _table(p, [0, 1, 2], {"x": [0, "os.system", 1], "z": [4, 3, 2]}), r"'os\.system' is not a finite"),
        (lambda p: _table(p, [0], {"x": [0], "z": [4]}), r"1 rows of data; a path needs at least 2"),
        (lambda p: p.write_text("t,x,x,z\n0,0,0,4\n1,1,1,3\n"), r"the column x appears twice"),
        (lambda p: p.write_text("t,x,z\n0,0,4\n1,1,3,7\n"), r"not a CSV table"),
        (lambda p: p.write_text(""), r"the file is empty"),
        (lambda p: p.write_bytes(b"t,x,z\n0,0,4\n1,\xff,3\n"), r"the byte at offset 14 is not UTF-8"),
        (lambda p: p.write_bytes(b"t,x,z\n" + b"0,0,4\n" * (MAX_FILE_BYTES // 6 + 1)), rf"bytes; path tables are read "
         rf"up to {MAX_FILE_BYTES}"),
        (lambda p: None, r"the path table cannot be read"),
    ],
    ids=["decreasing", "repeated-time", "unknown-column", "missing-column", "nan", "overflow", "empty-cell",
         "text-cell", "one-row", "column-twice", "ragged", "empty-file", "not-utf8", "too-big", "missing-file"],
)  # fmt: skip
def test_path_tables_are_refused_with_the_row_or_column(tmp_path, write, pattern):
    path = tmp_path / "path.csv"
    write(path)
    with pytest.raises(TrajectoryError, match=pattern) as error:
        read_path_table(path, ["x", "z"])
    assert str(error.value).startswith(str(path))
    # The same table named by a model file is refused at the key that names it.
    model = _crane_file(tmp_path, SAMPLES)
    with pytest.raises(ModelFileError, match=pattern) as error:
        load_model_file(model)
    assert str(error.value).startswith(f"{model}, line {_line_of(model, 'samples:')}, key 'maneuver.samples'")


def test_a_path_table_is_a_csv_file(tmp_path):
    path = tmp_path / "path.txt"
    path.write_text("t,x,z\n0,0,4\n1,1,3\n")
    with pytest.raises(TrajectoryError, match=r"a path table is a \.csv file"):
        read_path_table(path, ["x", "z"])


def test_a_path_table_is_read_by_column_name_in_any_order(tmp_path):
    path = tmp_path / "path.csv"
    path.write_text(" z , t,x\n4, 0, 0\n3.5,0.5,1e-3\n")
    t, y = read_path_table(path, ["x", "z"])
    assert t.tolist() == [0.0, 0.5]
    assert y.tolist() == [[0.0, 4.0], [1e-3, 3.5]]


# -- the command line: what is refused before any work -----------------------------------------------------------
def _cli(*arguments) -> tuple[int, str]:
    done = runner.invoke(app, list(arguments))
    return done.exit_code, done.stderr if done.stderr_bytes is not None else done.output


@pytest.mark.parametrize(
    ("arguments", "code", "pattern"),
    [
        (["--waypoints", "w.csv", "--samples", "s.csv"], 2, r"--waypoints and --samples exclude each other"),
        (["--waypoints", "w.csv", "--expression", "x=t"], 2, r"--waypoints and --expression exclude each other"),
        (["--stops", "all"], 2, r"--stops applies to --waypoints"),
        (["--expression", "x=t", "--tau", "2"], 2, r"--expression replaces the maneuver; --start, --end and --tau"),
        (["--expression", "x"], 2, r"--expression expects OUTPUT=TEXT, e.g\. x='2\*sin\(pi\*t/4\)\*\*6', got 'x'"),
        (["--expression", "x=t", "--expression", "w=t"], 2, r"--expression w: not an output; the outputs are x, z"),
        (["--expression", "x=t", "--expression", "x=2*t"], 2, r"--expression x is given twice"),
        (["--expression", "x=t"], 2, r"--expression gives no path for z"),
        (["--expression", "x=omega*t", "--expression", "z=4"], 2, r"--expression x: unknown name 'omega'"),
        (["--expression", "x=__import__('os').system('true')", "--expression", "z=4"], 2, r"--expression x: "),
        (["--waypoints", "{table}", "--stops", "0,5"], 2, r"--stops 5: the waypoints have rows 0 \.\.\. 2"),
        (["--waypoints", "{table}", "--stops", "first"], 2, r"--stops expects ends, all or row indices"),
        (["--waypoints", "{bad}"], 4, r"row 3 of data has t = 0\.5 after t = 1"),
        (["--samples", "{bad}"], 4, r"row 3 of data has t = 0\.5 after t = 1"),
        (["--waypoints", "{missing}"], 4, r"the path table cannot be read"),
    ],
    ids=["waypoints-and-samples", "waypoints-and-expression", "stops-alone", "expression-and-tau", "no-equals",
         "unknown-output", "twice", "missing-output", "unknown-name", "hostile-text", "stop-out-of-range",
         "stop-word", "waypoints-table", "samples-table", "missing-file"],
)  # fmt: skip
def test_the_command_line_refuses_bad_paths_before_any_work(tmp_path, arguments, code, pattern):
    tables = {
        "{table}": _table(tmp_path / "table.csv", [0, 1, 2], {"x": [0, 1, 2], "z": [4, 3, 2]}),
        "{bad}": _table(tmp_path / "bad.csv", [0, 1, 0.5], {"x": [0, 1, 2], "z": [4, 3, 2]}),
        "{missing}": tmp_path / "missing.csv",
    }
    arguments = [str(tables.get(a, a)) for a in arguments]
    out = tmp_path / "run.csv"
    exit_code, message = _cli("solve", "crane2d", *arguments, "--out", str(out))
    assert exit_code == code, message
    assert re.search(pattern, message), message
    assert not out.exists()  # refused before the solve


# -- model files and the command line solve --------------------------------------------------------------------
# The crane's load path of these tests, at rest at t = 0 and t = 6 s (sin^6 has five zero derivatives there).
def _lift(t):
    s = np.sin(np.pi * np.asarray(t) / 6) ** 6
    return {"x": 2 * s, "z": 4 - 2 * s}


def _follows(result, times, points) -> float:
    """The largest distance of the solved outputs y = Phi(q) from ``points`` at ``times`` (on the time grid)."""
    rows = [int(np.argmin(np.abs(result.t - t))) for t in times]
    assert np.allclose(result.t[rows], times, atol=1e-9), "the times must be on the grid"
    return float(np.max(np.abs(result.y[rows] - np.asarray(points))))


def test_a_model_file_with_waypoints_solves_through_its_points(tmp_path):
    problem = load_model_file(_crane_file(tmp_path, WAYPOINTS))
    result = problem.solve(dt=0.01)
    assert result.verification.ok, result.verification
    # The position-level servo-constraint is solved by Newton to its tolerance: y = Phi(q) is the waypoint.
    assert _follows(result, [0, 1.5, 3], [[0, 4], [2, 2.5], [5, 1.5]]) < 1e-9
    assert np.max(np.abs(result.v[-1])) < 1e-9  # at rest after the last waypoint (a stop)


def test_a_model_file_with_an_expression_of_time_solves_it(tmp_path):
    path = _crane_file(tmp_path, EXPRESSION.replace("pi*t/6)**6", "pi*t/6)**6*mL/100"))
    result = load_model_file(path, mL=110).solve(dt=0.01)
    assert result.verification.ok, result.verification
    times = np.arange(0, 3.01, 0.5)
    lift = _lift(times)
    # mL/100 = 1.1 with --set: the parameter follows the problem's value (1e-9: Newton's tolerance on y).
    assert _follows(result, times, np.column_stack([1.1 * lift["x"], 4 - 1.1 * (4 - lift["z"])])) < 1e-9


def test_a_model_file_with_samples_reads_its_table_next_to_it(tmp_path):
    t = np.round(np.arange(0, 601) * 0.01, 2)
    _table(tmp_path / "path.csv", t, _lift(t))
    path = _crane_file(tmp_path, SAMPLES)
    path.write_text(path.read_text().replace("t_end: 4.5", "t_end: 6"), encoding="utf-8")
    result = load_model_file(path).solve(dt=0.01)
    assert result.verification.ok, result.verification
    # The interpolating spline passes through every sample; Newton solves y = Phi(q) to 1e-9.
    rows = np.arange(0, 601, 50)
    assert _follows(result, t[rows], np.column_stack([_lift(t[rows])["x"], _lift(t[rows])["z"]])) < 1e-9


# Samples of the crane's lift with Gaussian noise of this standard deviation, for noise: estimate.
NOISE = 1e-4
# A two-mass model in TOML whose one output follows the same samples' x column.
TWO_MASS_TOML = (
    'coordinates = {x1 = {}, x2 = {}}\ninputs = {F = {unit = "N"}}\nparameters = {m = 1, c = 10}\n'
    'kinetic_energy = "m*x1_dot**2/2 + m*x2_dot**2/2"\npotential_energy = "c*(x2 - x1)**2/2"\n'
    'generalized_forces = {x1 = "F"}\noutputs = {x = "x2"}\n'
)


def _noisy_lift(tmp_path: Path, outputs=("x", "z")):
    t = np.round(np.arange(0, 601) * 0.01, 2)
    rng = np.random.default_rng(7)
    lift = {name: _lift(t)[name] + rng.normal(0.0, NOISE, t.size) for name in outputs}
    _table(tmp_path / "path.csv", t, lift)
    return t, lift


@pytest.mark.parametrize("suffix", ["yaml", "toml"])
def test_a_model_file_estimates_the_noise_of_its_samples(tmp_path, suffix):
    outputs = ["x", "z"] if suffix == "yaml" else ["x"]
    t, lift = _noisy_lift(tmp_path, outputs)
    if suffix == "yaml":
        path = _crane_file(tmp_path, SAMPLES + "  noise: estimate\n")
    else:
        path = tmp_path / "model.toml"
        path.write_text(TWO_MASS_TOML + '[maneuver]\nsamples = "path.csv"\nnoise = "estimate"\n', encoding="utf-8")
    samples = load_model_file(path).trajectory
    # The file's word is the library's argument: the same fit of the same table (self-consistency).
    library = servocon.Samples(t, np.column_stack([lift[name] for name in outputs]), noise="estimate")
    assert samples.noise.tolist() == library.noise.tolist()
    # Against the noise actually drawn: GCV's variance estimate has a relative standard deviation of about
    # 1 / sqrt(2 (N - dof)) ~ 3 % for N = 601 samples, so 15 % is more than four of them.
    assert np.all(np.abs(samples.noise / NOISE - 1) <= 0.15), samples.noise


@pytest.mark.parametrize(
    ("noise", "pattern"),
    [
        ("estimat", r"(?s)unknown name 'estimat'.*\nOr write noise: estimate to estimate it from the samples\."),
        ("-1.0e-3", r"the noise is a finite standard deviation >= 0, got -0\.001\."),
        (".inf", r"the expression = inf is not a finite number"),
        ("-mL/1000", r"the noise is a finite standard deviation >= 0, got -0\.1\."),
        ("true", r"input should be 'estimate'; or input should be a valid string"),
        ("[0.1, 0.2]", r"input should be 'estimate'"),
    ],
    ids=["misspelt-word", "negative", "infinite", "negative-expression", "boolean", "list"],
)
def test_a_bad_noise_of_samples_is_refused_at_its_key(tmp_path, noise, pattern):
    _noisy_lift(tmp_path)
    path = _crane_file(tmp_path, SAMPLES + f"  noise: {noise}\n")
    with pytest.raises(ModelFileError, match=pattern) as error:
        load_model_file(path)
    assert str(error.value).startswith(f"{path}, line {_line_of(path, 'noise:')}, key 'maneuver.noise'")


@pytest.mark.parametrize("kind", ["waypoints", "samples", "expression"])
def test_the_command_line_solves_a_path_and_writes_its_table(tmp_path, kind):
    t = np.round(np.arange(0, 601) * 0.01, 2) if kind == "samples" else np.array([0.0, 2.0, 4.0, 6.0])
    lift = _lift(t) if kind == "samples" else {"x": [0, 1, 3, 4], "z": [4, 3, 2.5, 2]}
    table = _table(tmp_path / "path.csv", t, lift)
    options = {
        "waypoints": ["--waypoints", str(table), "--stops", "all"],
        "samples": ["--samples", str(table)],
        "expression": ["--expression", "x=2*sin(pi*t/6)**6", "--expression", "z=4 - 2*sin(pi*t/6)**6"],
    }[kind]
    out = tmp_path / "run.csv"
    code, message = _cli("solve", "crane2d", *options, "--dt", "0.01", "--t-end", "6", "--out", str(out))
    assert code == 0, message
    saved = pd.read_csv(out)
    assert saved["t"].iloc[-1] == pytest.approx(6.0)
    reference = _lift(saved["t"]) if kind != "waypoints" else None
    if reference is not None:
        # The table's outputs are the path (1e-9: Newton's tolerance on y; the spline through the samples).
        assert np.max(np.abs(saved["x"] - reference["x"])) < 1e-9
    else:
        rows = [int(np.argmin(np.abs(saved["t"] - ti))) for ti in t]
        assert np.max(np.abs(saved["x"].iloc[rows].to_numpy() - lift["x"])) < 1e-9
        assert np.max(np.abs(saved["z"].iloc[rows].to_numpy() - lift["z"])) < 1e-9


# -- the examples ----------------------------------------------------------------------------------------------
def _example(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_crane_pick_and_place_example_clears_the_obstacle_and_ends_at_rest(tmp_path):
    example = _example("crane_pick_and_place")
    result = example.solve(dt=0.01)
    assert result.verification.ok, result.verification
    assert example.clearance(result) > 0.5  # the docstring's outcome: about 1.1 m above the obstacle
    stations = np.array([s[1:] for s in example.STATIONS.values()])
    assert _follows(result, [s[0] for s in example.STATIONS.values()], stations) < 1e-9
    assert np.max(np.abs(result.v[-1])) < 1e-9  # at rest at station C
    # At rest the inputs are static: F = 0, Mw = mL g rW (1e-9 relative: Newton's tolerance).
    p = servocon.load("crane2d").parameters
    np.testing.assert_allclose(result.u[-1], [0.0, p["mL"] * p["g"] * p["rW"]], rtol=1e-9, atol=1e-9)
    example.plot(result, str(tmp_path / "figure.png"))
    assert (tmp_path / "figure.png").stat().st_size > 0


def test_the_two_mass_example_follows_its_sampled_path():
    example = _example("two_mass_samples")
    sampled, exact = example.solve(dt=0.01)
    assert sampled.verification.ok, sampled.verification
    assert example.force_difference(sampled, exact) < 1e-2  # the docstring's outcome (5.8e-3 at dt = 5 ms)
    assert abs(sampled.u[-1, 0]) < 1e-9  # at rest after the table: F = 0 (the spring is relaxed)
