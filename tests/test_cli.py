"""The `servocon` command."""

import json

from typer.testing import CliRunner

from servocon.cli.app import app

runner = CliRunner()


def test_models_lists_every_builtin():
    result = runner.invoke(app, ["models"])
    assert result.exit_code == 0
    names = [line.split()[0] for line in result.output.strip().splitlines()]
    assert names == [
        "arm",
        "crane2d",
        "two-mass",
        "three-mass",
        "chain",
        "flexible-joint",
        "serial-arm",
        "cart-pendulum",
    ]


def test_analyze_json():
    result = runner.invoke(app, ["analyze", "crane2d", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert (data["f"], data["m"], data["p"], data["realization"]) == (3, 2, 1, "mixed")
    assert (data["index"], data["flat"], data["flatness_order"]) == (5, True, 4)
    assert (data["internal_dynamics_dim"], data["internal_dynamics"]) == (0, "none")


def test_analyze_with_settings_and_table():
    result = runner.invoke(app, ["analyze", "two-mass", "--set", "d=10"])
    assert result.exit_code == 0
    assert "tangential" in result.output and "stable" in result.output


def test_unknown_names_give_one_line_errors():
    # Model errors exit with 3, malformed --set text (a usage error) with 2: see servocon.cli.errors.EXIT_CODES.
    for args, code, expected in [
        (
            ["analyze", "nope"],
            3,
            "Unknown model 'nope'. Built-in models: arm, crane2d, two-mass, three-mass, chain",
        ),
        (["analyze", "arm", "--set", "q=1"], 3, "no parameter 'q'. Valid parameters:"),
        (["analyze", "arm", "--set", "kappa"], 2, "--set expects NAME=VALUE"),
        (["analyze", "arm", "--set", "kappa=x"], 2, "is not a number"),
    ]:
        result = runner.invoke(app, args)
        assert result.exit_code == code, (args, result.output)
        lines = result.output.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0] and "Traceback" not in result.output


def test_solve_writes_table_and_figure(tmp_path):
    csv, png = tmp_path / "c.csv", tmp_path / "c.png"
    result = runner.invoke(app, ["solve", "crane2d", "--out", str(csv), "--plot", str(png), "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "final q: xT=5, l=1.5, theta=" in result.output
    lines = csv.read_text().splitlines()
    assert lines[0] == "t,xT,l,theta,xT_dot,l_dot,theta_dot,F,Mw,x,z"
    sidecar = json.loads((tmp_path / "c.csv.json").read_text())
    assert sidecar["units"]["t"] == "s" and sidecar["provenance"]["model"] == "crane2d"
    assert len(lines) == 1 + 4501  # the header line, 0 ... 4.5 s at 1 ms
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp files left


def test_solve_options_and_errors():
    result = runner.invoke(app, ["solve", "two-mass", "--method", "bdf2", "--dt", "0.01", "--t-end", "7"])
    assert result.exit_code == 0 and "0, 7] s" in result.output
    # Each kind of failure has its own exit code (servocon.cli.errors.EXIT_CODES): option 2, realization 5, file 12.
    for args, code, expected in [
        (["solve", "arm", "--method", "rk4"], 2, "Unknown method 'rk4'"),
        (["solve", "crane2d", "--formulation", "ode"], 5, "needs orthogonal realization"),
        (["solve", "crane2d", "--dt", "-1"], 2, "dt must be a positive"),
        (
            ["solve", "crane2d", "--out", "/nonexistent-dir/x.csv", "--t-end", "0.1"],
            12,
            "cannot write --out '/nonexistent-dir/x.csv'",
        ),
    ]:
        result = runner.invoke(app, args)
        assert result.exit_code == code, (args, result.output)
        lines = result.output.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0]


def test_trust_analysis_reaches_the_solve(monkeypatch):
    """`--trust-analysis` is the command's way to the library's override of an uncertain analysis."""
    from servocon.exceptions import UncertainAnalysisError
    from servocon.problem.definition import ServoConstraintProblem

    def solve(self, **options):
        if not options["trust_analysis"]:
            raise UncertainAnalysisError("uncertain: pass trust_analysis=True")
        raise UncertainAnalysisError("trusted")  # stop before any work; the message tells the flag arrived

    monkeypatch.setattr(ServoConstraintProblem, "solve", solve)
    plain = runner.invoke(app, ["solve", "two-mass"])
    trusted = runner.invoke(app, ["solve", "two-mass", "--trust-analysis"])
    assert plain.exit_code == trusted.exit_code == 10  # uncertain analysis
    assert "pass trust_analysis" in plain.output and "trusted" in trusted.output
