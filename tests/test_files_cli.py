"""Nothing half-written, and one line with a distinct exit code for every failure of the `servocon` command."""

import os
import signal
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from typer.testing import CliRunner

import servocon.exceptions as exc
import servocon.models
from servocon import MechanicalModel, RestToRest, ServoConstraintProblem
from servocon.cli.app import app
from servocon.cli.errors import EXIT_BUG, EXIT_CODES, EXIT_CODES_HELP, exit_code
from servocon.files.atomic import write_csv
from servocon.files.output_paths import check_output_path, figure_suffixes

runner = CliRunner()
LOAD = servocon.models.load  # the real loader, for tests that monkeypatch servocon.models.load
SRC = str(Path(__file__).resolve().parents[1] / "src")
PREVIOUS = b"t,x\n0,1\n"  # the content a failed write must leave in place, byte for byte
CHILD_TIMEOUT = 60  # seconds; a child blocked forever would otherwise hang the suite


# -- signals during a write ----------------------------------------------------------------------------

# The child writes through servocon's atomic writer with its row writer replaced by one that puts a partial
# row into the temporary file, says "writing" and then blocks on its stdin: the signal arrives mid-write for
# certain.  argv: target path, SIGINT disposition ("python" handler, "default", "ignore"), entry ("io", "cli").
CHILD = r"""
import signal, sys
import numpy as np
target, disposition, entry = sys.argv[1:4]
sigint = {"python": signal.default_int_handler, "default": signal.SIG_DFL, "ignore": signal.SIG_IGN}[disposition]
signal.signal(signal.SIGINT, sigint)
if disposition == "ignore":
    signal.signal(signal.SIGTERM, signal.SIG_IGN)

def blocking_rows(fh, table):
    fh.write("0.5,")
    fh.flush()
    print("writing", flush=True)
    sys.stdin.readline()  # the parent's signal arrives here
    fh.write("1\n")

import servocon.files.atomic
servocon.files.atomic._write_rows = blocking_rows
if entry == "export-c":  # block after CasADi has written the C files into the scratch directory
    import casadi as ca
    generate = ca.CodeGenerator.generate

    def blocking_generate(self, prefix):
        generate(self, prefix)
        print("writing", flush=True)
        sys.stdin.readline()

    ca.CodeGenerator.generate = blocking_generate
    from servocon.cli.app import main
    sys.argv = ["servocon", "export-c", "two-mass", "-o", target]
    main()
elif entry == "io":
    from servocon.files.atomic import write_csv
    write_csv(target, ["t", "x"], np.zeros((1, 2)))
else:
    from servocon.cli.app import main
    sys.argv = ["servocon", "solve", "two-mass", "--dt", "0.01", "--no-progress", "--out", target]
    main()
print("finished", flush=True)
"""


def start_blocked_writer(target: Path, disposition: str, entry: str = "io") -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": SRC}
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(target), disposition, entry],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    line = child.stdout.readline()
    assert line == "writing\n", (line, child.stderr.read() if child.poll() is not None else "")
    return child


def temporaries(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("."))


@pytest.mark.parametrize(
    ("signum", "disposition", "status"),
    [
        (signal.SIGTERM, "python", -signal.SIGTERM),  # default SIGTERM: the process dies of it, after cleanup
        (signal.SIGINT, "python", -signal.SIGINT),  # KeyboardInterrupt; an uncaught one ends Python by SIGINT
        (signal.SIGINT, "default", -signal.SIGINT),  # SIG_DFL: cleaned up, then killed by the re-raised signal
    ],
)
def test_signal_mid_write_leaves_no_temporary_and_keeps_previous_file(tmp_path, signum, disposition, status):
    target = tmp_path / "result.csv"
    target.write_bytes(PREVIOUS)
    child = start_blocked_writer(target, disposition)
    assert len(temporaries(tmp_path)) == 1  # the write is really in progress: its temporary file exists
    child.send_signal(signum)
    child.communicate(timeout=CHILD_TIMEOUT)
    assert child.returncode == status
    assert temporaries(tmp_path) == []
    assert target.read_bytes() == PREVIOUS


def test_ignored_signals_stay_ignored_and_the_write_completes(tmp_path):
    target = tmp_path / "result.csv"
    target.write_bytes(PREVIOUS)
    child = start_blocked_writer(target, "ignore")
    child.send_signal(signal.SIGTERM)
    child.send_signal(signal.SIGINT)
    out, err = child.communicate("go on\n", timeout=CHILD_TIMEOUT)
    assert (child.returncode, out) == (0, "finished\n"), err
    assert target.read_text() == "t,x\n0.5,1\n"
    assert temporaries(tmp_path) == []


@pytest.mark.parametrize(("signum", "status"), [(signal.SIGTERM, -signal.SIGTERM), (signal.SIGINT, 130)])
def test_cli_interrupted_while_writing_out(tmp_path, signum, status):
    target = tmp_path / "two-mass.csv"
    target.write_bytes(PREVIOUS)
    child = start_blocked_writer(target, "python", entry="cli")
    child.send_signal(signum)
    _, err = child.communicate(timeout=CHILD_TIMEOUT)
    assert child.returncode == status, err
    if signum == signal.SIGINT:
        assert err.strip().splitlines() == ["servocon: error: interrupted"]
    assert temporaries(tmp_path) == []
    assert target.read_bytes() == PREVIOUS


def test_export_c_terminated_leaves_no_scratch_directory(tmp_path):
    child = start_blocked_writer(tmp_path, "python", entry="export-c")
    (scratch,) = temporaries(tmp_path)  # the generated C files wait in a hidden scratch directory
    assert scratch.startswith(".servocon-scratch-") and os.listdir(tmp_path / scratch)
    child.send_signal(signal.SIGTERM)
    child.communicate(timeout=CHILD_TIMEOUT)
    assert child.returncode == -signal.SIGTERM
    assert os.listdir(tmp_path) == []


def test_handlers_are_restored_after_a_write(tmp_path):
    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    write_csv(tmp_path / "a.csv", ["t"], np.zeros((2, 1)))
    with pytest.raises(exc.ModelError):
        write_csv(tmp_path / "b.csv", ["a,b"], np.zeros((2, 1)))
    assert {s: signal.getsignal(s) for s in before} == before


def test_write_from_another_thread_works_and_leaves_handlers_alone(tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    errors = []

    def write():
        try:
            write_csv(tmp_path / "thread.csv", ["t"], np.ones((3, 1)))
        except BaseException as e:  # noqa: BLE001 - reported to the main thread
            errors.append(e)

    worker = threading.Thread(target=write)
    worker.start()
    worker.join()
    assert errors == []
    assert (tmp_path / "thread.csv").read_text() == "t\n1\n1\n1\n"
    assert signal.getsignal(signal.SIGTERM) is before


# -- OS errors name the user's path ----------------------------------------------------------------------


def test_os_error_names_the_target_not_the_temporary(tmp_path):
    target = tmp_path / "taken.csv"
    target.mkdir()
    (target / "keep").write_text("x")  # a non-empty directory: os.replace onto it fails
    with pytest.raises(OSError) as info:
        write_csv(target, ["t"], np.zeros((1, 1)))
    assert info.value.filename == str(target)
    assert ".tmp-" not in str(info.value) and str(target) in str(info.value)
    assert temporaries(tmp_path) == []


def test_missing_directory_error_names_the_target(tmp_path):
    target = tmp_path / "no" / "result.csv"
    with pytest.raises(FileNotFoundError) as info:
        write_csv(target, ["t"], np.zeros((1, 1)))
    assert info.value.filename == str(target) and ".tmp-" not in str(info.value)


# -- up-front checks of output paths ---------------------------------------------------------------------


@pytest.fixture
def no_solve(monkeypatch):
    """Any call of solve() fails the test: refusals must come before the work."""

    def forbidden(*args, **kwargs):
        raise AssertionError("solve() ran before the output was checked")

    monkeypatch.setattr(ServoConstraintProblem, "solve", forbidden)


def one_error_line(result) -> str:
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("servocon: error: "), result.output
    return lines[0]


@pytest.mark.parametrize(
    ("option", "name", "code", "expected"),
    [
        ("--plot", "x.xyz", 2, "servocon writes figures as: " + ", ".join(figure_suffixes()) + "."),
        ("--out", "x.xlsx", 2, "servocon writes tables as: .csv, .mat, .nc, .parquet."),
        ("--out", "x", 2, "has no extension"),
        ("--out", "no/such/dir/x.csv", 12, "the directory '"),
        ("--plot", "no/such/dir/x.png", 12, "does not exist"),
    ],
)
def test_bad_output_refused_before_solve(tmp_path, no_solve, option, name, code, expected):
    path = tmp_path / name
    result = runner.invoke(app, ["solve", "two-mass", option, str(path)])
    assert result.exit_code == code, result.output
    line = one_error_line(result)
    assert expected in line and f"'{path}'" in line
    assert list(tmp_path.iterdir()) == []


def test_empty_out_refused(no_solve):
    result = runner.invoke(app, ["solve", "two-mass", "--out", ""])
    assert result.exit_code == 2
    assert "--out is empty" in one_error_line(result)


def test_existing_directory_refused(tmp_path, no_solve):
    (tmp_path / "d.csv").mkdir()
    result = runner.invoke(app, ["solve", "two-mass", "--out", str(tmp_path / "d.csv")])
    assert result.exit_code == 12 and "is an existing directory" in one_error_line(result)


def test_unwritable_directory_refused(no_solve):
    # /proc accepts no new files, not even from root (for whom permission bits would not bind).
    if not Path("/proc").is_dir():
        pytest.skip("needs /proc")
    result = runner.invoke(app, ["solve", "two-mass", "--out", "/proc/servocon-test.csv"])
    assert result.exit_code == 12
    assert "cannot write --out '/proc/servocon-test.csv'" in one_error_line(result)


def comma_problem() -> ServoConstraintProblem:
    """Two masses and a spring, the second coordinate named 'x,1' (fine for sympy, not for a CSV header)."""
    x1, x2 = sp.Symbol("x0", real=True), sp.Symbol("x,1", real=True)
    v1, v2 = sp.Symbol("x0_dot", real=True), sp.Symbol("x1_dot", real=True)
    F = sp.Symbol("F", real=True)
    model = MechanicalModel.from_lagrangian(
        [x1, x2], [v1, v2], [F], kinetic_energy=(v1**2 + v2**2) / 2, potential_energy=(x2 - x1) ** 2 / 2,
        input_forces=[F, 0],
    )  # fmt: skip
    return ServoConstraintProblem(model, [x2], RestToRest([0.0], [1.0], duration=2.0))


def test_comma_in_a_column_name_refused_before_solve(tmp_path, monkeypatch, no_solve):
    monkeypatch.setattr(servocon.models, "load", lambda name, **kw: comma_problem())
    result = runner.invoke(app, ["solve", "user", "--out", str(tmp_path / "r.csv")])
    assert result.exit_code == 3
    assert "['x,1', 'x,1_dot']" in one_error_line(result)
    assert list(tmp_path.iterdir()) == []


def test_export_c_directory_checked_before_the_work(tmp_path, monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("the model was loaded before the directory was checked")

    monkeypatch.setattr(servocon.models, "load", forbidden)
    a_file = tmp_path / "file"
    a_file.write_text("x")
    result = runner.invoke(app, ["export-c", "arm", "-o", str(a_file / "sub")])
    assert result.exit_code == 12 and f"'{a_file / 'sub'}'" in one_error_line(result)
    result = runner.invoke(app, ["export-c", "arm", "-o", str(a_file)])
    assert result.exit_code == 12 and "is an existing file, not a directory" in one_error_line(result)


def test_check_output_path_accepts_what_the_writers_write(tmp_path):
    assert check_output_path(tmp_path / "r.CSV", "table") == tmp_path / "r.CSV"
    assert {".png", ".pdf", ".svg"} <= set(figure_suffixes())
    assert check_output_path(tmp_path / "new" / "deeper", "directory") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checking creates nothing
    assert list(tmp_path.iterdir()) == []  # the probe file is gone
    with pytest.raises(exc.OptionError, match="kind must be one of"):
        check_output_path(tmp_path / "r.csv", "movie")


# -- exit codes ------------------------------------------------------------------------------------------


def test_every_exit_code_is_distinct_and_in_the_help():
    codes = {cls: code for cls, (code, _) in EXIT_CODES.items()}
    servocon_classes = [
        c for c in vars(exc).values() if isinstance(c, type) and issubclass(c, exc.ServoconError)
    ]  # fmt: skip
    by_code = {}
    for cls in servocon_classes:
        by_code.setdefault(exit_code(cls("x")), []).append(cls.__name__)
    # Each class has its own code, except OutputPathError, which shares 12 with the OS errors it is one of.
    assert all(len(names) == 1 for names in by_code.values()), by_code
    assert 0 not in by_code and EXIT_BUG not in by_code and 11 not in by_code
    assert codes[OSError] == codes[exc.OutputPathError] == 12
    assert exit_code(ZeroDivisionError()) == EXIT_BUG
    help_text = runner.invoke(app, ["--help"]).output
    assert " ".join(EXIT_CODES_HELP.split()[:6]) in " ".join(help_text.split())


def three_mass_too_rough():
    """The three-mass chain (flat, r = 6) with a trajectory of only 3 continuous derivatives."""
    return LOAD("three-mass").with_trajectory(RestToRest([0.0], [1.0], duration=5.0, smoothness=3))


@pytest.mark.parametrize(
    ("args", "code", "expected"),
    [
        (["solve", "two-mass", "--bogus"], 2, "No such option"),  # typer's own usage error
        (["solve", "arm", "--method", "rk4"], 2, "Unknown method 'rk4'"),  # OptionError
        (["analyze", "nope"], 3, "Unknown model 'nope'"),  # ModelError
        (["solve", "crane2d", "--formulation", "ode"], 5, "needs orthogonal realization"),  # RealizationError
        # ConvergenceError: BDF2 at dt = 0.5 s (backward Euler converges there, to a result its check fails)
        (["solve", "crane2d", "--dt", "0.5", "--method", "bdf2", "--no-progress"], 7, "Newton did not converge"),
    ],
)
def test_real_failures_exit_with_their_codes(args, code, expected):
    result = runner.invoke(app, args)
    assert result.exit_code == code, result.output
    assert expected in result.stderr and "Traceback" not in result.output
    if code != 2 or "--bogus" not in args:
        one_error_line(result)


def test_trajectory_error_exits_4(monkeypatch):
    monkeypatch.setattr(servocon.models, "load", lambda name, **kw: three_mass_too_rough())
    result = runner.invoke(app, ["solve", "three-mass", "--no-progress"])
    assert result.exit_code == 4, result.output
    assert "has 3 continuous derivatives" in one_error_line(result)


@pytest.mark.parametrize(
    ("error", "code"),
    [
        (exc.ControlSingularityError("Y is singular at t = 1 s"), 6),
        (exc.ResourceLimitError("would need 80 GB for 10^9 steps"), 8),
        (MemoryError(), 8),
        (exc.PhysicalValidityError("rope length -0.1 m at t = 2 s"), 9),
        (exc.UncertainAnalysisError("rank gap 3 between 1e-7 and 3e-7"), 10),
        (PermissionError(13, "Permission denied", "/data/result.csv"), 12),
        (KeyboardInterrupt(), 130),
        (ZeroDivisionError("float division by zero"), EXIT_BUG),
    ],
)
def test_raised_errors_exit_with_their_codes(monkeypatch, error, code):
    def failing(*args, **kwargs):
        raise error

    monkeypatch.setattr(ServoConstraintProblem, "solve", failing)
    result = runner.invoke(app, ["solve", "two-mass"])
    assert result.exit_code == code, result.output
    line = one_error_line(result)
    if code == EXIT_BUG:
        assert "ZeroDivisionError: float division by zero" in line and "bug" in line and "--debug" in line
    elif code == 12:
        assert "'/data/result.csv'" in line
    elif code != 130:
        assert str(error) in line


def test_multiline_message_printed_as_one_line(monkeypatch):
    def failing(*args, **kwargs):
        raise exc.ConvergenceError("first line\nsecond line")

    monkeypatch.setattr(ServoConstraintProblem, "solve", failing)
    result = runner.invoke(app, ["solve", "two-mass"])
    assert result.exit_code == 7 and one_error_line(result) == "servocon: error: first line second line"


def test_debug_shows_the_traceback():
    result = runner.invoke(app, ["--debug", "analyze", "nope"])
    assert result.exit_code == 3
    assert result.stderr.startswith("Traceback (most recent call last):")
    assert "servocon.exceptions.ModelError: Unknown model 'nope'" in result.stderr
    result = runner.invoke(app, ["analyze", "nope"])  # the option does not stick to later runs
    assert "Traceback" not in result.output


# -- warnings --------------------------------------------------------------------------------------------


def test_warning_printed_as_one_line_on_stderr():
    original = warnings.showwarning
    args = ["solve", "two-mass", "--formulation", "index3", "--method", "bdf2", "--t-end", "0.2", "--no-progress"]
    with warnings.catch_warnings():
        warnings.simplefilter("always", exc.ServoconWarning)  # conftest silences them elsewhere
        result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    lines = result.stderr.splitlines()
    # Two warnings (the trajectory caps BDF2's order; index 5), one line each.
    assert len(lines) == 2 and all(line.startswith("servocon: warning: ") for line in lines)
    assert any(line.startswith("servocon: warning: The index3 system of 'two-mass' has index 5") for line in lines)
    assert "Result(two-mass" in result.stdout and "warning" not in result.stdout
    assert warnings.showwarning is original  # the hook is the command's, not left to the library


def test_library_warnings_untouched_outside_the_command():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warnings.warn("plain", exc.ServoconWarning, stacklevel=1)
    assert [str(w.message) for w in caught] == ["plain"]
