"""``plan.run_many`` with ``compiled="auto"`` on a fresh cache: where the job's predicted virtual-machine time
exceeds the predicted compile, the job's machine code is compiled in a thread while the job prepares its runs
(starts, scales), and marches them; where it does not, the job stays in the virtual machine.  The virtual
machine and the machine code round alike, so the summaries are the virtual machine's either way."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import servocon
from servocon import RestToRest
from servocon.routes import compiled_bdf
from servocon.solvers import compiled_auto
from test_background_compile import fresh_cache  # noqa: F401 (the fixture that this file's fixture extends)

RUNS = 6


@pytest.fixture
def empty_caches(fresh_cache, monkeypatch):  # noqa: F811 (the imported fixture, by name)
    """The background-compile tests' empty caches, and no compile beside a job left by an earlier test."""
    monkeypatch.setattr(compiled_auto, "_BESIDE", {})
    return fresh_cache


def _problem():
    """The crane built anew (``servocon.load``'s problems share their plans, and so their loops)."""
    base = servocon.load("crane2d")
    return servocon.ServoConstraintProblem(
        base.model,
        base.output_function,
        base.trajectory,
        parameters=dict(base.parameters),
        output_names=base.output_names,
        name=base.name,
        default_formulation=base.default_formulation,
    )


def _job():
    rng = np.random.default_rng(3)
    sets = [{"mL": float(rng.uniform(80, 120))} for _ in range(RUNS)]
    ends = [RestToRest([0.0, 4.0], [float(rng.uniform(3, 5)), 1.5], duration=3.0) for _ in range(RUNS)]
    return sets, ends


def _without_times(summaries):
    return [dataclasses.replace(s, wall_time=0.0) for s in summaries]


def test_self_consistency_run_many_compiled_beside_its_runs_gives_the_virtual_machines_summaries(
    empty_caches, monkeypatch
):
    # A compile predicted to cost nothing: this small job's virtual-machine time exceeds it, as a large job's does.
    monkeypatch.setattr(compiled_bdf, "COMPILE_SECONDS_PER_BYTE", 0.0)
    sets, ends = _job()
    plan = _problem().prepare(t_end=3.0)
    first = plan.run_many(sets, ends, verify=False)
    assert plan.last_compile_decision.startswith(compiled_auto.COMPILED_BESIDE)
    (thread,) = compiled_auto._BESIDE.values()
    assert not thread.is_alive()  # the job waited for its compile before it marched
    again = plan.run_many(sets, ends, verify=False)
    assert plan.last_compile_decision == ""  # the plan's loop is machine code now: nothing left to decide
    assert plan.run(sets[0], ends[0], verify=False).provenance["loop"] == "machine code"
    reference = _problem().prepare(t_end=3.0, compiled=True).run_many(sets, ends, verify=False)  # the VM only
    assert all(s.ok for s in reference)
    # Bitwise: the machine code is compiled without fused multiply-adds (servocon.symbolic.jit), so it rounds as
    # the virtual machine does, whichever runs took which.
    assert _without_times(first) == _without_times(reference)
    assert _without_times(again) == _without_times(reference)
    assert list(empty_caches.glob("bdf-*.so"))  # the job's compile serves the next process too


def test_a_job_shorter_than_the_compile_stays_in_the_virtual_machine(empty_caches, monkeypatch):
    monkeypatch.setattr(compiled_bdf, "COMPILE_SECONDS_PER_BYTE", 1.0)  # a compile predicted to take days
    sets, ends = _job()
    plan = _problem().prepare(t_end=3.0)
    summaries = plan.run_many(sets[:2], ends[:2], verify=False)
    assert all(s.ok for s in summaries)
    assert plan.last_compile_decision.startswith("the virtual machine: 2 runs predicted")
    assert not compiled_auto._BESIDE
