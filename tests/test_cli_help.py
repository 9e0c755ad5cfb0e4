"""Help texts, --version, the documented options of problem.solve and servocon.load, summaries without
rounding noise, and names that agree between `servocon models` and the result's columns."""

import pydoc
import re
from importlib.metadata import version

import numpy as np
import pytest
from typer.testing import CliRunner

import servocon
from servocon.cli.app import app
from servocon.models import available_models
from servocon.results.display import NOISE_FRACTION
from servocon.results.result import Result, SolverStats

runner = CliRunner()
COMMANDS = ["models", "analyze", "solve", "export-c", "show", "track"]


def help_text(*command: str) -> str:
    outcome = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "100"})
    assert outcome.exit_code == 0, outcome.output
    return outcome.stdout


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_has_no_type_tags(command):
    text = help_text(*([command] if command else []))
    for tag in ("<bool>", "<list[str]>", "<float>", "<str>", "<int>"):
        assert tag not in text, f"{command} --help shows {tag}"


def test_solve_help_keeps_units_and_lists_every_method():
    text = " ".join(help_text("solve").split())
    assert "Time step [s]." in text and "End time [s];" in text  # rich markup would eat "[s]"
    assert "euler | bdf2 ... bdf6 | radau | cvodes" in text
    assert ".csv, .mat (MATLAB), .nc (netCDF), .parquet" in text
    assert "--dt SECONDS" in text and "--set NAME=VALUE" in text


def test_version_is_the_installed_distribution():
    outcome = runner.invoke(app, ["--version"])
    assert outcome.exit_code == 0
    assert outcome.stdout.strip() == f"servocon {version('servocon')}"


def test_help_of_problem_solve_lists_its_options():
    text = pydoc.render_doc(servocon.load("two-mass").solve, renderer=pydoc.plaintext)
    signature = text.splitlines()[2]
    assert signature.startswith("solve(formulation") and "**options" not in signature
    for option in ("formulation", "method", "dt", "t_end", "rtol", "atol", "progress", "verify", "trust_analysis"):
        assert re.search(rf"\b{option}(, \w+)? : ", text), option  # numpydoc "name : type" entries
    assert "cvodes" in text
    prepare = pydoc.render_doc(servocon.ServoConstraintProblem.prepare, renderer=pydoc.plaintext)
    assert "formulation : str, optional" in prepare and "prepare(self, formulation" in prepare


def test_help_of_load_lists_the_models_and_their_parameters():
    text = pydoc.render_doc(servocon.load, renderer=pydoc.plaintext)
    for name in available_models():
        assert name in text
    for name in ("arm", "crane2d", "two-mass", "three-mass", "chain", "serial-arm"):
        for parameter in servocon.load(name).parameters:
            assert re.search(rf"\b{parameter}=", text), (name, parameter)


@pytest.mark.parametrize("name", ["arm", "crane2d", "two-mass", "three-mass", "chain", "serial-arm"])
def test_models_names_the_outputs_of_the_result_columns(name):
    """`servocon models` names each output column of the result (two-mass: `s`, not only "x2")."""
    description = available_models()[name]
    for output in servocon.load(name).output_names:
        assert re.search(rf"(?<![\w]){re.escape(output)}(?![\w])", description), (name, output)


def _result(q_final: float, u_final: float, provenance: dict, stats: SolverStats) -> Result:
    t = np.linspace(0.0, 1.0, 3)
    q = np.array([[0.0, 0.1], [0.5, 0.6], [1.0, q_final]])
    u = np.array([[10.0], [5.0], [u_final]])
    zeros = np.zeros((3, 1))
    return Result(
        t=t, q=q, v=np.zeros((3, 2)), u=u, y=q[:, :1], y_ref=q[:, :1], position_residual=zeros,
        velocity_residual=zeros, acceleration_residual=zeros, coordinate_names=["x", "theta"], input_names=["F"],
        output_names=["s"], stats=stats, provenance=provenance,
    )  # fmt: skip


def test_summary_prints_rounding_noise_as_zero_and_keeps_small_values():
    noisy = _result(4.94e-324, -1.26e-320, {}, SolverStats(steps=2, newton_iterations=3))
    text = repr(noisy)
    assert "theta=0," not in text and "theta=0\n" in text and "F=0\n" in text
    assert "e-32" not in text
    # A value that is small but well above rounding of its column's scale stays as it is.
    kept = _result(0.6 * 1e3 * NOISE_FRACTION, 1e-3, {}, SolverStats(steps=2))
    assert "theta=6e-12" in repr(kept) and "F=0.001" in repr(kept)


def test_summary_says_that_compiled_runs_do_not_count_newton_iterations():
    compiled = _result(1.0, 1.0, {"loop": "machine code"}, SolverStats(steps=2, jacobian_evaluations=2))
    assert "Newton iterations 0" not in repr(compiled)
    assert "Newton iterations not counted by the compiled loop, Jacobian evaluations 2" in repr(compiled)
    python = _result(1.0, 1.0, {}, SolverStats(steps=2, newton_iterations=0))
    assert "Newton iterations 0" in repr(python)  # a count that was made is printed, zero or not


def test_analysis_summary_prints_rounding_noise_as_zero():
    text = str(servocon.load("crane2d").analyze())
    (line,) = [line for line in text.splitlines() if line.startswith("linearised at rest")]
    assert line.split()[-3:] == ["5,", "1.5,", "0"]  # theta at rest came out as -1.3e-82


def test_html_tables_for_jupyter():
    problem = servocon.load("crane2d")
    html = problem._repr_html_()
    assert html.startswith("<table>") and "crane2d" in html and "mT" in html and "xT" in html
    analysis = problem.analyze()._repr_html_()
    assert "index of DAE (11)" in analysis and "<td" in analysis
    result = problem.solve(dt=0.01)._repr_html_()
    assert "final values" in result and "max residual, position" in result
    assert "<script" not in result  # cells are escaped text


@pytest.mark.parametrize(
    ("name", "options"),
    [
        ("two-mass", {"formulation": "flat"}),
        ("chain", {"formulation": "reduced", "parameters": {"n": 2, "d": 0.5}}),
        ("arm", {"formulation": "ode", "method": "cvodes"}),
    ],
)
def test_derivative_array_and_cvodes_routes_show_a_progress_bar(capsys, name, options):
    options = dict(options)
    problem = servocon.load(name, **options.pop("parameters", {}))
    result = problem.solve(dt=0.05, progress=True, **options)
    assert result.provenance["route"] in ("derivative array", "cvodes")
    err = capsys.readouterr().err
    assert "servocon solve" in err  # the tqdm bar's description, on stderr
    problem.solve(dt=0.05, progress=False, **options)
    assert "servocon solve" not in capsys.readouterr().err
