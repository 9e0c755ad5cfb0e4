"""The `servocon` command."""

import json

from typer.testing import CliRunner

from servocon.cli import app

runner = CliRunner()


def test_models_lists_every_builtin():
    result = runner.invoke(app, ["models"])
    assert result.exit_code == 0
    names = [line.split()[0] for line in result.output.strip().splitlines()]
    assert names == ["arm", "crane2d", "two-mass", "three-mass"]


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
    for args, expected in [
        (["analyze", "nope"], "Unknown model 'nope'. Built-in models: arm, crane2d, two-mass, three-mass."),
        (["analyze", "arm", "--set", "q=1"], "no parameter 'q'. Valid parameters:"),
        (["analyze", "arm", "--set", "kappa"], "--set expects NAME=VALUE"),
        (["analyze", "arm", "--set", "kappa=x"], "is not a number"),
    ]:
        result = runner.invoke(app, args)
        assert result.exit_code == 2
        lines = result.output.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0] and "Traceback" not in result.output
