"""The README and docs/ stand alone: every code block runs by itself, the API page lists every public name.

Every fenced block names its language.  ``python`` blocks run as scripts in a process of their own, ``bash``
blocks in a fresh shell, each in its own temporary working directory (with ``examples/`` linked in, so the
paths the docs use resolve); ``yaml`` blocks that are model files are loaded.  The process of a Python block
is forked from an interpreter that has run ``import servocon`` and nothing else (``_ForkServer``): the block
gets fresh globals, its own working directory, ``sys.argv`` and ``sys.path[0]`` as ``python block.py`` gives
them, and exits through the interpreter's own shutdown; it is spared only the 1.5-3 s import, paid once per
worker instead of once per block.  ``text`` blocks are output,
synopses and formulas, and other languages (``toml`` excerpts, ``c``) are shown, not run.  A block right
after ``<!-- not run: REASON -->`` is skipped with that reason (a cluster, the whole test suite, minutes
of study).
"""

from __future__ import annotations

import importlib
import ipaddress
import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

import servocon

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
RUN = {"python", "bash", "yaml"}
SHOWN = {"text", "toml", "c", "json", "sh-session"}
FENCE = re.compile(r"^(\s*)```(\S*)\s*$")
NOT_RUN = re.compile(r"^<!-- not run: (.+?) -->$")
# A block's own time limit: the docs' blocks take seconds; this only stops a hung one.
TIMEOUT = 600


@dataclass(frozen=True)
class Block:
    page: Path
    line: int
    language: str
    code: str
    skip: str | None

    @property
    def id(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def blocks(page: Path) -> list[Block]:
    """The fenced code blocks of a Markdown page, with the reason to skip each, if any."""
    found, lines = [], page.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        opening = FENCE.match(lines[i])
        if not opening:
            i += 1
            continue
        indent, language, start = opening.group(1), opening.group(2), i
        i += 1
        body = []
        while i < len(lines) and lines[i].strip() != "```":
            body.append(lines[i][len(indent) :])
            i += 1
        previous = next((lines[j].strip() for j in range(start - 1, -1, -1) if lines[j].strip()), "")
        marker = NOT_RUN.match(previous)
        found.append(Block(page, start + 1, language, "\n".join(body) + "\n", marker.group(1) if marker else None))
        i += 1
    return found


ALL_BLOCKS = [block for page in PAGES for block in blocks(page)]
RUNNABLE = [block for block in ALL_BLOCKS if block.language in RUN]


def _environment() -> dict[str, str]:
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONHASHSEED="0")
    # The servocon console script beside this interpreter, and the source tree first on the path.
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["PYTHONPATH"] = str(ROOT / "src") + os.pathsep + env.get("PYTHONPATH", "")
    return env


# The fork server: it imports servocon, then forks one child per request.  The child leaves the loop, points
# stdin at /dev/null and stdout/stderr at the block's files, and runs the script as ``python SCRIPT`` would, at
# the top level, so that an uncaught exception, sys.exit and the interpreter's shutdown (threads joined, atexit
# run, buffers flushed) give the exit status they give there.  The server answers each request with it.
_SERVER = r"""
import json, os, signal, sys, time
import servocon  # the only thing the children inherit beyond a fresh interpreter's state

request = None
while True:
    line = sys.stdin.readline()
    if not line:
        sys.exit(0)
    request = json.loads(line)
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        break
    deadline = time.monotonic() + request["timeout"]
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            code = os.waitstatus_to_exitcode(status)
            break
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            code = "timeout"
            break
        time.sleep(0.005)
    sys.stdout.write(json.dumps({"returncode": code}) + "\n")
    sys.stdout.flush()

os.chdir(request["cwd"])
for fd, path, mode in ((0, os.devnull, os.O_RDONLY), (1, request["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
                       (2, request["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)):
    opened = os.open(path, mode, 0o644)
    os.dup2(opened, fd)
    os.close(opened)
sys.stdin = open(0, closefd=False)
sys.stdout = open(1, "w", closefd=False)
sys.stderr = open(2, "w", closefd=False)
sys.argv = [request["script"]]
sys.path[0] = os.path.dirname(request["script"])
del json, signal, time, line, pid, servocon
import runpy
runpy.run_path(request["script"], run_name="__main__")
"""


class _ForkServer:
    """One interpreter per test process that has imported servocon, forking a process for each Python block."""

    def __init__(self):
        self.process = subprocess.Popen(
            [sys.executable, "-c", _SERVER], env=_environment(), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            text=True,
        )  # fmt: skip

    def run(self, script: Path, cwd: Path) -> subprocess.CompletedProcess:
        out, err = cwd.parent / f"{cwd.name}.stdout", cwd.parent / f"{cwd.name}.stderr"  # not in the block's folder
        request = {"script": str(script), "cwd": str(cwd), "stdout": str(out), "stderr": str(err), "timeout": TIMEOUT}
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        answer = self.process.stdout.readline()
        assert answer, f"the fork server ended (status {self.process.poll()})"
        code = json.loads(answer)["returncode"]
        assert code != "timeout", f"{script} ran longer than {TIMEOUT} s"
        stdout, stderr = (path.read_text(encoding="utf-8", errors="replace") for path in (out, err))
        out.unlink()
        err.unlink()
        return subprocess.CompletedProcess([str(script)], code, stdout, stderr)

    def close(self):
        self.process.stdin.close()
        self.process.wait(timeout=60)


@pytest.fixture(scope="module")
def fork_server():
    server = _ForkServer()
    yield server
    server.close()


def _workdir(tmp_path: Path) -> Path:
    (tmp_path / "examples").symlink_to(ROOT / "examples", target_is_directory=True)
    return tmp_path


def test_every_block_names_its_language():
    unnamed = [block.id for block in ALL_BLOCKS if not block.language]
    unknown = [f"{block.id} ({block.language})" for block in ALL_BLOCKS if block.language not in RUN | SHOWN]
    assert not unnamed and not unknown, (unnamed, unknown)


@pytest.mark.parametrize("block", RUNNABLE, ids=[block.id for block in RUNNABLE])
def test_block_runs_standalone(block: Block, tmp_path: Path, request):
    if block.skip:
        pytest.skip(block.skip)
    cwd = _workdir(tmp_path)
    if block.language == "bash":
        command = ["bash", "-euo", "pipefail", "-c", block.code]
        done = subprocess.run(command, cwd=cwd, env=_environment(), capture_output=True, text=True, timeout=TIMEOUT)
    else:
        if block.language == "yaml":
            if "kinetic_energy:" not in block.code:
                pytest.skip("a fragment of a model file, not a whole one")
            path = cwd / "model.yaml"
            path.write_text(block.code, encoding="utf-8")
            code = f"import servocon\nprint(servocon.load({str(path)!r}).analyze())\n"
        else:
            code = block.code
        script = cwd / "block.py"
        script.write_text(code, encoding="utf-8")
        done = request.getfixturevalue("fork_server").run(script, cwd)
    assert done.returncode == 0, f"{block.id} failed ({done.returncode}):\n{block.code}\n{done.stdout}\n{done.stderr}"


def test_the_api_page_documents_every_public_name():
    """Each ``::: module.path`` entry of docs/api.md resolves, and every name of ``servocon.__all__`` is
    documented by one of them (the very object, not a namesake) under the heading ``servocon.NAME``."""
    text = (DOCS / "api.md").read_text(encoding="utf-8")
    documented = []
    for path in re.findall(r"^::: ([\w.]+)$", text, re.M):
        module, _, attribute = path.rpartition(".")
        documented.append(getattr(importlib.import_module(module), attribute))
    missing = []
    for name in servocon.__all__:
        heading = f"### servocon.{name}".replace("__version__", r"\_\_version\_\_")
        if heading not in text or not any(getattr(servocon, name) is obj for obj in documented):
            missing.append(name)
    assert not missing, missing


def test_the_readme_is_short_and_imports_nothing_deeper_than_servocon():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= 200
    code = "".join(block.code for block in blocks(ROOT / "README.md") if block.language == "python")
    assert not re.search(r"(from|import)\s+servocon\.", code)
    assert not re.search(r"servocon\.[a-z_]+\.[A-Za-z_]", code)


def test_ci_runs_the_readme_commands_and_builds_the_site():
    """.ci/run installs and runs the first command of the README, builds the docs, then runs its test command."""
    install, test = blocks(ROOT / "README.md")[0].code.splitlines()
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    assert 'pip install -q -e ".[dev]"' in ci and f"{test}" == ci[-1]
    assert any(line.startswith("mkdocs build --strict") for line in ci)
    assert ci.index(next(line for line in ci if line.startswith("mkdocs build"))) < len(ci) - 1
    assert install.endswith("servocon solve crane2d --out crane2d.csv --plot crane2d.png")


def test_the_failure_modes_page_states_its_own_count():
    """The number of rows docs/failure-modes.md states is the number of its rows, wherever it is quoted."""
    lines = (DOCS / "failure-modes.md").read_text(encoding="utf-8").splitlines()
    rows = [line for line in lines if line.startswith("| ") and "---" not in line]
    count = len([row for row in rows if not row.startswith("| bad input or scenario")])
    quoted = {}
    for page in PAGES:
        found = re.findall(r"(\d+) (?:rows|bad inputs|failure modes|cases)\b", page.read_text(encoding="utf-8"))
        quoted[page.name] = [int(n) for n in found]
    # The page states its own count, and the README quotes it where it links the page.
    assert quoted["failure-modes.md"] and quoted["README.md"], quoted
    assert all(n == count for numbers in quoted.values() for n in numbers), (count, quoted)


def test_placeholder_addresses_are_names_never_ip_addresses():
    found = []
    for page in PAGES:
        for address in re.findall(r"\b\d{1,3}(?:\.\d{1,3}){3}\b", page.read_text(encoding="utf-8")):
            try:
                ipaddress.ip_address(address)
            except ValueError:
                continue
            found.append(f"{page.name}: {address}")
    assert not found, found


def test_everything_cited_is_in_the_repository():
    """No file, test, doc or benchmark cites notes that are not part of the repository."""
    cited = "NOTES" + ".md"
    places = [ROOT / "README.md", *DOCS.rglob("*.md"), *(ROOT / "src").rglob("*.py"), *(ROOT / "tests").rglob("*.py")]
    places += [*(ROOT / "benchmarks").rglob("*.py"), *(ROOT / "benchmarks").rglob("*.md")]
    assert not [str(p.relative_to(ROOT)) for p in places if cited in p.read_text(encoding="utf-8")]
