"""Model files: the paper's crane as a file is the built-in crane2d; two models that are not built in agree with
their hand derivations; every error names the file, line and key; hostile files run nothing."""

from __future__ import annotations

import builtins
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import sympy as sp
import sympy.parsing.sympy_parser
import yaml
from typer.testing import CliRunner

import servocon
from servocon.cli.app import app
from servocon.exceptions import ModelError, ModelFileError
from servocon.models.files.problem import load_model_file, read_model_file

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "examples" / "models"
CRANE, CART_PENDULUM, BELT_DRIVE = (MODELS / f"{n}.yaml" for n in ("crane2d", "cart_pendulum", "belt_drive"))
runner = CliRunner()


# -- the crane file is the built-in crane2d -------------------------------------------------------------------
def test_the_crane_file_gives_the_results_of_the_builtin_crane():
    from_file, builtin = servocon.load(str(CRANE)), servocon.load("crane2d")
    for attribute in ("mass_matrix", "dynamic_forces", "applied_forces", "input_matrix"):
        assert getattr(from_file.model, attribute) == getattr(builtin.model, attribute), attribute
    assert from_file.output_function == builtin.output_function
    assert from_file.parameters == builtin.parameters
    assert [c.name for c in from_file.model.conditions] == [c.name for c in builtin.model.conditions]
    assert [c.expression for c in from_file.model.conditions] == [c.expression for c in builtin.model.conditions]
    assert from_file.analyze().to_dict() == builtin.analyze().to_dict()
    file_result, builtin_result = from_file.solve(), builtin.solve()
    assert file_result.provenance["formulation"] == "projection"
    for name in ("t", "q", "v", "u", "y"):
        # 1e-14: the same expressions compile to the same functions; only rounding could differ.
        np.testing.assert_allclose(getattr(file_result, name), getattr(builtin_result, name), rtol=0, atol=1e-14)
    assert file_result.verification.ok


def test_the_crane_file_declares_the_units_of_the_builtin_crane():
    # Both tables are written by hand, in different files: they agree name by name.
    assert servocon.load(str(CRANE)).model.units == servocon.load("crane2d").model.units


def test_parameters_are_set_as_for_builtins_and_checked_against_their_bounds():
    heavy = servocon.load(str(CRANE), mL=50.0)
    assert heavy.parameters["mL"] == 50.0
    assert servocon.load(CRANE).parameters["mL"] == 100.0  # a Path works too; the cached base is unchanged
    with pytest.raises(ModelError, match=r"Parameter 'mL' of model 'crane2d' must be > 0, got mL = -1"):
        servocon.load(str(CRANE), mL=-1.0)
    with pytest.raises(ModelError, match=r"has no parameter 'q'. Valid parameters: JW, dl, ds, g, mL, mT, rW"):
        servocon.load(str(CRANE), q=1.0)


# -- two models that are not built in, against hand derivations ---------------------------------------------------
def test_cart_pendulum_against_its_hand_derivation():
    problem = servocon.load(str(CART_PENDULUM))
    x, phi = problem.model.coordinates
    mc, mp, L = sp.symbols("mc mp L", real=True)
    # Bob at (x + L sin(phi), -L cos(phi)): T = mc x'^2/2 + mp (x'^2 + 2 L cos(phi) x' phi' + L^2 phi'^2)/2.
    coupling = mp * L * sp.cos(phi)
    expected_mass = sp.Matrix([[mc + mp, coupling], [coupling, mp * L**2]])
    assert sp.simplify(problem.model.mass_matrix - expected_mass) == sp.zeros(2)
    assert problem.model.input_matrix == sp.Matrix([1, 0])
    analysis = problem.analyze()
    # Y = H M^-1 B = mp L^2 / det M > 0: orthogonal, index 3; the held cart leaves the damped pendulum swinging.
    assert (analysis.f, analysis.m, analysis.p, analysis.realization) == (2, 1, 1, "orthogonal")
    assert (analysis.index, analysis.flat, analysis.internal_dynamics_dim) == (3, False, 2)
    assert analysis.internal_dynamics == "stable"
    values = problem.parameters
    # mp L^2 phi'' + d phi' + mp g L phi = 0 linearised at rest: s^2 + d/(mp L^2) s + g/L = 0.
    expected = np.roots([1.0, values["d"] / (values["mp"] * values["L"] ** 2), values["g"] / values["L"]])
    found = np.array(analysis.zero_dynamics_eigenvalues)
    # 1e-8: a generalized eigenvalue problem of a 2x2 pencil in double precision, far below any modelling error.
    np.testing.assert_allclose(np.sort_complex(found), np.sort_complex(expected), rtol=1e-8)
    result = problem.solve()
    assert result.verification.ok
    assert abs(result.q[-1, 0] - values["stroke"]) < 1e-12  # the cart ends where the trajectory says


def test_belt_drive_against_its_closed_form_input():
    problem = servocon.load(str(BELT_DRIVE), stroke=1.0)
    assert problem.trajectory.end.tolist() == [1.0]  # the trajectory is written in the parameter stroke
    analysis = problem.analyze()
    # The torque acts on the motor, the output is the carriage: Y = 0, flat of order 4.
    assert (analysis.p, analysis.realization, analysis.index) == (0, "tangential", 5)
    assert (analysis.flat, analysis.flatness_order, analysis.internal_dynamics) == (True, 4, "none")
    result = problem.solve()
    J, r, m, c = (problem.parameters[k] for k in ("Jm", "r", "m", "c"))
    y = problem.trajectory.derivatives(result.t, 4)[:, :, 0]
    # r phi = y + m y''/c and Jm phi'' = tau - r m y''  =>  tau = (Jm/r) (y'' + (m/c) y'''') + r m y''.
    torque = (J / r) * (y[2] + m / c * y[4]) + r * m * y[2]
    # 1e-9 of the peak torque: the flat solve evaluates the same closed form, up to its Newton tolerance.
    np.testing.assert_allclose(result.u[:, 0], torque, rtol=0, atol=1e-9 * np.max(np.abs(torque)))


TWO_MASS_TOML = """
name = "two-mass"
kinetic_energy = "(m1*x1_dot**2 + m2*x2_dot**2)/2"
potential_energy = "c*(x2 - x1 - l0)**2/2"
dissipation = "d*(x2_dot - x1_dot)**2/2"

[coordinates]
x1 = {unit = "m", nominal = 0}
x2 = {unit = "m", nominal = 0.5}

[parameters]
m1 = {value = 1.0, unit = "kg", bounds = "positive"}
m2 = {value = 2.0, unit = "kg", bounds = "positive"}
c = {value = 10.0, unit = "N/m", bounds = "positive"}
d = {value = 0.0, unit = "N s/m", bounds = "nonnegative"}
l0 = {value = 0.5, unit = "m", bounds = "nonnegative"}

[inputs]
F = {unit = "N"}

[generalized_forces]
x1 = "F"

[outputs]
s = {expression = "x2", unit = "m"}

[trajectory]
start = [0.5]
end = [3.0]
duration = 6
smoothness = 4

[solve]
formulation = "projection"
t_end = 10
"""


def test_a_toml_file_gives_the_builtin_two_mass_system(tmp_path):
    path = tmp_path / "two_mass.toml"
    path.write_text(TWO_MASS_TOML, encoding="utf-8")
    from_file, builtin = servocon.load(str(path)), servocon.load("two-mass")
    assert from_file.model.mass_matrix == builtin.model.mass_matrix
    assert from_file.model.applied_forces == builtin.model.applied_forces
    assert from_file.model.units == builtin.model.units
    np.testing.assert_allclose(from_file.solve().u, builtin.solve().u, rtol=0, atol=1e-14)


# -- the command line --------------------------------------------------------------------------------------------
def test_the_command_line_analyzes_solves_and_describes_a_file():
    result = runner.invoke(app, ["analyze", str(CART_PENDULUM), "--set", "d=0.2"])
    assert result.exit_code == 0, result.output
    assert "orthogonal" in result.output and "stable" in result.output
    result = runner.invoke(app, ["solve", str(BELT_DRIVE), "--set", "stroke=0.25"])
    assert result.exit_code == 0, result.output
    assert "x=0.25" in result.output and "verification ok" in result.output
    result = runner.invoke(app, ["models", "--describe", str(CRANE)])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert any(line.split() == ["JW", "0.1", "[kg", "m^2]", ">=", "0"] for line in lines), result.output
    assert any(line.split() == ["Mw", "[N", "m]"] for line in lines) and "theta  [rad]" in result.output
    assert "x  [m]  l*sin(theta) + xT" in result.output


def test_describe_builtin_models_with_units_defaults_and_bounds():
    result = runner.invoke(app, ["models", "--describe", "arm"])
    assert result.exit_code == 0, result.output
    rows = {line.split()[0]: line.split()[1:] for line in result.output.splitlines() if line.startswith("  ")}
    assert rows["kappa"] == ["0.333333", "[1]", "in", "[0,", "1)"]
    assert rows["c"] == ["1", "[N", "m/rad]", ">", "0"]
    assert rows["T"] == ["[N", "m]"]
    chain = runner.invoke(app, ["models", "--describe", "chain", "--set", "n=3"])
    assert "structure: n = 3" in chain.output and "x3  [m]" in chain.output
    unknown = runner.invoke(app, ["models", "--describe", "nope.yaml"])
    assert unknown.exit_code == 13 and "nope.yaml: the model file cannot be read" in unknown.output


def test_every_builtin_model_gives_units_to_all_its_names():
    for name in servocon.available_models():
        problem = servocon.load(name)
        model = problem.model
        names = [*model.coordinate_names, *model.input_names, *model.parameter_names, *problem.output_names]
        assert [n for n in names if not model.units.get(n)] == [], name


# -- errors name the file, the line, the key and what is allowed ---------------------------------------------------
def _write(tmp_path, text: str, name: str = "model.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _crane_with(old: str, new: str) -> str:
    text = CRANE.read_text(encoding="utf-8")
    assert old in text
    return text.replace(old, new, 1)


def _line_of(text: str, fragment: str) -> int:
    return text[: text.index(fragment)].count("\n") + 1


@pytest.mark.parametrize(
    ("old", "new", "marker", "pattern"),
    [
        ("  ds: {value: 0,", "  ds: {valu: 0,", "  ds:", r"key 'parameters\.ds\.valu': unknown key 'valu'\. Allowed here: a mapping parameter name"),  # noqa: E501
        ("potential_energy: -mL*g*l*cos(theta)", "potential_energy: -mL*g*l*cos(theta) + omega", "potential_energy:", r"(?s)key 'potential_energy': the expression: unknown name 'omega' at column 22.*Allowed: numbers, the declared names \(JW, dl, ds, g, l, mL, mT, rW, theta, xT\)"),  # noqa: E501
        ("  l: -Mw/rW", "  l: -Mw/rW*l_dot**x", "  l: -Mw", r"key 'generalized_forces\.l': the expression: unknown name 'x'"),  # noqa: E501
        ("bounds: positive, description: winch radius", "bounds: big, description: winch radius", "  rW:", r"key 'parameters\.rW\.bounds': input should be 'positive', 'nonnegative' or 'finite'"),  # noqa: E501
        ("  end: {x: 5, z: 1.5}", "  end: [5]", "  end:", r"key 'trajectory\.end': 1 values for 2 outputs \(x, z\)"),
        ("  xT: F\n", "  xT: F\n  q: F\n", "  q: F", r"key 'generalized_forces\.q': 'q' is not a coordinate; the coordinates are xT, l, theta"),  # noqa: E501
        ("  formulation: projection", "  formulation: fast", "  formulation:", r"unknown formulation 'fast'\. Formulations: ode, projection"),  # noqa: E501
        ("  xT: F\n", "  xT: F\n  xT: F\n", "  xT: F\n  xT", r"the key 'xT' appears twice"),
        ("  smoothness: 4", "  smoothness: 0", "trajectory:", r"key 'trajectory': smoothness must be a positive integer"),  # noqa: E501
        ("  g: {value: 9.81,", "  sin: {value: 9.81,", "  sin:", r"key 'parameters\.sin': 'sin' is not a usable name"),
        ("  F: {unit: N, description: force on the trolley}", "  xT_dot: {unit: N}", "  xT_dot", r"the name 'xT_dot' is also declared at coordinates\.xT"),  # noqa: E501
        ("kinetic_energy: >-", "kinetic_energies: >-", "kinetic_energies", r"line \d+, key 'kinetic_energies': unknown key 'kinetic_energies'\. Allowed here: the keys coordinates, parameters"),  # noqa: E501
    ],
    ids=["unknown-key", "undeclared-name", "name-not-allowed-here", "bad-bound", "trajectory-length",
         "unknown-coordinate", "formulation", "duplicate-key", "smoothness", "reserved-name", "name-collision",
         "unknown-top-key"],
)  # fmt: skip
def test_errors_name_the_file_line_and_key(tmp_path, old, new, marker, pattern):
    text = _crane_with(old, new)
    path = _write(tmp_path, text)
    with pytest.raises(ModelFileError, match=pattern) as error:
        load_model_file(path)
    line = _line_of(text, marker) + (1 if marker.endswith("\n  xT") else 0)
    assert str(error.value).startswith(f"{path}, line {line}"), (str(error.value), line)


def test_a_missing_key_is_named(tmp_path):
    text = _crane_with("kinetic_energy: >-", "# kinetic_energy: >-").replace("\n  mT*xT_dot", "\n#  mT*xT_dot")
    path = _write(tmp_path, "\n".join(line for line in text.splitlines() if not line.startswith(("  +", "     "))))
    with pytest.raises(ModelFileError, match=r"key 'kinetic_energy': the key 'kinetic_energy' is missing"):
        read_model_file(path)


def test_model_errors_found_after_parsing_name_the_file(tmp_path):
    # Three coordinates and three inputs: fully actuated, so the crane's two outputs are too few.
    text = _crane_with("  Mw: {unit: N m", "  M3: {unit: N}\n  Mw: {unit: N m")
    with pytest.raises(
        ModelFileError,
        match=r"model\.yaml, line \d+, key 'outputs': 2 outputs given for a model with m = 3 inputs and f = 3",
    ):
        load_model_file(_write(tmp_path, text))


# -- hostile files run nothing ------------------------------------------------------------------------------------
def _billion_laughs() -> str:
    lines = ['a0: &a0 "lol"']
    for i in range(1, 10):
        lines.append(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]")
    return "\n".join(lines) + "\nkinetic_energy: *a9\n"


HOSTILE = {
    "import-string": ("kinetic_energy", "\"__import__('os').system('touch {sentinel}')\""),
    "attribute-access": ("kinetic_energy", "xT_dot.__class__.__mro__"),
    "lambda": ("potential_energy", "\"(lambda: __import__('os').system('touch {sentinel}'))()\""),
    "comprehension": ("dissipation", "\"[__import__('os').system('touch {sentinel}') for _ in (1,)]\""),
    "undeclared-name": ("potential_energy", "open_file*l"),
    "huge-exponent": ("potential_energy", "9**9**9**9"),
    "huge-power-of-name": ("potential_energy", "l**(10**100)"),
    "deep-expression-nesting": ("potential_energy", "(" * 200 + "l" + ")" * 200),
    "very-long-expression": ("potential_energy", "(" * 5000 + "l" + ")" * 5000),
    "deep-yaml-nesting": ("potential_energy", "[" * 10000 + "]" * 10000),
    "python-object-tag": ("potential_energy", "!!python/object/apply:os.system ['touch {sentinel}']"),
    "python-name-tag": ("potential_energy", "!!python/name:os.system"),
    "custom-tag": ("potential_energy", "!expr l"),
    "hostile-key": ("inputs", "\n  \"__import__('os').system('touch {sentinel}')\": {{unit: N}}"),
    "huge-integer": ("potential_energy", "1" * 6000),
}


def _hostile_files(tmp_path, sentinel) -> dict[str, bytes]:
    files = {}
    base = CRANE.read_text(encoding="utf-8")
    for kind, (key, value) in HOSTILE.items():
        lines = base.splitlines()
        start = next(i for i, line in enumerate(lines) if line.startswith(f"{key}:"))
        end = start + 1
        while end < len(lines) and lines[end].startswith(" "):
            end += 1
        lines[start:end] = [f"{key}: {value.format(sentinel=sentinel)}"]
        files[kind] = "\n".join(lines).encode("utf-8")
    files["billion-laughs"] = _billion_laughs().encode("utf-8")
    files["non-utf8-bytes"] = base.replace("mT*xT_dot", "mT*xT_dot\xff", 1).encode("latin-1")
    files["utf16"] = base.encode("utf-16")
    return files


_CALLS: list = []
_IMPORT = builtins.__import__
_DANGEROUS_MODULES = {"os", "subprocess", "shutil", "socket", "pty", "ctypes", "importlib", "builtins", "pickle"}


def _record(name):
    def recorder(*args, **kwargs):
        _CALLS.append((name, args))
        raise RuntimeError(f"{name} called")

    return recorder


def _import_recording_dangerous_modules(name, *args, **kwargs):
    if name.split(".")[0] in _DANGEROUS_MODULES:
        _CALLS.append(("import", name))
    return _IMPORT(name, *args, **kwargs)


def _sympify_recording_text(original):
    def sympify(value, *args, **kwargs):
        if isinstance(value, str):
            _CALLS.append(("sympify", value))
        return original(value, *args, **kwargs)

    return sympify


@pytest.fixture(scope="module")
def hostile_files(tmp_path_factory):
    directory = tmp_path_factory.mktemp("hostile")
    sentinel = directory / "sentinel"
    paths = {}
    for kind, data in _hostile_files(directory, sentinel).items():
        paths[kind] = directory / f"{kind}.yaml"
        paths[kind].write_bytes(data)
    return paths, sentinel


@pytest.mark.parametrize("kind", [*HOSTILE, "billion-laughs", "non-utf8-bytes", "utf16"])
def test_hostile_files_are_refused_and_run_nothing(hostile_files, kind):
    paths, sentinel = hostile_files
    _CALLS.clear()
    with (
        mock.patch.object(builtins, "eval", _record("eval")),
        mock.patch.object(builtins, "exec", _record("exec")),
        mock.patch.object(builtins, "compile", _record("compile")),
        mock.patch.object(os, "system", _record("os.system")),
        mock.patch.object(os, "popen", _record("os.popen")),
        mock.patch.object(subprocess, "Popen", _record("Popen")),
        mock.patch.object(builtins, "__import__", _import_recording_dangerous_modules),
        mock.patch.object(sympy.parsing.sympy_parser, "parse_expr", _record("parse_expr")),
        mock.patch.object(sp, "sympify", _sympify_recording_text(sp.sympify)),
        pytest.raises(ModelFileError) as error,
    ):
        load_model_file(paths[kind])
    assert _CALLS == []
    assert not sentinel.exists()
    assert str(error.value).startswith(str(paths[kind]))  # the message names the file
    assert "line " in str(error.value) or kind in ("utf16",), str(error.value)


def test_the_refusals_say_what_was_refused(hostile_files):
    paths, _ = hostile_files
    expected = {
        "billion-laughs": r"line 2: the alias \*a0 is not allowed",
        "python-object-tag": r"the YAML tag tag:yaml.org,2002:python/object/apply:os.system is not allowed",
        "deep-yaml-nesting": r"nested deeper than 50 levels",
        "deep-expression-nesting": r"nesting deeper than 100 levels",
        "very-long-expression": r"the expression is 10001 characters long; at most 10000 are read",
        "non-utf8-bytes": rf"line {_line_of(CRANE.read_text(encoding='utf-8'), 'mT*xT_dot')}: the byte b'\\xff' at offset \d+ is not UTF-8",  # noqa: E501
        "huge-exponent": r"key 'potential_energy'.*(too large|bits)",
        "attribute-access": r"attribute access and methods are not expressions",
        "hostile-key": r"is not a usable name",
    }
    for kind, pattern in expected.items():
        with pytest.raises(ModelFileError, match=pattern):
            load_model_file(paths[kind])


def test_the_recorders_see_what_they_guard():
    """The probes of the test above are not blind: a call of eval, sympify on text or an import of os is seen."""
    _CALLS.clear()
    with mock.patch.object(builtins, "eval", _record("eval")), pytest.raises(RuntimeError):
        eval("1")  # noqa: S307
    with (
        mock.patch.object(builtins, "__import__", _import_recording_dangerous_modules),
        mock.patch.object(sp, "sympify", _sympify_recording_text(sp.sympify)),
    ):
        __import__("os")
        sp.sympify("x + 1")
    assert [call[0] for call in _CALLS] == ["eval", "import", "sympify"]


def test_the_loader_refuses_aliases_before_expanding_them():
    # PyYAML's own safe_load would build the 10^9-element structure; the model-file reader stops at the first alias.
    from servocon.models.files.reader import parse_file_text

    with pytest.raises(ModelFileError, match="alias"):
        parse_file_text("x.yaml", _billion_laughs())
    assert yaml.safe_load("a: &x [1]\nb: *x\n") == {"a": [1], "b": [1]}  # plain YAML would accept it


def test_importing_servocon_imports_no_yaml_pydantic_or_mechanics():
    code = (
        "import sys, servocon; servocon.load('two-mass');"
        "print(sorted(m for m in ('yaml', 'pydantic', 'sympy.physics.mechanics', 'servocon.models.files.problem') "
        "if m in sys.modules))"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    output = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert output.stdout.strip() == "[]"


def test_files_are_read_once_per_content(tmp_path):
    path = _write(tmp_path, CRANE.read_text(encoding="utf-8"))
    first = load_model_file(path)
    assert load_model_file(path) is first  # the same text: the same problem, with its compiled functions
    path.write_text(_crane_with("value: 100,", "value: 120,"), encoding="utf-8")
    assert load_model_file(path).parameters["mL"] == 120.0  # a changed file is read again
    assert math.isclose(servocon.load(str(path), mL=80.0).parameters["mL"], 80.0)


@pytest.mark.parametrize(
    ("name", "data", "pattern"),
    [
        ("empty.yaml", b"# nothing\n", r"empty\.yaml: the file is empty"),
        ("list.yaml", b"- a\n- b\n", r"list\.yaml: a model file is a mapping of keys, got list"),
        (
            "key.yaml",
            b"coordinates:\n  1: {unit: m}\n",
            r"key\.yaml, line 2: keys must be plain text, got '1', which YAML reads as int; write it in quotes",
        ),
        ("syntax.yaml", b"coordinates: [x\n", r"syntax\.yaml, line 2: not valid YAML"),
        ("syntax.toml", b"coordinates = [\n", r"syntax\.toml: not valid TOML"),
        ("big.yaml", b"#" * 1_000_001, r"big\.yaml: the file has 1000001 bytes; model files are read up to 1000000"),
    ],
)
def test_files_that_are_not_model_files_are_refused(tmp_path, name, data, pattern):
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(ModelFileError, match=pattern):
        load_model_file(path)


def test_only_model_file_suffixes_are_read_as_files(tmp_path):
    with pytest.raises(ModelFileError, match=r"model\.json: a model file must end in \.yaml, \.yml, \.toml"):
        load_model_file(tmp_path / "model.json")
    with pytest.raises(ModelError, match=r"Unknown model 'model\.json'.*or give the path of a model file ending in"):
        servocon.load("model.json")


def test_units_are_text_by_name():
    arguments = {"kinetic_energy": "x_dot**2/2", "potential_energy": "x**2/2", "input_forces": ["F", 0]}
    model = servocon.MechanicalModel.from_lagrangian(
        ["x", "y"], ["x_dot", "y_dot"], ["F"], units={"x": "m", "F": "N"}, **arguments
    )
    assert model.units == {"x": "m", "F": "N"}  # y is missing: its unit is unknown
    assert servocon.MechanicalModel.from_lagrangian(["x", "y"], ["x_dot", "y_dot"], ["F"], **arguments).units == {}
    with pytest.raises(ModelError, match=r"units must map names to unit text such as 'm' or 'N m', got 'x': 1"):
        servocon.MechanicalModel.from_lagrangian(["x", "y"], ["x_dot", "y_dot"], ["F"], units={"x": 1}, **arguments)


def test_the_example_in_the_docs_is_the_belt_drive_file(tmp_path):
    text = (ROOT / "docs" / "model-files.md").read_text(encoding="utf-8")
    example = text.split("```yaml\n", 1)[1].split("```", 1)[0]
    documented, shipped = load_model_file(_write(tmp_path, example)), servocon.load(str(BELT_DRIVE))
    for attribute in ("mass_matrix", "dynamic_forces", "applied_forces", "input_matrix", "units"):
        assert getattr(documented.model, attribute) == getattr(shipped.model, attribute), attribute
    assert documented.parameters == shipped.parameters
    assert repr(documented.trajectory) == repr(shipped.trajectory)


# -- TOML refuses what YAML refuses -----------------------------------------------------------------------------
TWO_MASS_YAML = """
name: two-mass
kinetic_energy: (m1*x1_dot**2 + m2*x2_dot**2)/2
potential_energy: c*(x2 - x1 - l0)**2/2
dissipation: d*(x2_dot - x1_dot)**2/2
coordinates:
  x1: {unit: m, nominal: 0}
  x2: {unit: m, nominal: 0.5}
parameters:
  m1: {value: 1.0, unit: kg, bounds: positive}
  m2: {value: 2.0, unit: kg, bounds: positive}
  c: {value: 10.0, unit: N/m, bounds: positive}
  d: {value: 0.0, unit: N s/m, bounds: nonnegative}
  l0: {value: 0.5, unit: m, bounds: nonnegative}
inputs:
  F: {unit: N}
generalized_forces:
  x1: F
outputs:
  s: {expression: x2, unit: m}
trajectory:
  start: [0.5]
  end: [3.0]
  duration: 6
  smoothness: 4
solve:
  formulation: projection
  t_end: 10
"""

# Each refusal of the YAML path and its TOML twin: (id, YAML edit, TOML edit, what both messages say).  An edit
# is (old, new) on TWO_MASS_YAML / TWO_MASS_TOML; None stands for the whole text given as new.  YAML's aliases
# and tags have no TOML twin (TOML has neither), and a TOML document is always a table.
TWINS = [
    ("syntax", ("  start: [0.5]", "  start: [0.5"), ("start = [0.5]", "start = [0.5"), r"not valid (YAML|TOML)"),
    ("duplicate-key", ("  x1: F", "  x1: F\n  x1: F"), ('x1 = "F"', 'x1 = "F"\nx1 = "F"'), r"appears twice|Cannot overwrite"),  # noqa: E501
    ("number-as-key", ("  F: {unit: N}", "  '1': {unit: N}"), ('F = {unit = "N"}', '1 = {unit = "N"}'), r"key 'inputs\.1': '1' is not a usable name"),  # noqa: E501
    ("nested-60", ("  start: [0.5]", "  start: " + "[" * 60 + "]" * 60), ("start = [0.5]", "start = " + "[" * 60 + "]" * 60), r"nested (deeper than 50|too deeply)"),  # noqa: E501
    ("nested-10000", ("  start: [0.5]", "  start: " + "[" * 10_000 + "]" * 10_000), ("start = [0.5]", "start = " + "[" * 10_000 + "]" * 10_000), r"nested (deeper than 50|too deeply)"),  # noqa: E501
    ("inline-tables-10000", ("  F: {unit: N}", "  F: " + "{a: " * 10_000 + "1" + "}" * 10_000), ('F = {unit = "N"}', "F = " + "{a = " * 10_000 + "1" + "}" * 10_000), r"nested (deeper than 50|too deeply)"),  # noqa: E501
    ("integer-41-digits", ("  duration: 6", "  duration: " + "1" * 41), ("duration = 6", "duration = " + "1" * 41), r"an integer of 41 characters"),  # noqa: E501
    ("integer-6000-digits", ("  duration: 6", "  duration: " + "1" * 6000), ("duration = 6", "duration = " + "1" * 6000), r"integer"),  # noqa: E501
    ("nan-parameter", ("value: 1.0, unit: kg", "value: .nan, unit: kg"), ('value = 1.0, unit = "kg"', 'value = nan, unit = "kg"'), r"key 'parameters\.m1': the expression = nan is not a finite number"),  # noqa: E501
    ("inf-duration", ("  duration: 6", "  duration: .inf"), ("duration = 6", "duration = inf"), r"key 'trajectory\.duration': the expression = inf is not a finite number"),  # noqa: E501
    ("nan-start", ("  start: [0.5]", "  start: [.nan]"), ("start = [0.5]", "start = [nan]"), r"key 'trajectory\.start\.0': the expression = nan"),  # noqa: E501
    ("nan-bound", ("bounds: positive}", "bounds: {low: .nan}}"), ('bounds = "positive"}', "bounds = {low = nan}}"), r"key 'parameters\.m1\.bounds': the bounds are empty"),  # noqa: E501
    ("date-as-number", ("  duration: 6", "  duration: 2001-12-14"), ("duration = 6", "duration = 2001-12-14"), r"key 'trajectory\.duration': input should be a valid string"),  # noqa: E501
    ("boolean-as-number", ("  duration: 6", "  duration: true"), ("duration = 6", "duration = true"), r"key 'trajectory\.duration': input should be a valid string"),  # noqa: E501
    ("unknown-key", ("  smoothness: 4", "  smoothnes: 4"), ("smoothness = 4", "smoothnes = 4"), r"key 'trajectory\.smoothnes': unknown key"),  # noqa: E501
    ("missing-key", ("kinetic_energy: (m1*x1_dot**2 + m2*x2_dot**2)/2\n", ""), ('kinetic_energy = "(m1*x1_dot**2 + m2*x2_dot**2)/2"\n', ""), r"the key 'kinetic_energy' is missing"),  # noqa: E501
    ("undeclared-name", ("c*(x2 - x1 - l0)**2/2", "c*(x2 - x1 - l0)**2/2 + omega"), ("c*(x2 - x1 - l0)**2/2", "c*(x2 - x1 - l0)**2/2 + omega"), r"key 'potential_energy': the expression: unknown name 'omega'"),  # noqa: E501
    ("code-in-expression", ("  x1: F", "  x1: \"__import__('os').system('true')\""), ('x1 = "F"', "x1 = \"__import__('os').system('true')\""), r"key 'generalized_forces\.x1'"),  # noqa: E501
    ("huge-exponent", ("c*(x2 - x1 - l0)**2/2", "9**9**9**9"), ("c*(x2 - x1 - l0)**2/2", "9**9**9**9"), r"key 'potential_energy'.*too large"),  # noqa: E501
    ("name-collision", ("  F: {unit: N}", "  x1_dot: {unit: N}"), ('F = {unit = "N"}', 'x1_dot = {unit = "N"}'), r"the name 'x1_dot' is also declared at coordinates\.x1"),  # noqa: E501
    ("bad-bound", ("bounds: positive}", "bounds: big}"), ('bounds = "positive"}', 'bounds = "big"}'), r"key 'parameters\.m1\.bounds': input should be 'positive'"),  # noqa: E501
    ("smoothness-0", ("  smoothness: 4", "  smoothness: 0"), ("smoothness = 4", "smoothness = 0"), r"key 'trajectory': smoothness must be a positive integer"),  # noqa: E501
    ("empty", (None, "# nothing\n"), (None, "# nothing\n"), r"the file is empty|the key 'coordinates' is missing"),  # noqa: E501
]  # fmt: skip


def _edited(text: str, edit: tuple) -> str:
    old, new = edit
    if old is None:
        return new
    assert old in text, old
    return text.replace(old, new, 1)


def test_the_two_mass_yaml_twin_is_the_toml_file(tmp_path):
    (tmp_path / "m.yaml").write_text(TWO_MASS_YAML, encoding="utf-8")
    (tmp_path / "m.toml").write_text(TWO_MASS_TOML, encoding="utf-8")
    assert read_model_file(tmp_path / "m.yaml") == read_model_file(tmp_path / "m.toml")


@pytest.mark.parametrize(("yaml_edit", "toml_edit", "pattern"), [t[1:] for t in TWINS], ids=[t[0] for t in TWINS])
def test_toml_refuses_what_yaml_refuses(tmp_path, yaml_edit, toml_edit, pattern):
    for suffix, base, edit in (("yaml", TWO_MASS_YAML, yaml_edit), ("toml", TWO_MASS_TOML, toml_edit)):
        path = tmp_path / f"model.{suffix}"
        path.write_text(_edited(base, edit), encoding="utf-8")
        with pytest.raises(ModelFileError, match=pattern) as error:
            load_model_file(path)
        assert str(error.value).startswith(str(path))  # the message names the file


# -- only regular files are read, and the cap binds the bytes read ------------------------------------------------
def _not_regular_files(tmp_path) -> dict[str, Path]:
    """A link to /dev/zero (endless bytes, stat says 0), a named pipe, a directory and a link to /dev/null."""
    paths = {"link-to-dev-zero": tmp_path / "zero.yaml", "fifo": tmp_path / "pipe.yaml"}
    paths["link-to-dev-zero"].symlink_to("/dev/zero")
    os.mkfifo(paths["fifo"])
    paths["directory"] = tmp_path / "folder.toml"
    paths["directory"].mkdir()
    paths["link-to-dev-null"] = tmp_path / "null.toml"
    paths["link-to-dev-null"].symlink_to("/dev/null")
    return paths


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="named pipes are a POSIX feature")
def test_files_that_are_not_regular_are_refused_before_reading(tmp_path):
    import threading

    kinds = {
        "link-to-dev-zero": "a character device",
        "fifo": r"a named pipe \(FIFO\)",
        "directory": "a directory",
        "link-to-dev-null": "a character device",
    }
    outcome: dict[str, BaseException] = {}

    def load_each():
        for kind, path in _not_regular_files(tmp_path).items():
            try:
                load_model_file(path)
            except BaseException as exc:  # noqa: BLE001 - recorded and checked below
                outcome[kind] = exc

    # In a thread: a reader that blocks on the pipe would hang the test; it is released below and the test fails.
    reader = threading.Thread(target=load_each, daemon=True)
    reader.start()
    reader.join(timeout=60)  # generous: the refusals read nothing; only a blocked open of the pipe takes longer
    if reader.is_alive():
        os.close(os.open(tmp_path / "pipe.yaml", os.O_WRONLY | os.O_NONBLOCK))
        pytest.fail("reading a named pipe blocked")
    for kind, pattern in kinds.items():
        assert isinstance(outcome[kind], ModelFileError), (kind, outcome[kind])
        assert re.search(rf"the model file is {pattern}, not a regular file", str(outcome[kind])), outcome[kind]


@pytest.mark.skipif(not Path("/proc/self/maps").is_file(), reason="needs Linux's /proc")
def test_the_cap_binds_the_bytes_read_not_the_reported_size(tmp_path):
    from servocon.files.reading import read_regular_file

    # /proc files are regular and report 0 bytes, while a read returns their content (many lines for maps).
    assert os.stat("/proc/self/maps").st_size == 0
    with pytest.raises(ModelFileError, match=r"holds more than 100 bytes \(though the file system reports 0\)"):
        read_regular_file("/proc/self/maps", 100, "model file", ModelFileError)
    assert len(read_regular_file("/proc/self/maps", 10**7, "model file", ModelFileError)) > 100


def test_the_servocon_command_refuses_a_named_pipe_with_the_model_file_code(tmp_path):
    if not hasattr(os, "mkfifo"):
        pytest.skip("named pipes are a POSIX feature")
    pipe = tmp_path / "model.yaml"
    os.mkfifo(pipe)
    result = subprocess.run(
        [sys.executable, "-m", "servocon.cli", "analyze", str(pipe)], capture_output=True, text=True, timeout=120
    )  # the timeout only ends a blocked reader; the refusal reads nothing
    assert result.returncode == 13, result.stderr
    assert "is a named pipe (FIFO), not a regular file" in result.stderr
