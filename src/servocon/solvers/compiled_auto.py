"""``compiled="auto"`` for the compiled loop: a virtual-machine block becomes machine code once its background
compile has written the disk entry (:func:`upgraded`), or at once where a job is long enough to pay for the
compile (:func:`compiled_now`).  Both give a loop that rounds as the virtual-machine one does."""

from __future__ import annotations

import casadi as ca

from servocon.solvers import compiled as blocks
from servocon.symbolic import background
from servocon.symbolic.jit import compile_to, jit_options

UPGRADED = "machine code compiled in the background while earlier runs used the virtual machine"
COMPILED_NOW = "machine code compiled before the job: its predicted virtual-machine time exceeds the compile's"


def _key(loop: blocks.CompiledLoop) -> str:
    return loop.pending.name[len("bdf-") : -len(".casadi")]


def _machine(loop: blocks.CompiledLoop, why: str) -> blocks.CompiledLoop:
    function = blocks._MEMORY[_key(loop)]
    return blocks.CompiledLoop(function, loop.jacobian, True, loop.exogenous, loop.pivots, loop.n_data, None, why)


def upgraded(loop: blocks.CompiledLoop, start: bool = True) -> blocks.CompiledLoop | None:
    """The machine-code loop of a ``compiled="auto"`` virtual-machine ``loop`` once its background compile has
    written the disk entry (None before; with ``start``, a compile that was not started yet, was queued or
    stopped is started now)."""
    if loop.machine_code or loop.pending is None:
        return None
    key = _key(loop)
    if key not in blocks._MEMORY and loop.pending.exists():
        try:
            blocks._MEMORY[key] = ca.Function.load(str(loop.pending))
        except RuntimeError:
            pass  # not loadable (another library version wrote it): compiled again below
    if key not in blocks._MEMORY:
        if start and loop.pending not in background.running():
            background.start(loop.block, loop.pending, jit_options("", loop.block))  # queued or interrupted: again
        return None
    return _machine(loop, UPGRADED)


def compiled_now(loop: blocks.CompiledLoop) -> blocks.CompiledLoop:
    """The machine-code loop of a ``compiled="auto"`` virtual-machine ``loop``, compiled in this process now (at
    normal priority; this process's background compile of it is stopped first) unless it is there already."""
    ready = upgraded(loop)
    if ready is not None or loop.machine_code or loop.pending is None:
        return ready or loop
    background.stop(loop.pending)
    blocks._MEMORY[_key(loop)] = compile_to(loop.block, loop.pending)
    return _machine(loop, COMPILED_NOW)
