"""URDF robots on the command line (--actuated, --output, ...) and through servocon.load."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from types import SimpleNamespace

import pytest
from typer.testing import CliRunner

pytest.importorskip(
    "yourdfpy", reason="servocon.models.urdf reads URDF files with yourdfpy (pip install 'servocon[robotics]')"
)

import servocon  # noqa: E402
from servocon import ModelError, ServoConstraintProblem  # noqa: E402
from servocon.cli.app import app  # noqa: E402
from servocon.cli.common import split_items  # noqa: E402

ROBOTS = Path(__file__).resolve().parents[1] / "examples" / "robots"
ACROBOT = str(ROBOTS / "acrobot.urdf")
ELASTIC_ARM = str(ROBOTS / "elastic_arm3.urdf")
PENDUBOT = str(ROBOTS / "pendubot.urdf")
G = 9.81
# The eigenvalues are printed by numpy from a 2x2 (or 4x4) linearisation of O(1) numbers: 1e-9 relative leaves
# room for rounding only, not for a different model.
RTOL = 1e-9

runner = CliRunner()


def _analysis(*args: str) -> dict:
    result = runner.invoke(app, ["analyze", *args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.output)


def _eigenvalues(data: dict) -> list[complex]:
    return sorted((complex(re, im) for re, im in data["zero_dynamics_eigenvalues"]), key=lambda z: (z.imag, z.real))


def _refused(args: list[str], code: int, expected: str) -> str:
    result = runner.invoke(app, args)
    assert result.exit_code == code, (args, result.output)
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and "Traceback" not in result.output, result.output
    return lines[0]


def test_elastic_arm_from_the_command_line_has_the_analysis_of_its_comment():
    data = _analysis(ELASTIC_ARM, "--actuated", "j1,j2", "--spring", "j3=10", "--output", "j1,j2")
    assert (data["f"], data["m"], data["p"], data["realization"], data["index"]) == (3, 2, 2, "orthogonal", 3)
    assert (data["internal_dynamics_dim"], data["internal_dynamics"]) == (2, "marginal")
    # Link 3 (m = 1, l = 0.5, s = l/2, J_C = m l^2/12) swings about j3 against the spring c = 10 and gravity.
    m, s, c = 1.0, 0.25, 10.0
    omega = math.sqrt((c + m * G * s) / (m * 0.5**2 / 12 + m * s**2))
    assert omega == pytest.approx(12.224, abs=5e-4)  # the number of the URDF's comment
    assert _eigenvalues(data) == pytest.approx([-1j * omega, 1j * omega], rel=RTOL)


def test_spring_damper_and_gravity_options_reach_the_model():
    # --spring K:REST, --damper and --gravity go to from_urdf: the acrobot in zero gravity with a spring c = 40
    # (rest 0.1 rad) and a damper d = 0.5 on the passive shoulder, link 2's absolute angle held at 0.  The
    # zero dynamics (M11 - M12) shoulder'' = -c (shoulder - 0.1) - d shoulder' rests at shoulder = 0.1,
    # elbow = -0.1, where M11 - M12 = J1 + m1 s1^2 + m2 l1^2 + m2 l1 s2 cos(elbow).
    data = _analysis(
        ACROBOT, "--passive", "shoulder", "--spring", "shoulder=40:0.1", "--damper", "shoulder=0.5",
        "--gravity", "0,0,0", "--output", "shoulder + elbow",
    )  # fmt: skip
    c, d = 40.0, 0.5
    J = 1 / 12 + 0.25 + 1.0 + 0.5 * math.cos(-0.1)
    expected = [(-d + sign * 1j * math.sqrt(4 * J * c - d**2)) / (2 * J) for sign in (-1, 1)]
    assert data["rest_configuration"] == pytest.approx([0.1, -0.1], abs=1e-12)
    assert data["internal_dynamics"] == "stable"
    assert _eigenvalues(data) == pytest.approx(expected, rel=RTOL)


@pytest.mark.parametrize("driven", [["--actuated", "elbow"], ["--passive", "shoulder"]])
def test_acrobot_from_the_command_line_has_the_analysis_of_its_comment(driven):
    data = _analysis(ACROBOT, *driven, "--output", "shoulder + elbow")
    assert (data["f"], data["m"], data["p"], data["realization"], data["index"]) == (2, 1, 1, "orthogonal", 3)
    assert (data["internal_dynamics_dim"], data["internal_dynamics"]) == (2, "marginal")
    m1 = m2 = l1 = 1.0
    s1 = s2 = 0.5
    J1 = m1 * l1**2 / 12
    omega = math.sqrt((m1 * s1 + m2 * l1) * G / (J1 + m1 * s1**2 + m2 * l1**2 + m2 * l1 * s2))
    assert omega == pytest.approx(2.833, abs=5e-4)  # the number of the URDF's comment
    assert _eigenvalues(data) == pytest.approx([-1j * omega, 1j * omega], rel=RTOL)


def test_an_output_with_a_comma_inside_parentheses_stays_one_output():
    data = _analysis(PENDUBOT, "--actuated", "shoulder", "--output", "atan2(-tip.x, -tip.z)")
    assert (data["m"], data["p"], data["internal_dynamics"]) == (1, 1, "unstable")
    kappa = 0.5  # l2 / (l1 + l2), the URDF's comment
    rate = math.sqrt(1.0 * 0.5 * G * (1 - kappa) / (kappa * (1 / 12 + 0.25 + 0.5) - (1 / 12 + 0.25)))
    assert rate == pytest.approx(5.425, abs=5e-4)
    assert sorted(z.real for z in _eigenvalues(data)) == pytest.approx([-rate, rate], rel=RTOL)


def test_split_items_splits_at_commas_outside_parentheses_and_quotes():
    assert split_items(["j1,j2", "tool0.x"]) == ["j1", "j2", "tool0.x"]
    assert split_items(["atan2(-tip.x, -tip.z), j2"]) == ["atan2(-tip.x, -tip.z)", "j2"]
    assert split_items(['frame("a,b").x,y']) == ['frame("a,b").x', "y"]


def test_solve_writes_the_rest_to_rest_maneuver_of_end_and_tau(tmp_path):
    out = tmp_path / "acrobot.csv"
    args = ["solve", ACROBOT, "--actuated", "elbow", "--output", "shoulder + elbow", "--end", "0.5", "--tau", "2"]
    result = runner.invoke(app, [*args, "--t-end", "3", "--out", str(out), "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "verification ok" in result.output and f"table written to {out}" in result.output
    with out.open() as handle:
        rows = [row for row in csv.reader(handle) if not row[0].startswith("#")]
    header, data = rows[0], [[float(x) for x in row] for row in rows[1:]]
    assert header == ["t", "shoulder", "elbow", "shoulder_dot", "elbow_dot", "tau_elbow", "y1"]
    at = {name: i for i, name in enumerate(header)}
    assert len(data) == 3001 and data[-1][at["t"]] == pytest.approx(3.0)
    # The projection formulation keeps the servo-constraint in q to rounding: link 2's angle starts at 0 and
    # rests at --end 0.5 from --tau 2 s on.
    for row in data:
        if row[at["t"]] >= 2.0:
            assert row[at["shoulder"]] + row[at["elbow"]] == pytest.approx(0.5, abs=1e-9)
    assert data[0][at["shoulder"]] + data[0][at["elbow"]] == pytest.approx(0.0, abs=1e-12)


def test_the_maneuver_reaches_every_command_of_a_model(tmp_path):
    robot = [ACROBOT, "--actuated", "elbow", "--output", "shoulder+elbow", "--start", "0.1", "--tau", "1.5"]
    described = runner.invoke(app, ["models", "--describe", ACROBOT, *robot[1:5]])
    assert described.exit_code == 0, described.output
    assert "tau_elbow  [N m]" in described.output and "RestToRest(start=[0.0], end=[0.0], duration=1.0" in (
        described.output
    )
    out = tmp_path / "sweep.csv"
    swept = runner.invoke(app, ["sweep", *robot, "--grid", "end_y1=0.2:0.3:2", "--out", str(out), "--workers", "1"])
    assert swept.exit_code == 0, swept.output
    assert "2 points (2 computed, 0 resumed), 0 failed" in swept.output


def test_refusals_name_the_missing_or_wrong_option(tmp_path):
    sentinel = tmp_path / "SENTINEL"
    robot = [ACROBOT, "--actuated", "elbow"]
    for args, code, expected in [
        (["analyze", ACROBOT, "--output", "elbow"], 2, "needs --actuated (the driven joints"),
        (["analyze", *robot], 2, "needs --output: one output per driven joint"),
        (["analyze", *robot, "--passive", "shoulder", "--output", "elbow"], 2, "--actuated and --passive exclude"),
        (["analyze", ACROBOT, "--actuated", "wrist", "--output", "elbow"], 3, "Joints wrist are no moving joints"),
        (["analyze", "arm", "--actuated", "j1"], 2, "--actuated applies to URDF robots only"),
        (["solve", "crane2d", "--end", "1,2", "--tau", "3"], 2, "--end, --tau apply to URDF robots only"),
        (["analyze", *robot, "--output", "elbow", "--set", "m=1"], 3, "has no parameter 'm'"),
        (["analyze", *robot, "--output", "elbow", "--spring", "shoulder"], 2, "--spring expects JOINT=K[:REST]"),
        (["analyze", *robot, "--output", "elbow", "--damper", "shoulder=x"], 2, "--damper shoulder: 'x' is not"),
        (["analyze", *robot, "--output", "elbow", "--spring", "shoulder=1:inf"], 2, "'inf' is not a finite number"),
        (["analyze", *robot, "--output", "elbow", "--gravity", "0,-9.81"], 2, "--gravity expects 3 comma-separated"),
        (["analyze", *robot, "--output", "elbow,,shoulder"], 2, "--output has an empty item"),
        (["solve", *robot, "--output", "elbow", "--end", "1,2"], 2, "--end expects 1 comma-separated number, one"),
        (["models", "--actuated", "elbow"], 2, "apply to a described model"),
        (["models", "--describe", *robot, "--output", "elbow", "--tau", "2"], 2, "--tau apply to the commands that"),
    ]:
        _refused(args, code, expected)
    hostile = f"__import__('os').system('touch {sentinel}')"
    line = _refused(["analyze", *robot, "--output", hostile], 3, "output 1")
    assert "strings are not expressions" in line and not sentinel.exists()


def test_load_takes_a_urdf_path_with_the_arguments_of_from_urdf():
    problem = servocon.load(ACROBOT, actuated=["elbow"], outputs=["shoulder + elbow"], dampers={"shoulder": 0.0})
    assert isinstance(problem, ServoConstraintProblem)
    assert (problem.model.input_names, problem.output_names) == (["tau_elbow"], ["y1"])
    with pytest.raises(ModelError, match=r"a URDF model needs outputs: load\("):
        servocon.load(ACROBOT, actuated=["elbow"])
    with pytest.raises(ModelError, match="has no parameter 'm1'"):
        servocon.load(ACROBOT, actuated=["elbow"], outputs=["elbow"], m1=2.0)
    with pytest.raises(ModelError, match="actuated, outputs apply to URDF robots only"):
        servocon.load("arm", actuated=["j1"], outputs=["j1"])


def test_a_maneuver_option_refuses_a_trajectory_that_is_not_rest_to_rest(capsys):
    import typer

    from servocon.cli.common import RobotOptions

    other = SimpleNamespace(name="robot", trajectory=object())  # a problem whose motion has no start, end or tau
    with pytest.raises(typer.Exit) as exit_:
        RobotOptions(tau=2.0).with_maneuver(other)
    assert exit_.value.exit_code == 2
    assert "--start, --end and --tau change a rest-to-rest maneuver; 'robot' has another" in capsys.readouterr().err
