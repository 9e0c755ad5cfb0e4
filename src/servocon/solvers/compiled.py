"""Fixed-step BDF over whole blocks of steps in one compiled call.

The steps themselves (scaled step equations, simplified Newton, the static-pivot LU) are
:mod:`servocon.solvers.compiled_step`.  Here ``CHUNK`` steps are unrolled into one function and
``mapaccum`` chains ``BLOCK / CHUNK`` chunks, so only one carried inverse per chunk is stored.  Where the
system has an exogenous template (rest-to-rest maneuvers), the block evaluates ``w(t)`` itself and takes
only the step times and the trajectory's data.

A block depends on the *structure* of the problem only: the formulation, the BDF order, the trajectory's
kind and smoothness and the static LU's row order.  Parameter values, the trajectory's end points and
duration, the step, the initial history and the scales of the step equations are inputs, so one block
serves every parameter set, maneuver and start (:class:`CompiledLoop`).

The chain is compiled to machine code with the system C compiler (CasADi ``jit``); without ``jit`` it
runs in CasADi's virtual machine.  Inputs and outputs go through ``Function.buffer`` into preallocated
arrays (converting numpy arrays to CasADi matrices costs more than the step).  Machine-code
blocks are cached in memory and on disk (``$SERVOCON_CACHE`` or ``~/.cache/servocon``), keyed by a hash of
what the block is built from (the serialized step equations, the LU's row order, ``w(t)``, the conditions) and
of the code that builds it (servocon's source files and version, CasADi's version), so a second run of the same
structure starts without compiling, or building the block.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, fields
from pathlib import Path

import casadi as ca
import numpy as np

from servocon.solvers.buffered import BufferedFunction
from servocon.solvers.compiled_step import (
    FRESH_AFTER_FAILURE,
    STALE_ITERATIONS,
    STALE_RTOL,
    StepEquations,
    history_depth,
    predictor_jacobian,
    stateless_step_function,
    step_function,
)
from servocon.solvers.static_lu import StaticLU, static_pivots
from servocon.solvers.step_scaling import StepScaling, batch_scales, step_scales
from servocon.symbolic import background
from servocon.symbolic.cache import cache_directory, package_digest
from servocon.symbolic.cache_usage import make_room
from servocon.symbolic.jit import compile_to, compiler_available, flag_rule, jit_options, processor
from servocon.symbolic.libraries import SUFFIX, load_compiled
from servocon.version import __version__

__all__ = [
    "BLOCK",
    "CHUNK",
    "FAILURE_RESIDUAL",
    "STALE_ITERATIONS",
    "STALE_RTOL",
    "BlockRun",
    "CompiledLoop",
    "StaticLU",
    "StepScaling",
    "compiled_block",
    "compilations",
    "history_depth",
    "run_blocks",
    "static_pivots",
    "stateless_step_function",
    "batch_scales",
    "step_scales",
]

# Steps per compiled call: large enough that the overhead of one call, about
# the cost of one step, vanishes, small enough that the last, partly used
# block wastes little.  The crane's default 4500 steps compute 4608 at 512
# (5120 at 1024: its loop took 7-9 % longer, benchmarks/auto.py's run_many 5 %);
# a block boundary is a chunk boundary, so the steps are the same bits.
BLOCK = 512
# Steps unrolled per chunk: the carried inverse Jacobian (n^2 numbers) is
# stored once per chunk, not once per step.
CHUNK = 32
# The block's function name: its library defines it by this name, and is loaded by it (symbolic.libraries).
BLOCK_NAME = "bdf_block"
# A step whose backward error after Newton exceeds this has failed: the Python
# loop takes over and reports it.
FAILURE_RESIDUAL = 1e-10

_MEMORY: dict[str, ca.Function] = {}
# Blocks built in this process (created for the virtual machine or compiled to machine code): a block
# loaded from the memory or disk cache is not counted.
_BUILT = {"blocks": 0}


def compilations() -> int:
    """The number of compiled blocks built in this process so far (cache hits excluded)."""
    return _BUILT["blocks"]


def _chunk(eq: StepEquations, jacobian: ca.Function, lu: StaticLU | None, conditions=None) -> ca.Function:
    """``CHUNK`` steps unrolled: ``(H, fresh, J_inv, J_abs, W, inv_dt, data) -> (H, fresh, J_inv, J_abs, X, E,
    K, C)`` (``C``: the values of ``conditions(x, data)`` at each step, none without ``conditions``).

    The steps share ``J_inv`` and ``J_abs``; if any of them had to evaluate its Jacobian, they are
    replaced at the end of the chunk by those at the predictor of the next step (unless no step of the
    next chunk will use them)."""
    n, depth, n_w = eq.n, eq.depth, eq.n_exogenous
    step = step_function(eq, lu)
    H, fresh, inv_dt = ca.MX.sym("H", n * depth), ca.MX.sym("fresh", 2), ca.MX.sym("inv_dt")
    data = ca.MX.sym("data", eq.n_data)
    J_inv, J_abs = ca.MX.sym("J_inv", n, n), ca.MX.sym("J_abs", n, n)
    W = ca.MX.sym("W", n_w, CHUNK)
    H_j, fresh_j = H, fresh
    X, E, K, C = [], [], [], []
    for j in range(CHUNK):
        H_j, fresh_j, x, error, jacobians = step(H_j, fresh_j, J_inv, J_abs, W[:, j], inv_dt, data)
        X.append(x)
        E.append(error)
        K.append(jacobians)
        C.append(conditions(x, data) if conditions is not None else ca.MX(0, 1))
    K = ca.horzcat(*K)
    H_, w_, inv_dt_ = ca.MX.sym("H", n * depth), ca.MX.sym("w", n_w), ca.MX.sym("inv_dt")
    data_ = ca.MX.sym("data", eq.n_data)
    J_inv_, J_abs_ = ca.MX.sym("J_inv", n, n), ca.MX.sym("J_abs", n, n)
    inputs = [H_, w_, inv_dt_, data_, J_inv_, J_abs_]
    keep = ca.Function("keep", inputs, [J_inv_, J_abs_])
    J = jacobian(H_, w_, inv_dt_, data_)
    inverse = ca.inv(ca.densify(J)) if lu is None else lu.inverse(lu.factor(J))
    renew = ca.Function("renew", inputs, [ca.densify(inverse), ca.densify(ca.fabs(J))])
    # Renewed if a step of this chunk evaluated its Jacobian and the next chunk will try the inverse.
    needed = ca.logic_and(ca.sum2(K) > 0, fresh_j[0] < CHUNK)
    J_inv_next, J_abs_next = ca.Function.if_else("renew_if_used", renew, keep)(
        needed, H_j, W[:, CHUNK - 1], inv_dt, data, J_inv, J_abs
    )
    return ca.Function(
        "bdf_chunk",
        [H, fresh, J_inv, J_abs, W, inv_dt, data],
        [H_j, fresh_j, J_inv_next, J_abs_next, ca.horzcat(*X), ca.horzcat(*E), K, ca.horzcat(*C)],
    )


def _built_from(
    eq: StepEquations,
    pivots: tuple[int, ...] | None,
    exogenous: ca.Function | None,
    n_trajectory: int,
    conditions: ca.Function | None,
) -> str:
    """What a block's cache keys hash (made once: the machine-code key and the key of the loop that runs are both
    made from it): everything the block is built from -- every field of the step equations (their functions
    serialized), the static LU's row order, ``w(t)``, the size of the trajectory's data, the validity
    conditions -- and the code that builds it from them: servocon's source files (:func:`_chunk`, the steps of
    :mod:`servocon.solvers.compiled_step`, the static LU), servocon's and CasADi's versions.  The same inputs
    give the same block, so its machine code is found without building the block (its unrolled chunk took
    most of a warm ``servocon solve``'s setup) and serializing it."""
    parts = [f"servocon {__version__}|casadi {ca.__version__}", package_digest(), repr(pivots), repr(n_trajectory)]
    for item in fields(eq):
        value = getattr(eq, item.name)
        if isinstance(value, ca.Function):
            parts.append(f"{item.name}={value.serialize()}")
        elif type(value) is int:
            parts.append(f"{item.name}={value}")
        else:  # a new kind of field: say how it enters the key
            raise TypeError(f"a block's cache key has no text for the step equations' {item.name}")
    parts.extend("" if function is None else function.serialize() for function in (exogenous, conditions))
    return "\x00".join(parts)  # a separator that no part contains


def _key(built_from: str, jit: bool) -> str:
    text = built_from + f"|{BLOCK}|{CHUNK}|{jit}|{flag_rule()}|{processor() if jit else ''}"
    return hashlib.sha256(text.encode()).hexdigest()[:24]


@dataclass(frozen=True)
class CompiledLoop:
    """A compiled block of ``BLOCK`` steps, the Jacobian function that starts it, and whether the block is
    machine code.

    ``block``: ``(H0, fresh, J_inv, J_abs, W, inv_dt, data, trajectory) -> (H, fresh, J_inv, J_abs, X, E, K,
    C)`` (``X``, ``E``, ``K``, ``C``: states, backward errors, Jacobian evaluations and the values of the model's
    validity conditions at each step; ``data``: the model
    parameters, row and column scales; ``trajectory``: the trajectory's data).  With ``exogenous`` (the
    template ``(t, trajectory) -> w``), ``W`` is the ``1 x BLOCK`` row of step times and the block evaluates
    ``exogenous`` at them; otherwise ``W`` holds the ``n_w x BLOCK`` exogenous data.  ``jacobian``:
    :func:`~servocon.solvers.compiled_step.predictor_jacobian` of the same step equations; ``pivots``: the
    row order of the static LU (None: sparse QR only).
    """

    block: ca.Function
    jacobian: ca.Function
    machine_code: bool
    exogenous: ca.Function | None
    pivots: tuple[int, ...] | None
    n_data: int
    # compiled="auto" on a virtual-machine block: the disk entry its machine code is being compiled to in the
    # background (see upgraded), and what the background compile did or why there is none (the provenance).
    pending: Path | None = None
    note: str = ""
    _maps: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def mapped(self, runs: int, threads: int) -> ca.Function:
        """The block over ``runs`` runs side by side (CasADi ``map`` on ``threads`` threads), built once per
        number of runs and threads."""
        if (runs, threads) not in self._maps:
            self._maps[(runs, threads)] = self.block.map(runs, "thread", threads)
        return self._maps[(runs, threads)]


def compiled_block(
    eq: StepEquations,
    pivots: tuple[int, ...] | None,
    exogenous: ca.Function | None = None,
    n_trajectory: int = 0,
    jit: bool | str | None = True,
    conditions: ca.Function | None = None,
) -> CompiledLoop:
    """The compiled loop of the step equations ``eq`` with the static LU's row order ``pivots``;
    ``exogenous``: ``(t, trajectory data) -> w``, evaluated in the block, of ``n_trajectory`` data;
    ``conditions``: ``(x, data) -> values`` evaluated at every step (the block's last output).
    ``jit=None``: machine code if it is already cached, else the virtual machine; ``jit="auto"``: as None, and
    a virtual-machine block is compiled to machine code in the background
    (:func:`servocon.solvers.compiled_auto.upgraded` then has it)."""
    n, depth = eq.n, eq.depth
    jacobian = predictor_jacobian(eq)
    lu = StaticLU.maybe(eq.J.sparsity_out(0), pivots)
    pivots = pivots if lu is not None else None

    auto = jit == "auto"
    built_from = _built_from(eq, pivots, exogenous, n_trajectory, conditions)
    machine = _key(built_from, True)
    machine_path = cache_directory() / f"bdf-{machine}{SUFFIX}"

    def loop(block, machine_code, note=""):
        if auto and not machine_code:  # the virtual machine now; machine code compiled in the background
            if not compiler_available():
                return CompiledLoop(block, jacobian, False, exogenous, pivots, eq.n_data, None, background.NO_COMPILER)
            started = background.start_on_second_run(block, machine_path, jit_options("", block))
            if started == "started":
                make_room(machine_path.parent)
            note = background.NOTES[started]
            return CompiledLoop(block, jacobian, False, exogenous, pivots, eq.n_data, machine_path, note)
        return CompiledLoop(block, jacobian, machine_code, exogenous, pivots, eq.n_data, None, note)

    if jit is None or auto:
        jit = machine in _MEMORY or machine_path.exists()
    jit = bool(jit) and compiler_available()
    key = _key(built_from, jit)
    if key in _MEMORY:
        return loop(_MEMORY[key], jit, "machine code from this process's memory" if jit else "")
    path = cache_directory() / f"bdf-{key}{SUFFIX}"
    if jit and path.exists():
        try:
            block = load_compiled(path, BLOCK_NAME)
            _MEMORY[key] = block
            return loop(block, jit, "machine code from the disk cache")
        except RuntimeError:
            path.unlink(missing_ok=True)  # a stale or partial file: rebuild it
    chunk = _chunk(eq, jacobian, lu, conditions)
    chunks = BLOCK // CHUNK
    chain = chunk.mapaccum("bdf_chain", chunks, [0, 1, 2, 3], [0, 1, 2, 3])
    H, fresh, inv_dt = ca.MX.sym("H", n * depth), ca.MX.sym("fresh", 2), ca.MX.sym("inv_dt")
    data = ca.MX.sym("data", eq.n_data)
    trajectory = ca.MX.sym("trajectory", n_trajectory)
    J_inv, J_abs = ca.MX.sym("J_inv", n, n), ca.MX.sym("J_abs", n, n)
    if exogenous is not None:
        W = ca.MX.sym("T", 1, BLOCK)
        values = exogenous.map(BLOCK)(W, ca.repmat(trajectory, 1, BLOCK))
    else:
        W = values = ca.MX.sym("W", eq.n_exogenous, BLOCK)
    Hs, freshs, J_invs, J_abss, X, E, K, C = chain(
        H, fresh, J_inv, J_abs, values, ca.repmat(inv_dt, 1, chunks), ca.repmat(data, 1, chunks)
    )
    outputs = [Hs[:, -1], freshs[:, -1], J_invs[:, -n:], J_abss[:, -n:], X, E, K, C]
    inputs = [H, fresh, J_inv, J_abs, W, inv_dt, data, trajectory]
    block = ca.Function(BLOCK_NAME, inputs, outputs)  # the virtual machine's; its size chooses the flags
    if jit:  # as every compile of a block: its library to the disk cache, loaded from there
        block = compile_to(block, path)
    _BUILT["blocks"] += 1
    _MEMORY[key] = block
    return loop(block, jit, "machine code compiled for this run" if jit else "")


_BUFFERED: dict[int, tuple] = {}


def _buffered(loop: CompiledLoop) -> dict:
    """The loop's Jacobian and exogenous template called through buffers (no conversions per run),
    built once per loop."""
    key = id(loop.block)
    if key not in _BUFFERED or _BUFFERED[key][0] is not loop.block:
        functions = {"jacobian": BufferedFunction(loop.jacobian)}
        if loop.exogenous is not None:
            functions["exogenous"] = BufferedFunction(loop.exogenous)
        _BUFFERED[key] = (loop.block, functions)  # the block is kept so that its id is not reused
    return _BUFFERED[key][1]


@dataclass
class BlockRun:
    """States, backward errors and Jacobian evaluations of the steps run by :func:`run_blocks`."""

    x: np.ndarray
    errors: np.ndarray
    jacobians: np.ndarray


def run_blocks(
    loop: CompiledLoop,
    history: np.ndarray,
    times: np.ndarray,
    dt: float,
    data: np.ndarray,
    trajectory: np.ndarray,
    exogenous=None,
    progress=None,
) -> BlockRun:
    """The steps to ``times`` (spaced by ``dt``) from ``history`` (``depth x n``: ``x_n, x_{n-1}, ...``),
    stopping after the block with the first failed step.  ``data``: model parameters, row and column scales
    (see :class:`~servocon.solvers.compiled_step.StepEquations`); ``trajectory``: the trajectory's data for
    the block's exogenous template; ``exogenous(t)``: the system's, where the block has no template.

    The first step starts from the inverse (by LAPACK: CasADi's QR refuses the badly conditioned step
    Jacobians of small ``dt`` as singular) of the Jacobian at its predictor.  The last block is filled up
    with steps beyond ``times[-1]`` on the continued grid (the prescribed motion goes on there; held values
    would be inconsistent and fail), and discarded.  The block's inputs and outputs are numpy arrays bound
    once to a CasADi function buffer (column-major, as CasADi stores dense matrices), so a block costs no
    conversions.
    """
    depth, n = history.shape
    steps = len(times)
    data = np.ascontiguousarray(data, dtype=float)
    trajectory = np.ascontiguousarray(trajectory, dtype=float)
    W = np.zeros((loop.block.size1_in(4), BLOCK), order="F")
    buffered = _buffered(loop)
    if loop.exogenous is None:
        w0 = exogenous(times[:1])[0]
    else:
        w0 = buffered["exogenous"](times[0], trajectory)[0].ravel().copy()
    J = buffered["jacobian"](history.ravel(), w0, 1.0 / dt, data)[0].copy()  # dense
    try:
        J_inv = np.linalg.inv(J)
    except np.linalg.LinAlgError:
        return BlockRun(np.empty((steps, n)), np.full(steps, np.inf), np.zeros(steps))  # singular: failed
    arguments = [
        history.ravel().copy(),
        np.array([0.0, FRESH_AFTER_FAILURE]),  # (countdown, wait): see step_function
        np.asfortranarray(J_inv),
        np.asfortranarray(np.abs(J)),
        W,
        np.array([1.0 / dt]),
        data,
        trajectory,
    ]
    results = [
        np.zeros(n * depth),
        np.zeros(2),
        np.zeros((n, n), order="F"),
        np.zeros((n, n), order="F"),
        np.zeros((n, BLOCK), order="F"),
        np.zeros(BLOCK),
        np.zeros(BLOCK),
        np.zeros(loop.block.size_out(7), order="F"),  # condition values (unused here: see postprocess)
    ]
    buffer, evaluate = loop.block.buffer()
    for i, array in enumerate(arguments):
        buffer.set_arg(i, memoryview(array.reshape(-1, order="F")))
    for i, array in enumerate(results):
        buffer.set_res(i, memoryview(array.reshape(-1, order="F")))
    X = np.empty((steps, n))
    errors = np.full(steps, np.inf)
    jacobians = np.zeros(steps)
    for start in range(0, steps, BLOCK):
        stop = min(start + BLOCK, steps)
        grid = times[start] + dt * np.arange(BLOCK)
        grid[: stop - start] = times[start:stop]
        W[:] = grid if loop.exogenous is not None else exogenous(grid).T
        evaluate()
        if buffer.ret() != 0:
            break  # the virtual machine raised (e.g. a singular Jacobian): these steps failed
        X[start:stop] = results[4][:, : stop - start].T
        errors[start:stop] = results[5][: stop - start]
        jacobians[start:stop] = results[6][: stop - start]
        if not np.all(errors[start:stop] <= FAILURE_RESIDUAL):
            break
        for carried, result in zip(arguments[:4], results[:4], strict=True):
            carried[...] = result
        if progress is not None:
            progress(stop)
    return BlockRun(X, errors, jacobians)
