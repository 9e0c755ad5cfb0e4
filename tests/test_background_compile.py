"""compiled="auto": the virtual machine while machine code is compiled in the background, then machine code.

The three loops must give the same numbers to the last bit (the machine code is compiled without fused
multiply-adds, so every operation rounds as in CasADi's virtual machine), a compile stopped by a signal must
leave nothing a later run could mistake for an entry, and a machine without a C compiler must still solve.
"""

from __future__ import annotations

import os
import signal
import time
import warnings

import casadi as ca
import numpy as np
import pytest

import servocon
from servocon.exceptions import ServoconWarning
from servocon.routes.choose import COMPILED_MAX_INDEX
from servocon.solvers import compiled as blocks
from servocon.symbolic import background, jit
from servocon.symbolic.libraries import load_compiled

# Every shipped model, with the formulation its compiled loop runs (projection DAE 15; index <= 3 there) and a
# short span: the agreement is per operation, so a few hundred steps test it as well as the whole maneuver.
SHIPPED = {
    "two-mass": {},
    "crane2d": {},
    "arm": {},
    "three-mass": {"formulation": "index3"},
    "chain": {"formulation": "index3"},
    "flexible-joint": {},
    "serial-arm": {},
    "cart-pendulum": {},
}
# Enough for a block of the crane to compile on a loaded 2-core machine (about 3 s when idle).
COMPILE_TIMEOUT = 300.0


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    """An empty disk cache and empty in-memory caches of machine code, so a compile really happens."""
    monkeypatch.setenv("SERVOCON_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(blocks, "_MEMORY", {})
    monkeypatch.setattr(jit, "_MEMORY", {})
    # These tests wait for the compiles they start: at idle priority those would wait for every other test that
    # keeps the machine's cores busy (pytest-xdist), minutes on 2 cores.  What is tested here is what a compile
    # leaves behind, not its priority.
    monkeypatch.setattr(background, "LOW_PRIORITY", False)
    # A compile an earlier test in this process left running (at idle priority) must not count against
    # MAX_RUNNING here: it would queue this test's compile.
    monkeypatch.setattr(background, "_RUNNING", {})
    return tmp_path / "cache"


def _options(problem, name, compiled):
    options = {"method": "euler", "t_end": problem.trajectory.t_start + 0.3, "verify": False, "compiled": compiled}
    return {"formulation": "projection", **options, **SHIPPED[name]}


def _solve(name, compiled):
    problem = servocon.load(name)
    return problem, problem.solve(**_options(problem, name, compiled))


def _same_bits(a, b) -> bool:
    return all(np.array_equal(getattr(a, name), getattr(b, name)) for name in ("q", "v", "u"))


def test_virtual_machine_machine_code_and_background_code_agree_bitwise(fresh_cache, monkeypatch):
    """The fast suite's case (two compiles); every shipped model is the slow test below."""
    _check_three_loops("two-mass", fresh_cache, monkeypatch)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(set(SHIPPED) - {"two-mass"}))
def test_every_shipped_model_agrees_bitwise_in_all_three_loops(name, fresh_cache, monkeypatch):
    _check_three_loops(name, fresh_cache, monkeypatch)


def _check_three_loops(name, cache, monkeypatch):
    _, virtual = _solve(name, True)
    assert virtual.provenance["loop"] == "CasADi virtual machine"
    _, machine = _solve(name, "jit")
    assert machine.provenance["loop"] == "machine code"
    # The background compile starts from an empty cache again (the one compiled="jit" wrote is set aside).
    monkeypatch.setenv("SERVOCON_CACHE", str(cache.parent / "background"))
    monkeypatch.setattr(blocks, "_MEMORY", {})
    problem, first = _solve(name, "auto")
    assert _same_bits(virtual, machine)
    if problem.analysis().index - 2 > COMPILED_MAX_INDEX:  # "auto" keeps index >= 4 systems in the Python loop
        assert first.provenance["loop"] == "Python"
        return
    assert first.provenance["loop"] == "CasADi virtual machine" and _same_bits(virtual, first)
    assert first.provenance["loop_reason"] == background.NOTES["first run"] and background.running() == {}
    second = problem.solve(**_options(problem, name, "auto"))  # the block's second run starts the compile
    assert second.provenance["loop"] == "CasADi virtual machine" and _same_bits(virtual, second)
    assert background.wait(COMPILE_TIMEOUT)
    later = problem.solve(**_options(problem, name, "auto"))
    assert later.provenance["loop"] == "machine code", later.provenance["loop_reason"]
    assert "background" in later.provenance["loop_reason"]
    assert _same_bits(virtual, later)


def _slow_function() -> ca.Function:
    """A function whose machine code takes a few seconds to compile: a signal then lands mid-compile."""
    x = ca.SX.sym("x", 40)
    y = x
    for i in range(20):
        y = ca.sin(y * (1 + i * 1e-3)) + ca.cos(ca.vertcat(y[1:], y[:1])) * y
    return ca.Function("slow", [x], [y])


def _wait_until_compiling(lock, child) -> None:
    deadline = time.monotonic() + COMPILE_TIMEOUT
    while time.monotonic() < deadline and child.poll() is None:
        try:
            if "compiling" in lock.read_text():
                time.sleep(0.3)  # the compiler is running now
                return
        except OSError:
            pass
        time.sleep(0.02)
    raise AssertionError("the background compile never reached the compiler")


def test_a_compile_stopped_by_a_signal_leaves_no_entry_and_the_next_run_compiles_again(fresh_cache):
    function = _slow_function()
    target = fresh_cache / "slow-entry.so"
    lock = target.with_name(target.name + ".lock")
    for number in (signal.SIGINT, signal.SIGTERM):
        assert background.start(function, target, jit.jit_options("")) == "started"
        child = background.running()[target]
        _wait_until_compiling(lock, child)
        os.killpg(child.pid, number)  # the child and its compiler, as Ctrl-C or a job scheduler would
        child.wait(COMPILE_TIMEOUT)
        assert child.returncode != 0
        # No entry, no lock, no temporary file, no saved virtual-machine form: nothing for a reader to load.
        assert sorted(p.name for p in fresh_cache.iterdir()) == []
    assert background.start(function, target, jit.jit_options("")) == "started"
    assert background.wait(COMPILE_TIMEOUT)
    assert sorted(p.name for p in fresh_cache.iterdir()) == [target.name]
    compiled = load_compiled(target, function.name())  # the library defines the function by its name
    x = np.linspace(-1.0, 1.0, 40)
    assert np.array_equal(np.array(compiled(x)), np.array(function(x)))


def test_a_lock_held_by_a_live_process_is_respected_and_a_dead_ones_is_taken_over(fresh_cache):
    function = ca.Function("small", [x := ca.SX.sym("x")], [2 * x])
    target = fresh_cache / "small-entry.so"
    lock = target.with_name(target.name + ".lock")
    fresh_cache.mkdir(parents=True)
    lock.write_text(f"{os.getpid()} {os.uname().nodename}\n")  # this process is alive: another compile runs
    assert background.start(function, target, jit.jit_options("")) == "running"
    assert not target.exists()
    lock.write_text(f"{2**22 + 12345} {os.uname().nodename}\n")  # beyond pid_max: no such process
    assert background.start(function, target, jit.jit_options("")) == "started"
    assert background.wait(COMPILE_TIMEOUT)
    assert target.exists() and not lock.exists()


def test_without_a_c_compiler_the_default_solves_in_the_virtual_machine_and_says_so(fresh_cache, monkeypatch):
    monkeypatch.setenv("CC", str(fresh_cache / "no-such-compiler"))
    problem = servocon.load("two-mass")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ServoconWarning)
        result = problem.solve(method="euler", t_end=0.5, verify=False)
    assert result.provenance["loop"] == "CasADi virtual machine"
    assert result.provenance["loop_reason"] == background.NO_COMPILER
    assert [str(w.message) for w in caught if str(w.message) == background.NO_COMPILER] == [background.NO_COMPILER]
    assert background.running() == {}
    reference = problem.solve(method="euler", t_end=0.5, verify=False, compiled=False)
    # The same step equations to the same backward error (two-mass is linear: rounding only).
    assert np.max(np.abs(result.q - reference.q)) < 1e-12 * np.max(np.abs(reference.q))
