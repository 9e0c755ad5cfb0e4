"""Property-based fuzzing of the entry points that take options rather than files: sweep grids and metric names
(``servocon.sweep`` and ``servocon sweep``), the options of ``servocon.track`` and ``servocon.Plant``, and output
paths (``--out`` and ``--plot`` of ``servocon solve``, ``Result.save``).

The pattern of tests/test_entry_fuzz.py: each entry point runs its examples in one child process under an
address-space limit and a CPU-time limit; every example ends in success or a servocon error (on the command
line: exit 0 or a servocon error line, never 70), and leaves no file behind but the one it was asked to write.
The examples are derandomized.  They are kept cheap: the two-mass chain at a coarse step (one compile per child,
then milliseconds per run), short runs, and most drawn requests are refused before any work.
"""

from __future__ import annotations

import sys

import pytest

from test_entry_fuzz import EXAMPLES, _assert_all_examples_passed, _run_child

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_AS is enforced on Linux")

# Values that option checks treat specially, for any numeric option.
COMMON = """
import warnings
import numpy as np
import servocon
warnings.simplefilter("ignore")
TWO = servocon.load("two-mass")
FEEDFORWARD = TWO.solve(method="euler", dt=0.02, t_end=0.2)
ODD = [float("nan"), float("inf"), -float("inf"), -1.0, 0.0, 1e-300, 1e300, 10**400, True, None, "1", b"1", 1j,
       [1.0], {"a": 1}, np.array(1.0), np.ones((2, 2)), np.float32(2.0), object()]
odd = st.sampled_from(ODD)
number = st.floats(allow_nan=True, allow_infinity=True) | st.integers(-(10**6), 10**6) | odd
name = st.sampled_from(["m1", "m2", "c", "d", "l0", "tau", "start_s", "end_s", "zzz", "", " m2", "m2,", 1, None])

# What every example finds in its scratch folder: a directory, a dangling link and a named pipe where a file
# might be asked for.
FIXED = ["sub", "link.csv", "pipe.csv"]

def expected_only(expected):
    # Anything else in the scratch folder is a file left behind by servocon.
    return left_behind([*FIXED, *expected]) == []

def clean():
    import shutil
    for entry in os.listdir(WORK):
        path = WORK / entry
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
    (WORK / "sub").mkdir()
    os.symlink(WORK / "nowhere", WORK / "link.csv")
    os.mkfifo(WORK / "pipe.csv")
"""

SWEEP_API = (
    COMMON
    + """
values = st.lists(st.floats(0.5, 3.0) | number, min_size=0, max_size=3) | odd | st.just(range(10**7))
user = st.sampled_from([lambda r: 1.0, lambda r: float("nan"), lambda r: "text", lambda r: [1, 2], lambda r: 1 / 0])
metric = st.sampled_from(["peak", "final_error", "p", "index", "Y_start", "residual", "verified", "nope", "ok", 3,
                          None]) | user | st.dictionaries(st.sampled_from(["", "tension", "ok", "m2", "a,b", "x"]),
                                                          user | odd, max_size=2)
out = st.sampled_from([None, "table.csv", "table.parquet", "table.txt", "", "missing/table.csv", "sub", "pipe.csv",
                       "link.csv", 3, b"table.csv"])

@FUZZ
@given(st.data())
def case(data):
    global count
    clean()
    options = {}
    if data.draw(st.integers(0, 4)) == 0:
        options["samples"] = data.draw(st.dictionaries(name, st.tuples(number, number) | odd, max_size=2))
        options["count"] = data.draw(st.sampled_from([1, 3, 0, -1, 2.5, None, 10**7]))
        options["design"] = data.draw(st.sampled_from(["lhs", "random", "sobol", 1]))
        options["seed"] = data.draw(st.sampled_from([0, 1, -1, 2**70, "1"]))
    else:
        options["grid"] = data.draw(st.dictionaries(name, values, max_size=2) | odd)
    if data.draw(st.booleans()):
        options["metrics"] = data.draw(st.lists(metric, max_size=3) | metric)
    for option, choices in [("chunk_size", [1, 2, 128, 0, -1, 1.5, True]), ("workers", [None, 1, 0, -2, 1.5]),
                            ("verify", [False, True, "yes", 1]), ("duplicates", [False, True, 2])]:
        if data.draw(st.integers(0, 3)) == 0:
            options[option] = data.draw(st.sampled_from(choices))
    target = data.draw(out)
    options["out"] = str(WORK / target) if isinstance(target, str) and target else target
    if data.draw(st.integers(0, 3)) == 0:
        options[data.draw(st.sampled_from(["dt", "t_end", "formulation", "bogus"]))] = data.draw(number)
    options.setdefault("dt", 0.02)
    options.setdefault("t_end", 0.3)
    try:
        table = servocon.sweep(TWO, executor="serial", progress=False, method="euler", **options)
    except ServoconError:
        assert expected_only([]), left_behind(FIXED)
    else:
        # Each failed point names a servocon error (or, for a metric function, the user's own).
        for error in table["error"]:
            assert error == "" or error.split(":")[0] in SERVOCON_NAMES or "metric" in error, error
        written = [target] if isinstance(target, str) and target and target not in FIXED else []
        assert expected_only(written), left_behind(FIXED + written)
    count += 1

import servocon.exceptions as exceptions
SERVOCON_NAMES = {n for n in dir(exceptions) if isinstance(getattr(exceptions, n), type)}
case()
print(f"examples: {count}")
"""
)

CLI = """
from typer.testing import CliRunner
from servocon.cli.app import app
runner = CliRunner()

def invoke(arguments, expected):
    shown = runner.invoke(app, arguments)
    assert shown.exit_code != 70 and not isinstance(shown.exception, AssertionError), (arguments, shown.output)
    if shown.exit_code not in (0, 2):  # 2: a usage error, reported by click before servocon runs
        assert shown.stderr.splitlines()[-1].startswith("servocon: error:"), (arguments, shown.output)
    written = expected if shown.exit_code == 0 else []
    assert expected_only(written), (arguments, left_behind(FIXED + written))
"""

TEXT = "st.text(st.sampled_from(list('m2c=:,.-+e0123456789 nainf')), max_size=14)"

SWEEP_CLI = (
    COMMON
    + CLI
    + f"""
spec = st.builds(lambda n, a, b, k: f"{{n}}={{a}}:{{b}}{{k}}", name, st.sampled_from(["1", "2", "nan", "inf", "-1",
                 "1e400", "x", ""]), st.sampled_from(["1.5", "3", "1", "-inf", ""]), st.sampled_from([":2", ":1",
                 ":0", ":-1", ":1.5", ":10000000", ""])) | {TEXT}
paths = st.sampled_from(["table.csv", "table.parquet", "table.txt", "", "missing/t.csv", "sub", "pipe.csv"])
figures = st.sampled_from([None, "map.png", "map.svg", "map.xyz", "", "missing/map.png", "sub"])

@FUZZ
@given(st.data())
def case(data):
    global count
    clean()
    out = data.draw(paths)
    arguments = ["sweep", "two-mass", "--out", str(WORK / out) if out else "", "--dt", "0.02", "--t-end", "0.3",
                 "--no-progress"]
    for item in data.draw(st.lists(spec, min_size=0, max_size=2)):
        arguments += ["--grid", item]
    for item in data.draw(st.lists(st.sampled_from(["peak", "p", "nope", "verified", "", "Y_start"]), max_size=2)):
        arguments += ["--metric", item]
    figure = data.draw(figures)
    if figure is not None:
        arguments += ["--plot", str(WORK / figure) if figure else ""]
        if data.draw(st.booleans()):
            arguments += ["--plot-metric", data.draw(st.sampled_from(["peak_F", "p", "nope", "m2", "ok", ""]))]
    extra = data.draw(st.sampled_from([[], ["--samples", "2"], ["--samples", "0"], ["--workers", "0"],
                                       ["--workers", "1"], ["--seed", "-1"], ["--verify"], ["--set", "m1=-1"]]))
    arguments += extra
    written = [name for name in (out, figure) if name and "/" not in name and name not in FIXED]
    invoke(arguments, written)
    count += 1

case()
print(f"examples: {{count}}")
"""
)

TRACK = (
    COMMON
    + """
from servocon.tracking import BandLimitedNoise, Step
plant_fields = {
    "parameters": st.dictionaries(name, number, max_size=2) | odd,
    "offset": st.dictionaries(st.sampled_from(["s", "s_dot", "x1", "x2", "x2_dot", "zzz", ""]), number,
                              max_size=2) | odd,
    "disturbances": st.sampled_from([(), [Step(0.1, 0.1, "F")], (Step(1.0),), (Step(1.0, 0.0, "zzz"),),
                                     (BandLimitedNoise(0.1),), ("step",), "x", None]),
    "noise": number | st.dictionaries(st.sampled_from(["x1", "x2", "zzz"]), number, max_size=2),
    "seed": st.sampled_from([0, 1, -1, 2**70, 1.5, "1"]),
    "rtol": number, "atol": number,
    "method": st.sampled_from(["DOP853", "RK45", "Radau", "euler", "", 3]),
}
CONTROLLERS = ["feedforward", "flat-feedback", "state-feedback", "computed-input", "dae", "auto", "pid", "", None, 3]

@FUZZ
@given(st.data())
def case(data):
    global count
    clean()
    fields = {key: data.draw(strategy) for key, strategy in plant_fields.items() if data.draw(st.integers(0, 3)) == 0}
    try:
        plant = servocon.Plant(**fields)
    except ServoconError:
        plant = data.draw(st.sampled_from([None, {"m2": 2.2}, {"zzz": 1}, "plant", 3]))
    options = {"controller": data.draw(st.sampled_from(CONTROLLERS)), "plant": plant}
    feedback = data.draw(st.sampled_from(["bandwidth", "poles", "none", "both"]))
    if feedback in ("bandwidth", "both"):
        options["bandwidth"] = data.draw(st.sampled_from([5.0, 1e6, 0.0, -5.0]) | number)
    if feedback in ("poles", "both"):
        options["poles"] = data.draw(st.lists(st.sampled_from([-3.0, -4.0, -2 + 1j, 1.0, 0.0]) | number, max_size=5)
                                     | odd)
    for option, choices in [("integral", [False, True, "yes"]), ("rate", [None, 100.0, 0.0, -1.0, 1e9]),
                            ("feedforward", [None, FEEDFORWARD, "result"]), ("dt", [0.02, 0.0, -1.0, 1e9]),
                            ("progress", [False, "no"])]:
        if data.draw(st.integers(0, 3)) == 0:
            options[option] = data.draw(st.sampled_from(choices) | (number if option in ("rate", "dt") else odd))
    options.setdefault("dt", 0.02)
    options.setdefault("progress", False)
    # A short run: the few examples that pass every check cost a few samples each.
    options["t_end"] = data.draw(st.sampled_from([0.1, 0.2, 0.0, -1.0, 1e300]) | number)
    try:
        run = servocon.track(TWO, **options)
    except ServoconError:
        pass
    else:
        assert np.all(np.isfinite(run.q)) and np.all(np.isfinite(run.u)), "a run with non-finite values"
    assert expected_only([]), left_behind(FIXED)
    count += 1

case()
print(f"examples: {count}")
"""
)

OUTPUTS = (
    COMMON
    + CLI
    + f"""
RESULT = FEEDFORWARD
path_text = st.sampled_from(["r.csv", "r.mat", "r.nc", "r.parquet", "r.png", "r.svg", "r.txt", "r", "", " ",
                             "missing/r.csv", "sub", "sub/", "link.csv", "pipe.csv", "r.CSV", ".csv", "r.csv.json",
                             "a,b.csv", "r\\n.csv", "x" * 300 + ".csv"]) | {TEXT}.map(lambda s: s + ".csv")

@FUZZ
@given(st.data())
def case(data):
    global count
    clean()
    target = data.draw(path_text)
    where = str(WORK / target) if target.strip() else target
    sidecar = [target + ".json"] if target.lower().endswith(".csv") else []
    if data.draw(st.booleans()):
        try:
            RESULT.save(data.draw(st.sampled_from([where, Path(where), 3, None, where.encode()])))
            written = [target, *sidecar]
        except ServoconError:
            written = []
        assert expected_only(written), left_behind(FIXED + written)
    else:
        figure = data.draw(path_text)
        arguments = ["solve", "two-mass", "--method", "euler", "--dt", "0.02", "--t-end", "0.2", "--no-progress"]
        arguments += ["--out", where] if data.draw(st.booleans()) else []
        arguments += ["--plot", str(WORK / figure) if figure.strip() else figure] if data.draw(st.booleans()) else []
        outputs = [name for name in (target if "--out" in arguments else None,
                                     figure if "--plot" in arguments else None) if name]
        outputs += sidecar if "--out" in arguments else []
        invoke(arguments, [name for name in outputs if name.strip() and name not in FIXED])
    count += 1

case()
print(f"examples: {{count}}")
"""
)


def test_sweep_grids_metrics_and_options_give_servocon_errors_only():
    _assert_all_examples_passed(_run_child(SWEEP_API))


def test_servocon_sweep_on_random_grids_gives_servocon_exit_codes_only():
    _assert_all_examples_passed(_run_child(SWEEP_CLI))


def test_track_and_plant_options_give_servocon_errors_only():
    _assert_all_examples_passed(_run_child(TRACK))


def test_output_paths_give_servocon_errors_only():
    _assert_all_examples_passed(_run_child(OUTPUTS))


def test_the_examples_are_counted():
    """Each child runs EXAMPLES examples: a strategy that filtered most of them away would fail the count."""
    assert EXAMPLES >= 200


# -- what the fuzzing found, one by one (cheap: every request here is refused before any work) ------------------


@pytest.fixture(scope="module")
def two_mass():
    import servocon

    return servocon.load("two-mass")


def test_sweep_requests_the_fuzzing_found_are_refused_before_work(two_mass, tmp_path):
    import os

    import numpy as np

    import servocon
    from servocon.exceptions import OptionError, OutputPathError

    def sweep(**options):
        options.setdefault("grid", {"m2": [1.0]})
        return servocon.sweep(two_mass, executor="serial", progress=False, method="euler", dt=0.02, **options)

    os.mkfifo(tmp_path / "pipe.csv")
    with pytest.raises(OutputPathError, match="pipe"):  # the resume read blocked on the pipe before
        sweep(out=tmp_path / "pipe.csv")
    with pytest.raises(OutputPathError, match="does not exist"):  # was a FileNotFoundError of a scratch file
        sweep(out=tmp_path / "missing" / "table.csv")
    with pytest.raises(OptionError, match="file path"):
        sweep(out=3)
    with pytest.raises(OptionError, match="flat sequence"):  # a nested list was read in row order
        sweep(grid={"m2": [[1.0, 2.0]]})
    with pytest.raises(OptionError, match="named '<lambda>'"):  # pandas failed at the end of the sweep
        sweep(metrics=[lambda r: 1.0, lambda r: 2.0])
    for name in ("ok", "m2", "point"):
        with pytest.raises(OptionError, match=f"named '{name}'"):
            sweep(metrics={name: lambda r: 1.0})
    with pytest.raises(OptionError, match="CSV header"):
        sweep(metrics={"a,b": lambda r: 1.0})
    with pytest.raises(OptionError, match="empty"):
        sweep(metrics={" ": lambda r: 1.0})
    with pytest.raises(OptionError, match="verify must be True or False"):  # 'yes' was taken as True
        sweep(verify="yes")
    with pytest.raises(OptionError, match="workers"):
        sweep(workers=0)
    assert sorted(os.listdir(tmp_path)) == ["pipe.csv"]
    # A 0-d array is one value, as a plain number is.
    table = sweep(grid={"m2": np.array(1.5)}, metrics=["peak"], t_end=0.1)
    assert table["m2"].tolist() == [1.5] and table["ok"].all()


def test_track_poles_and_output_paths_the_fuzzing_found_are_refused(two_mass, tmp_path):
    import os

    import numpy as np

    import servocon
    from servocon.exceptions import OptionError, OutputPathError

    for poles in (np.array(-1.0), np.full((2, 2), -1.0), [[-1.0, -2.0]]):  # len() of a 0-d array failed
        with pytest.raises(OptionError, match="flat list"):
            servocon.track(two_mass, controller="flat-feedback", poles=poles, dt=0.02, t_end=0.1, progress=False)
    with pytest.raises(OptionError, match="finite"):  # an int beyond the double range overflowed
        servocon.track(two_mass, controller="flat-feedback", poles=[10**400], dt=0.02, t_end=0.1, progress=False)
    result = two_mass.solve(method="euler", dt=0.02, t_end=0.1)
    for path in (3, None, b"r.csv"):
        with pytest.raises(OptionError, match="file path"):
            result.save(path)
    with pytest.raises(OutputPathError, match="does not exist"):
        result.save(tmp_path / "missing" / "r.csv")
    with pytest.raises(OutputPathError, match="too long"):  # an OSError of os.stat before
        result.save(tmp_path / ("x" * 300 + ".csv"))
    assert os.listdir(tmp_path) == []
