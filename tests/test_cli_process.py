"""``python -m servocon.cli`` as a process (servocon.cli.app.run): the process ends without the interpreter's
teardown, and loses nothing by it: the whole output, the files, the exit code, the exit handlers, the threads
still running."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

import servocon
from servocon.cli.app import app

SRC = str(Path(__file__).resolve().parent.parent / "src")


def _process(*arguments: str, code: str | None = None) -> subprocess.CompletedProcess:
    command = [sys.executable, "-c", code] if code else [sys.executable, "-m", "servocon.cli", *arguments]
    environment = {**os.environ, "PYTHONPATH": SRC}  # SERVOCON_CACHE: the test session's (conftest)
    return subprocess.run(command, env=environment, capture_output=True, text=True, timeout=300)


def test_a_solve_as_a_process_writes_its_whole_output_and_table(tmp_path):
    table = tmp_path / "x.csv"
    done = _process("solve", "two-mass", "--dt", "0.01", "--no-progress", "--out", str(table))
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("Result(two-mass") and done.stdout.endswith(f"table written to {table}\n")
    saved = servocon.read_table(table)
    problem = servocon.load("two-mass")
    reference = problem.solve(dt=0.01)  # in this process, the ordinary way
    q = np.column_stack([saved.column(name) for name in problem.model.coordinate_names])
    assert np.array_equal(q, reference.q)  # the file's 17 digits read back exactly


def test_a_failing_command_exits_with_its_code():
    done = _process("solve", "no-such-model")
    reference = CliRunner().invoke(app, ["solve", "no-such-model"])  # the command's own code, in this process
    assert reference.exit_code not in (0, 1) and done.returncode == reference.exit_code
    assert done.stderr.startswith("servocon: error:") and done.stderr.count("\n") == 1


def test_the_end_of_the_process_keeps_exit_handlers_threads_and_messages(tmp_path):
    marks = tmp_path / "marks"
    code = (
        "import atexit, threading, time\n"
        "from servocon.cli.app import _end_process\n"
        f"marks = {str(marks)!r}\n"
        "def late():\n"
        "    time.sleep(0.3)\n"
        "    open(marks, 'a').write('thread\\n')\n"
        "threading.Thread(target=late).start()\n"
        "atexit.register(lambda: open(marks, 'a').write('atexit\\n'))\n"
        "print('out', end='')\n"
        "_end_process('a message')\n"
    )
    done = _process(code=code)
    assert (done.returncode, done.stdout, done.stderr) == (1, "out", "a message\n")  # as sys.exit('a message')
    assert sorted(marks.read_text().split()) == ["atexit", "thread"]  # the thread finished, the handler ran
    plain = _process(code="from servocon.cli.app import _end_process\nprint('x')\n_end_process(3)\n")
    assert (plain.returncode, plain.stdout) == (3, "x\n")
