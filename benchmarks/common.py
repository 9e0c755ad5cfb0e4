"""What every section of the benchmarks shares: the run's context, the clock around servocon's loops, formatting,
machine information, fresh child processes and the plot helpers."""

from __future__ import annotations

import gc
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from servocon.files.atomic import save_figure_atomic

HERE = Path(__file__).resolve().parent

AGREEMENT_RTOL = 1e-6  # methods solving the same scheme (19) must agree to this, relative
DT = 1e-3
EXPECTED_LOOPS = {"jit": "machine code", "vm": "CasADi virtual machine", "python": "Python"}


@dataclass
class Bench:
    """One benchmark run: its options, scratch directory, clock, the flags raised so far, every section's
    measurements (by section name) and the files written besides the report."""

    quick: bool
    repeats: int
    work: Path
    out: Path
    timer: LoopTimer
    flags: list[str] = field(default_factory=list)
    results: dict = field(default_factory=dict)
    written: list[Path] = field(default_factory=list)


def log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------
# Timing of servocon's loop inside a solve() call
# ---------------------------------------------------------------------------


class LoopTimer:
    """Wraps servocon's loop functions (compiled ``run_blocks`` and the Python ``Solver.run``) with a clock,
    so a solve() call splits into loop time and everything else (setup: initial values, formulation,
    step-function build, compile or cache load, post-processing of the result)."""

    def __init__(self):
        self.loop = 0.0
        self.residuals = None
        self.jacobians = float("nan")
        self.available = True
        timer = self
        try:
            import servocon.solvers.base as base
            import servocon.solvers.compiled as blocks

            run_blocks, run = blocks.run_blocks, base.Solver.run

            def timed_run_blocks(*args, **kwargs):
                start = time.perf_counter()
                try:
                    output = run_blocks(*args, **kwargs)
                    timer.residuals = np.asarray(output.errors)  # backward error of each step after Newton
                    timer.jacobians = float(np.mean(output.jacobians))  # Jacobian evaluations per step
                    return output
                finally:
                    timer.loop += time.perf_counter() - start

            def timed_run(self_, *args, **kwargs):
                start = time.perf_counter()
                try:
                    return run(self_, *args, **kwargs)
                finally:
                    timer.loop += time.perf_counter() - start

            blocks.run_blocks = timed_run_blocks
            base.Solver.run = timed_run
        except (ImportError, AttributeError):  # servocon refactored: total time only
            self.available = False

    def solve(self, problem, **kwargs):
        """``(result, total seconds, loop seconds)`` of one ``problem.solve(**kwargs)``."""
        self.loop = 0.0
        self.residuals = None
        gc.collect()
        start = time.perf_counter()
        result = problem.solve(**kwargs)
        total = time.perf_counter() - start
        return result, total, (self.loop if self.available else total)


def repeat_solve(timer, problem, repeats, **kwargs):
    """Best-of-``repeats`` loop and total time; the first call's numbers are returned too."""
    runs = [timer.solve(problem, **kwargs) for _ in range(repeats)]
    result = runs[0][0]
    return {
        "result": result,
        "loop": min(r[2] for r in runs),
        "total": min(r[1] for r in runs),
        "overhead": min(r[1] - r[2] for r in runs),
        "first_total": runs[0][1],
        "first_loop": runs[0][2],
        "loop_kind": result.provenance.get("loop", "?"),
        "steps": len(result.t) - 1,
    }


def build_problem(name: str, **load):
    """``(problem, seconds)``: ``servocon.load`` plus the CasADi functions plus ``analysis()`` (the model build)."""
    import servocon

    start = time.perf_counter()
    problem = servocon.load(name, **load)
    _ = problem.compiled  # build the CasADi functions
    problem.analysis()
    return problem, time.perf_counter() - start


def relative_difference(a, b) -> float:
    """max over q, v, u of max|a - b| / max|b| (b: servocon's machine-code result)."""
    worst = 0.0
    for x, y in ((a.q, b.q), (a.v, b.v), (a.u, b.u)):
        if x.shape != y.shape:
            return float("inf")
        worst = max(worst, float(np.max(np.abs(x - y)) / max(float(np.max(np.abs(y))), 1e-300)))
    return worst


def first_line(exc: BaseException, length: int = 200) -> str:
    """``Type: first line of the message`` (cut to ``length``), for a note in the report."""
    return f"{type(exc).__name__}: {str(exc).splitlines()[0][:length] if str(exc) else ''}"


# ---------------------------------------------------------------------------
# Formatting
# ---------------------------------------------------------------------------


def fmt_time(seconds: float) -> str:
    if seconds is None or not np.isfinite(seconds):
        return "n/a"
    if seconds >= 10:
        return f"{seconds:.0f} s"
    if seconds >= 1:
        return f"{seconds:.1f} s"
    if seconds >= 1e-3:
        return f"{seconds * 1e3:.0f} ms" if seconds >= 0.1 else f"{seconds * 1e3:.1f} ms"
    return f"{seconds * 1e6:.0f} µs"


def fmt_us(seconds_per_step: float) -> str:
    us = seconds_per_step * 1e6
    if us >= 100:
        return f"{us:.0f}"
    if us >= 10:
        return f"{us:.1f}"
    return f"{us:.2f}"


def table(header: list[str], rows: list[list]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def fit_exponent(f, y):
    f, y = np.asarray(f, float), np.asarray(y, float)
    if f.size < 2:
        return float("nan")
    return float(np.polyfit(np.log(f), np.log(y), 1)[0])


# ---------------------------------------------------------------------------
# Machine and child processes
# ---------------------------------------------------------------------------


def machine_info() -> list[str]:
    import casadi
    import scipy

    import servocon

    cpu = platform.processor() or "(empty)"
    model_name = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                model_name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        gcc = subprocess.run(
            [os.environ.get("CC", "gcc"), "--version"], capture_output=True, text=True, timeout=10
        ).stdout.splitlines()[0]
    except (OSError, IndexError, subprocess.SubprocessError):
        gcc = "not found"
    try:
        commit = subprocess.run(
            ["git", "-C", str(HERE.parent), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(HERE.parent), "status", "--porcelain", "--untracked-files=no", "src"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        commit = f"{commit}" + (" + uncommitted changes in src/" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        commit = "?"
    try:
        load = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        load = "?"
    return [
        f"- machine: `platform.processor()` = {cpu}; CPU: {model_name or '?'}; `os.cpu_count()` = {os.cpu_count()}; "
        f"{platform.system()} {platform.release()} {platform.machine()}; load average at start {load}",
        f"- Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"casadi {casadi.__version__}, servocon {servocon.__version__} (git {commit}), C compiler: {gcc}",
    ]


def run_child(spec: dict, work: Path) -> dict:
    """Run ``spec`` in a fresh Python process (same cache directory) by ``run.py --_child``; the child prints
    one JSON line."""
    completed = subprocess.run(
        [sys.executable, str(HERE / "run.py"), "--_child", json.dumps(spec)],
        capture_output=True,
        text=True,
        cwd=work,
        env=os.environ.copy(),
        timeout=1800,
    )
    lines = [line for line in completed.stdout.splitlines() if line.startswith("{")]
    if completed.returncode != 0 or not lines:
        raise RuntimeError(f"child {spec['kind']} failed: {completed.stderr.strip()[-2000:]}")
    return json.loads(lines[-1])


# ---------------------------------------------------------------------------
# Plots
# ---------------------------------------------------------------------------


def pyplot():
    """matplotlib's pyplot on the Agg backend, or None without matplotlib (the plots are skipped)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def save_plot(plt, fig, path: Path) -> None:
    fig.tight_layout()
    try:
        save_figure_atomic(fig, path, format="png")
    finally:
        plt.close(fig)
