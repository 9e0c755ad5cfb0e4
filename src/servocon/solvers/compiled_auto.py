"""``compiled="auto"`` for the compiled loop: a virtual-machine block becomes machine code once its background
compile has written the disk entry (:func:`upgraded`), or at once where a job is long enough to pay for the
compile (:func:`compiled_now`, or :func:`compile_beside` where the job has other work to do meanwhile).  All give
a loop that rounds as the virtual-machine one does."""

from __future__ import annotations

import threading

from servocon.solvers import compiled as blocks
from servocon.symbolic import background
from servocon.symbolic.jit import compile_to, jit_options
from servocon.symbolic.libraries import load_compiled

UPGRADED = "machine code compiled in the background while earlier runs used the virtual machine"
COMPILED_NOW = "machine code compiled before the job: its predicted virtual-machine time exceeds the compile's"
COMPILED_BESIDE = (
    "machine code compiled at the job's start, beside the preparation of its runs: the job's predicted "
    "virtual-machine time exceeds the compile's"
)

# Compiles of this process running in a thread (compile_beside), by cache key: the compiler is a child process
# and CasADi releases the interpreter's lock while it waits for it, so the job goes on beside it.
_BESIDE: dict[str, threading.Thread] = {}


def _key(loop: blocks.CompiledLoop) -> str:
    return loop.pending.stem[len("bdf-") :]


def _machine(loop: blocks.CompiledLoop, why: str) -> blocks.CompiledLoop:
    function = blocks._MEMORY[_key(loop)]
    return blocks.CompiledLoop(function, loop.jacobian, True, loop.exogenous, loop.pivots, loop.n_data, None, why)


def compiling_beside(loop: blocks.CompiledLoop) -> bool:
    """Whether this process is compiling ``loop`` in a thread (:func:`compile_beside`) right now."""
    if loop.machine_code or loop.pending is None:
        return False
    thread = _BESIDE.get(_key(loop))
    return thread is not None and thread.is_alive()


def upgraded(loop: blocks.CompiledLoop, start: bool = True) -> blocks.CompiledLoop | None:
    """The machine-code loop of a ``compiled="auto"`` virtual-machine ``loop`` once its background compile has
    written the disk entry (None before; with ``start``, a compile that was not started yet, was queued or
    stopped is started now)."""
    if loop.machine_code or loop.pending is None:
        return None
    key = _key(loop)
    if key not in blocks._MEMORY and loop.pending.exists():
        try:
            blocks._MEMORY[key] = load_compiled(loop.pending, blocks.BLOCK_NAME)
        except RuntimeError:
            pass  # not loadable (another library version wrote it): compiled again below
    if key not in blocks._MEMORY:
        if start and not compiling_beside(loop) and loop.pending not in background.running():
            background.start(loop.block, loop.pending, jit_options("", loop.block))  # queued or interrupted: again
        return None
    return _machine(loop, COMPILED_BESIDE if key in _BESIDE else UPGRADED)


def compiled_now(loop: blocks.CompiledLoop) -> blocks.CompiledLoop:
    """The machine-code loop of a ``compiled="auto"`` virtual-machine ``loop``, compiled in this process now (at
    normal priority; this process's background compile of it is stopped first) unless it is there already."""
    ready = upgraded(loop, start=False)
    if ready is not None or loop.machine_code or loop.pending is None:
        return ready or loop
    thread = _BESIDE.get(_key(loop))
    if thread is not None:
        thread.join()  # compiling beside an earlier job: that compile serves this one
        return upgraded(loop, start=False) or compiled_now(_forget(loop))
    background.stop(loop.pending)
    blocks._MEMORY[_key(loop)] = compile_to(loop.block, loop.pending)
    return _machine(loop, COMPILED_NOW)


def _forget(loop: blocks.CompiledLoop) -> blocks.CompiledLoop:
    """``loop`` after its compile beside the job failed (the next call compiles it in the calling thread)."""
    _BESIDE.pop(_key(loop), None)
    return loop


def compile_beside(loop: blocks.CompiledLoop) -> None:
    """Start compiling a ``compiled="auto"`` virtual-machine ``loop`` to machine code in a thread of this process
    at normal priority (this process's low-priority background compile of it is stopped first), for a job that
    prepares its runs meanwhile (and then :func:`wait_beside`): :func:`upgraded` has the machine code once it is
    written (atomically, as every cache entry).  The thread is not a daemon: an interrupted job waits for the
    compile to finish, so no compiler is left writing into a removed scratch directory."""
    if loop.machine_code or loop.pending is None or compiling_beside(loop) or upgraded(loop, start=False):
        return
    key = _key(loop)
    background.stop(loop.pending)

    def compile_block():
        try:
            blocks._MEMORY[key] = compile_to(loop.block, loop.pending)
        except RuntimeError:
            pass  # the compiler failed: the job stays in the virtual machine; compiled_now reports it

    thread = threading.Thread(target=compile_block, name=f"servocon-compile-{key}")
    _BESIDE[key] = thread
    thread.start()


def wait_beside(loop: blocks.CompiledLoop) -> None:
    """Wait for this process's compile of ``loop`` beside a job (:func:`compile_beside`), if one is running."""
    if compiling_beside(loop):
        _BESIDE[_key(loop)].join()
