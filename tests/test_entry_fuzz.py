"""Property-based fuzzing of the entry points that read user files: model files (YAML and TOML text), URDF
attribute values, and ``servocon show`` on random bytes, CSV and JSON.

Each entry point runs its examples in one child process under an address-space limit (RLIMIT_AS) and a CPU-time
limit, so that a regression that allocates without bound or loops ends in a failed test, not a stuck machine.
In the child, every example must end in success or a servocon error (for ``servocon show``: an exit code of
servocon's, never 70, "a bug in servocon"), and leave no file behind.  Examples are derandomized, as the other
property suites are in CI: a failure is a change in servocon, never a new draw.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_AS is enforced on Linux")

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = 200
# 2 GiB of address space: servocon, numpy, sympy and CasADi loaded take a few hundred MiB; a runaway read of
# /dev/zero or an expansion of entities would pass it within a second.
ADDRESS_SPACE_BYTES = 2 << 30
# CPU seconds of one child: generous against the few seconds its examples need; only a loop reaches it.
CPU_SECONDS = 240

PRELUDE = """
import os, resource, sys, tempfile
from pathlib import Path
resource.setrlimit(resource.RLIMIT_AS, ({address_space}, {address_space}))
resource.setrlimit(resource.RLIMIT_CPU, ({cpu}, {cpu}))
sys.path.insert(0, {tests!r})
from hypothesis import HealthCheck, given, settings, strategies as st
from servocon.exceptions import ServoconError
FUZZ = settings(max_examples={examples}, deadline=None, derandomize=True, database=None,
                suppress_health_check=list(HealthCheck))
WORK = Path(tempfile.mkdtemp(prefix="fuzz-"))
count = 0

def left_behind(expected):
    return sorted(set(os.listdir(WORK)) - set(expected))
"""

# Text that model-file and URDF parsers treat specially, mixed with ordinary characters.
ALPHABET = "st.characters(codec='utf-8', exclude_characters='\\x00') | st.sampled_from(list('[]{{}}:&*!|>#-.,=\\'\"\\n\\t \\\\eE+0123456789'))"  # noqa: E501

MODEL_FILES = f"""
from test_model_files import TWO_MASS_TOML, TWO_MASS_YAML
from test_model_files_constraints import CONSTRAINED_YAML
from servocon.models.files.problem import load_model_file
SPECIAL = ["nan", ".nan", "inf", "-.inf", "1e400", "1" * 60, "[" * 80, "{{a: " * 80, "*a", "&a x", "!!binary",
           "__import__('os')", "9**9**9**9", "x1_dot", "true", "2001-12-14", "'", '"', "", "\\\\"]

@FUZZ
@given(st.sampled_from(["yaml", "toml", "constrained"]), st.data())
def case(kind, data):
    global count
    base = {{"yaml": TWO_MASS_YAML, "toml": TWO_MASS_TOML, "constrained": CONSTRAINED_YAML}}[kind]
    kind = "toml" if kind == "toml" else "yaml"
    lines = base.splitlines()
    index = data.draw(st.integers(0, len(lines) - 1))
    line = lines[index]
    cut = data.draw(st.integers(0, len(line)))
    value = data.draw(st.sampled_from(SPECIAL) | st.text({ALPHABET}, max_size=30))
    lines[index] = line[:cut] + value + line[cut + data.draw(st.integers(0, 10)):]
    path = WORK / f"model.{{kind}}"
    path.write_text("\\n".join(lines), encoding="utf-8")
    try:
        load_model_file(path)
    except ServoconError:
        pass
    assert left_behind([path.name]) == [], left_behind([path.name])
    path.unlink()
    count += 1

case()
print(f"examples: {{count}}")
"""

URDF = f"""
import re, warnings
from servocon.models.urdf.tree import read_tree
from servocon.models.urdf import from_urdf
ACROBOT = Path({str(ROOT / "examples" / "robots" / "acrobot.urdf")!r}).read_text()
# The acrobot with its elbow mimicking the shoulder: the <mimic> attributes (joint, multiplier, offset) fuzzed too.
MIMIC = ACROBOT.replace('<axis xyz="0 1 0"/>\\n  </joint>\\n  <joint name="tip_joint"',
                        '<axis xyz="0 1 0"/><mimic joint="shoulder" multiplier="0.5" offset="0.1"/>\\n  </joint>\\n'
                        '  <joint name="tip_joint"', 1)
assert MIMIC != ACROBOT
ROBOTS = {{"acrobot": (ACROBOT, "elbow"), "mimic": (MIMIC, "shoulder")}}
ATTRIBUTES = [(name, m.start(1), m.end(1)) for name, (text, _) in ROBOTS.items()
              for m in re.finditer(r'(?:xyz|rpy|value|i[xyz]{{2}}|joint|multiplier|offset)="([^"]*)"', text)]
SPECIAL = ["nan", "inf", "-inf", "1e308 1e308 1e308", "-1", "0", "1e-300", "1 2", "1 2 3 4", "0x10", "&e;", "",
           "1_0", "  3  ", "-0.5 1 1"]
warnings.simplefilter("ignore")

@FUZZ
@given(st.data())
def case(data):
    global count
    robot, start, end = data.draw(st.sampled_from(ATTRIBUTES))
    text, actuated = ROBOTS[robot]
    numbers = st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=4).map(
        lambda xs: " ".join(repr(x) for x in xs))
    value = data.draw(st.sampled_from(SPECIAL) | numbers | st.text({ALPHABET}, max_size=12))
    value = value.replace("<", "&lt;").replace('"', "&quot;")
    path = WORK / "robot.urdf"
    path.write_text(text[:start] + value + text[end:], encoding="utf-8")
    try:
        read_tree(path)
        if data.draw(st.integers(0, 9)) == 0:  # the whole build, for a tenth of the trees that pass
            from_urdf(path, actuated=[actuated])
    except ServoconError:
        pass
    assert left_behind([path.name]) == [], left_behind([path.name])
    count += 1

case()
print(f"examples: {{count}}")
"""

SHOW = f"""
import json
from typer.testing import CliRunner
from servocon.cli.app import app
runner = CliRunner()
FORMATS = [".csv", ".mat", ".nc", ".parquet"]
HEADERS = {{".mat": b"MATLAB 5.0 MAT-file" + b" " * 97 + b"\\x00\\x01IM", ".nc": b"CDF\\x01", ".parquet": b"PAR1"}}
cell = st.sampled_from(["0", "1.5", "nan", "inf", "-", "", "1e999", "x", "#", "1,2", " "])
cell = cell | st.text({ALPHABET}, max_size=5)
csv_text = st.lists(st.lists(cell, min_size=1, max_size=4).map(",".join), min_size=0, max_size=6).map("\\n".join)
def nested(inner):
    return st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3)
json_value = st.recursive(st.none() | st.booleans() | st.floats() | st.text(max_size=5), nested, max_leaves=8)
sidecar = st.none() | json_value.map(json.dumps) | st.sampled_from(["{{", "[" * 5000, '{{"units": [1]}}',
                                                                    '{{"units": {{"t": 1}}}}', '{{"provenance": 3}}'])

@FUZZ
@given(st.sampled_from(FORMATS), st.data())
def case(suffix, data):
    global count
    for name in os.listdir(WORK):  # an earlier example that failed may have left its files
        (WORK / name).unlink()
    path = WORK / f"table{{suffix}}"
    expected = [path.name]
    if suffix == ".csv":
        path.write_text(data.draw(csv_text), encoding="utf-8")
        side = data.draw(sidecar)
        if side is not None:
            (WORK / "table.csv.json").write_text(side, encoding="utf-8")
            expected.append("table.csv.json")
    else:
        head = HEADERS[suffix] if data.draw(st.booleans()) else b""
        path.write_bytes(head + data.draw(st.binary(max_size=300)) + (b"PAR1" if suffix == ".parquet" else b""))
    shown = runner.invoke(app, ["show", str(path)])
    assert shown.exit_code != 70 and not isinstance(shown.exception, AssertionError), (shown.exit_code, shown.output)
    assert shown.exit_code == 0 or shown.stderr.splitlines()[-1].startswith("servocon: error:"), shown.output
    assert left_behind(expected) == [], left_behind(expected)
    for name in expected:
        (WORK / name).unlink()
    count += 1

case()
print(f"examples: {{count}}")
"""


def _run_child(body: str) -> subprocess.CompletedProcess:
    prelude = PRELUDE.format(
        address_space=ADDRESS_SPACE_BYTES, cpu=CPU_SECONDS, tests=str(ROOT / "tests"), examples=EXAMPLES
    )
    environment = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(prelude) + textwrap.dedent(body)],
        capture_output=True,
        text=True,
        env=environment,
        timeout=2 * CPU_SECONDS,  # wall clock: the CPU limit ends a loop; this ends a child that blocks
    )


def _assert_all_examples_passed(child: subprocess.CompletedProcess) -> None:
    assert child.returncode == 0, child.stderr[-4000:]
    assert f"examples: {EXAMPLES}" in child.stdout, child.stdout


def test_model_files_in_yaml_and_toml_give_servocon_errors_only():
    _assert_all_examples_passed(_run_child(MODEL_FILES))


@pytest.mark.skipif(importlib.util.find_spec("yourdfpy") is None, reason="needs servocon[robotics]")
def test_urdf_attribute_values_give_servocon_errors_only():
    _assert_all_examples_passed(_run_child(URDF))


def test_servocon_show_on_random_files_gives_servocon_exit_codes_only():
    _assert_all_examples_passed(_run_child(SHOW))


def test_the_child_sees_its_limits():
    """The limits bind: a child that allocates 4 GiB fails with MemoryError, as a runaway read would."""
    child = _run_child("bytearray(4 << 30)\n")
    assert child.returncode != 0 and "MemoryError" in child.stderr


@pytest.mark.parametrize(
    ("name", "content", "pattern"),
    [
        ("t.csv", b"t,x\n0,1\n1,zwei\n", r"t\.csv: not a CSV table of numbers: ValueError"),
        ("t.csv", b"t,x\n0,1,2\n", r"t\.csv: the table names 2 columns but holds values of shape \(1, 3\)"),
        ("t.csv", b"t,x\n\xff\n", r"t\.csv, line 2: the byte at offset 4 is not UTF-8"),
        ("t.mat", b"MATLAB 5.0 MAT-file" + b" " * 97 + b"\x00\x01IM" + b"\x07" * 20, r"t\.mat: not a MATLAB 5 file"),
        ("t.nc", b"CDF\x01garbage", r"t\.nc: not a netCDF file"),
        ("t.parquet", b"PAR1garbagePAR1", r"t\.parquet: not a Parquet file"),
    ],
    ids=["csv-text-cell", "csv-ragged", "csv-not-utf8", "mat-garbage", "netcdf-garbage", "parquet-garbage"],
)
def test_show_refuses_malformed_tables_with_the_result_file_code(tmp_path, name, content, pattern):
    import re

    from typer.testing import CliRunner

    from servocon.cli.app import app

    path = tmp_path / name
    path.write_bytes(content)
    shown = CliRunner().invoke(app, ["show", str(path)])
    assert shown.exit_code == 14, shown.output
    assert re.search(pattern, shown.stderr), shown.stderr


def test_show_refuses_bad_sidecars_and_files_that_are_not_regular(tmp_path):
    from typer.testing import CliRunner

    from servocon.cli.app import app

    runner = CliRunner()
    table = tmp_path / "t.csv"
    table.write_text("t,x\n0,1\n", encoding="utf-8")
    for sidecar, message in (
        ("[" * 100_000, "nested too deeply"),  # json's recursion: a RecursionError before
        ('{"units": [1, 2]}', "'units' and 'provenance' must be JSON objects"),
        ('["a"]', "must be a JSON object, got list"),
    ):
        (tmp_path / "t.csv.json").write_text(sidecar, encoding="utf-8")
        shown = runner.invoke(app, ["show", str(table)])
        assert shown.exit_code == 14 and message in shown.stderr, shown.output
    (tmp_path / "t.csv.json").unlink()
    (tmp_path / "zero.csv").symlink_to("/dev/zero")
    os.mkfifo(tmp_path / "pipe.csv")
    for name, kind in (("zero.csv", "a character device"), ("pipe.csv", "a named pipe (FIFO)")):
        shown = runner.invoke(app, ["show", str(tmp_path / name)])
        assert shown.exit_code == 14 and f"the result table is {kind}, not a regular file" in shown.stderr
    assert sorted(os.listdir(tmp_path)) == ["pipe.csv", "t.csv", "zero.csv"]  # nothing written
