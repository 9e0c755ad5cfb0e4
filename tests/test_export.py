"""The exported C step function, compiled with the system compiler, against the Python solution."""

import io
import shutil
import subprocess

import numpy as np
import pytest
from typer.testing import CliRunner

import servocon
from servocon.cli.app import app

compiler = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")


def _build_and_run(directory):
    subprocess.run(["make", "-s", "-C", str(directory)], check=True, capture_output=True)
    out = subprocess.run([str(directory / "harness")], check=True, capture_output=True, text=True).stdout
    header = out.splitlines()[0].split(",")
    return header, np.loadtxt(io.StringIO(out), delimiter=",", skiprows=1)


@compiler
@pytest.mark.parametrize("name", ["two-mass", "crane2d"])
def test_exported_step_reproduces_the_python_solution(name, tmp_path):
    problem = servocon.load(name)
    result = runner_export(name, tmp_path)
    header, table = _build_and_run(tmp_path)
    reference = problem.solve(method="euler", compiled=False)
    assert header == reference.columns[: len(header)]
    f, m = problem.n_coordinates, problem.n_inputs
    assert table.shape == (len(reference.t), 1 + 2 * f + m)
    assert np.allclose(table[:, 0], reference.t, atol=1e-12)
    # The same scheme (19) solved in C: positions to rounding; inputs up to the index-3
    # rounding noise of the Newton solves (eps * dt^-2 * |u| ~ 1e-8 relative).
    assert np.max(np.abs(table[:, 1 : 1 + f] - reference.q)) < 1e-10
    assert np.max(np.abs(table[:, 1 + f : 1 + 2 * f] - reference.v)) < 1e-8
    assert np.max(np.abs(table[:, 1 + 2 * f :] - reference.u)) < 1e-6 * np.max(np.abs(reference.u))
    assert "written" in result


def runner_export(name, directory):
    result = CliRunner().invoke(app, ["export-c", name, "-o", str(directory)])
    assert result.exit_code == 0, result.output
    for file in ("servocon_step.c", "servocon_step.h", "main.c", "Makefile"):
        assert (directory / file).exists()
    source = (directory / "servocon_step.c").read_text()
    assert "#include <casadi" not in source  # dependency-free: libc and libm only
    return result.output


def test_export_refuses_what_it_cannot_do(tmp_path):
    result = CliRunner().invoke(app, ["export-c", "arm", "-o", str(tmp_path), "--formulation", "flat"])
    assert result.exit_code == 2 and "supports formulation='projection'" in result.output


@compiler
def test_names_cannot_inject_c_code(tmp_path):
    """Coordinate, input and problem names are pasted into the harness: quotes, comment ends, printf
    conversions and backslashes in them must come out of the harness as the same characters."""
    import sympy as sp

    from servocon.routes.c_export import export_c

    names = ['x"1', "x*/2%n"]
    q = [sp.Symbol(n, real=True) for n in names]
    v = [sp.Symbol(n + "\\v", real=True) for n in names]
    force = sp.Symbol('F"); system("touch pwned', real=True)
    model = servocon.MechanicalModel.from_lagrangian(
        q,
        v,
        [force],
        kinetic_energy=(v[0] ** 2 + 2 * v[1] ** 2) / 2,
        potential_energy=10 * (q[1] - q[0]) ** 2 / 2,
        input_forces=[force, 0],
        name="evil */ name",
    )
    problem = servocon.ServoConstraintProblem(model, [q[1]], servocon.RestToRest([0.0], [1.0], duration=1.0))
    export_c(problem, tmp_path, t_end=1.0)
    header, table = _build_and_run(tmp_path)
    # The table names velocities <coordinate>_dot, whatever the velocity symbols are called.
    assert header == ["t", *names, *(n + "_dot" for n in names), 'F"); system("touch pwned']
    assert not (tmp_path / "pwned").exists() and np.all(np.isfinite(table))


@compiler
def test_a_trajectory_of_automatic_smoothness_is_exported_as_the_euler_solve_uses_it(tmp_path):
    from servocon.routes.c_export import export_c

    problem = servocon.load("arm")
    maneuver = problem.trajectory
    auto = problem.with_trajectory(servocon.RestToRest(maneuver.start, maneuver.end, maneuver.duration))
    export_c(auto, tmp_path)
    header, table = _build_and_run(tmp_path)
    reference = auto.solve(method="euler", compiled=False)
    # The solve chooses smoothness index - 1 = 2 for backward Euler; the trajectory itself evaluates as 4.
    assert reference.provenance["smoothness"]["value"] == 2
    f = auto.n_coordinates
    assert np.max(np.abs(table[:, 1 : 1 + f] - reference.q)) < 1e-10
    assert np.max(np.abs(table[:, 1 + 2 * f :] - reference.u)) < 1e-6 * np.max(np.abs(reference.u))
