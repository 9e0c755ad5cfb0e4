"""Fixed-step BDF over whole blocks of steps in one compiled call.

The step equations ``F(x, (alpha_0 x + sum_j alpha_j x_{n+1-j}) / dt, w) = 0``
are solved by CasADi's ``fast_newton`` rootfinder (exact Jacobian, dense QR,
code-generation ready); ``mapaccum`` chains ``BLOCK`` steps, and the chain is
compiled to machine code with the system C compiler (CasADi ``jit``), so a
block of steps costs one call with no Python in the loop.  Each step also
returns its scaled residual after Newton, so a failure is reported with its
time, as in the Python loop.

Without ``jit`` the chain runs in CasADi's virtual machine (no compile time;
about 10x faster than the Python loop); with ``jit`` it is machine code
(another ~5x; about 0.5-2 s of compiling).  Machine-code blocks are cached in
memory and on disk (``$SERVOCON_CACHE`` or ``~/.cache/servocon``), keyed by
a hash of the serialized step function, so a second run of the same problem
starts without compiling.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from servocon.solvers.bdf import bdf_coefficients
from servocon.solvers.newton import state_scale
from servocon.solvers.system import ImplicitSystem

# Steps per compiled call: large enough that the call overhead vanishes
# (~1 us per call against ~0.3-2 us per step), small enough that the last,
# partly used block wastes little.
BLOCK = 1024
# Newton inside the compiled step: scaled residual and step tolerances (at
# rounding level: the compiled loop must give the Python loop's answer) and the
# iteration limit.  The predictor is O(dt^2) accurate and Newton quadratic, so
# 2-3 iterations reach rounding; a 4th only re-measures noise (the crane: 7.6 ->
# 4.4 us/step from 12 to 3-4 iterations, same solution).  A step that needs more
# fails the residual test below and the Python loop takes over.
ABSTOL = 1e-15
ABSTOL_STEP = 1e-13
MAX_ITERATIONS = 4
# A step whose scaled residual after Newton exceeds this has failed (rounding
# leaves 1e-17 .. 1e-14, from the two-mass system to the 20-link arm).
FAILURE_RESIDUAL = 1e-10

_MEMORY: dict[str, ca.Function] = {}


def cache_directory() -> Path:
    return Path(os.environ.get("SERVOCON_CACHE", Path.home() / ".cache" / "servocon"))


def compiler_available() -> bool:
    return shutil.which(os.environ.get("CC", "gcc")) is not None


def step_function(system: ImplicitSystem, order: int, row_scale: np.ndarray, column_scale: np.ndarray) -> ca.Function:
    """``(H, w, inv_dt) -> (H_next, residual)``; ``H`` stacks ``x_n, x_{n-1}, ...`` (``order`` states).

    Newton works on ``xi = x / column_scale`` with the rows scaled by ``row_scale``, so its absolute
    tolerances are relative ones: the step test stops at the rounding floor after 2-3 iterations
    instead of running into the iteration limit on large systems.
    """
    n, nw = system.n, system.n_exogenous
    alpha = bdf_coefficients(order)
    H = ca.MX.sym("H", n * order)
    w = ca.MX.sym("w", nw)
    inv_dt = ca.MX.sym("inv_dt")
    xi = ca.MX.sym("xi", n)
    D = ca.DM(column_scale)
    x = D * xi
    history = [H[j * n : (j + 1) * n] for j in range(order)]
    xdot = inv_dt * (alpha[0] * x + sum(a * h for a, h in zip(alpha[1:], history, strict=True)))
    G = ca.DM(row_scale) * system.residual(x, xdot, w)
    parameters = ca.vertcat(H, w, inv_dt)
    rootfinder = ca.rootfinder(
        "newton",
        "fast_newton",
        {"x": xi, "p": parameters, "g": G},
        # Failures are detected from the returned residual (and reported by the Python loop).
        {"abstol": ABSTOL, "abstolStep": ABSTOL_STEP, "max_iter": MAX_ITERATIONS, "error_on_fail": False},
    )
    guess = 2 * history[0] - history[1] if order > 1 else history[0]
    xi_new = rootfinder(guess / D, parameters)
    residual = ca.norm_inf(ca.Function("g", [xi, parameters], [G])(xi_new, parameters))
    x_new = D * xi_new
    H_next = ca.vertcat(x_new, H[: n * (order - 1)]) if order > 1 else x_new
    return ca.Function("bdf_step", [H, w, inv_dt], [H_next, residual])


def step_scales(system: ImplicitSystem, order: int, history: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Row scales (inverse row max-norms of the step Jacobian) and column scales (state magnitudes)
    at the start, for :func:`step_function`."""
    from servocon.solvers.bdf import bdf_step_function

    x = history[0]
    alpha0 = float(bdf_coefficients(order)[0])
    _, J = bdf_step_function(system)(x, alpha0 / dt, np.zeros_like(x), np.zeros(system.n_exogenous))
    rows = np.max(np.abs(np.array(J)), axis=1)
    rows[rows == 0] = 1.0
    return 1.0 / rows, state_scale(*history)


def _key(step: ca.Function, order: int, jit: bool) -> str:
    return hashlib.sha256((step.serialize() + f"|{order}|{BLOCK}|{jit}").encode()).hexdigest()[:24]


def compiled_block(
    system: ImplicitSystem, order: int, row_scale: np.ndarray, column_scale: np.ndarray, jit: bool | None = True
) -> tuple[ca.Function, bool]:
    """``(H0, W, inv_dt) -> (H, residuals)`` over ``BLOCK`` steps (``W`` is ``n_w x BLOCK``), and whether
    it is machine code.  ``jit=None``: machine code if it is already cached, else the virtual machine."""
    step = step_function(system, order, row_scale, column_scale)
    if jit is None:
        machine = _key(step, order, True)
        jit = machine in _MEMORY or (cache_directory() / f"bdf-{machine}.casadi").exists()
    jit = bool(jit) and compiler_available()
    key = _key(step, order, jit)
    if key in _MEMORY:
        return _MEMORY[key], jit
    path = cache_directory() / f"bdf-{key}.casadi"
    if jit and path.exists():
        try:
            block = ca.Function.load(str(path))
            _MEMORY[key] = block
            return block, jit
        except RuntimeError:
            path.unlink(missing_ok=True)  # a stale or partial file: rebuild it
    chain = step.mapaccum("bdf_block", BLOCK, [0], [0])
    H = ca.MX.sym("H", system.n * order)
    W = ca.MX.sym("W", system.n_exogenous, BLOCK)
    inv_dt = ca.MX.sym("inv_dt")
    options = {}
    scratch = None
    if jit and compiler_available():
        # CasADi writes the generated C and the object files to the working directory
        # unless told otherwise: keep them in a scratch directory that is removed.
        scratch = tempfile.mkdtemp(prefix="servocon-jit-")
        options = {
            "jit": True,
            "compiler": "shell",
            "jit_options": {
                "compiler": os.environ.get("CC", "gcc"),
                "flags": ["-O2"],
                "verbose": False,
                "directory": scratch + os.sep,
            },
            "jit_name": "bdf_block",
            "jit_serialize": "embed",
            "jit_temp_suffix": True,
            "jit_cleanup": False,  # the scratch directory is removed below
        }
    Hs, residuals = chain(H, W, ca.repmat(inv_dt, 1, BLOCK))
    try:
        block = ca.Function("bdf_block", [H, W, inv_dt], [Hs, residuals], options)
        if options:
            # Serialize with the machine code embedded, then load that copy: it no longer
            # needs the scratch files, and the disk cache holds the same bytes.
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as handle:
                temporary = Path(handle.name)
            try:
                block.save(str(temporary))
                os.replace(temporary, path)  # atomic: a reader never sees half a file
            finally:
                temporary.unlink(missing_ok=True)
            block = ca.Function.load(str(path))
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    _MEMORY[key] = block
    return block, jit


def run_blocks(
    block: ca.Function, history: np.ndarray, exogenous: np.ndarray, dt: float, progress=None
) -> tuple[np.ndarray, np.ndarray]:
    """States and scaled residuals of ``len(exogenous)`` steps from ``history`` (``order x n``)."""
    order, n = history.shape
    steps = exogenous.shape[0]
    X = np.empty((steps, n))
    R = np.empty(steps)
    H = history.ravel()
    for start in range(0, steps, BLOCK):
        stop = min(start + BLOCK, steps)
        W = np.zeros((exogenous.shape[1], BLOCK))
        W[:, : stop - start] = exogenous[start:stop].T
        W[:, stop - start :] = exogenous[stop - 1][:, None]  # padding steps, discarded
        Hs, residuals = block(H, W, 1.0 / dt)
        Hs = np.array(Hs)
        X[start:stop] = Hs[:n, : stop - start].T
        R[start:stop] = np.array(residuals).ravel()[: stop - start]
        H = Hs[:, stop - start - 1]
        if not np.all(R[start:stop] <= FAILURE_RESIDUAL):
            break
        if progress is not None:
            progress(stop)
    return X, R
