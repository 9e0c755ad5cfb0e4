"""Everything the post-processing of a solve needs from the model, at every row of a motion, in one compiled
call: outputs ``Phi, H, h``, the terms ``M, k, g, B`` of eq. (1), the accelerations ``a = M^-1 (g - k + B u)``,
the scaled decoupling matrix of :mod:`servocon.analysis.singularity` and the values of the model's conditions
(:mod:`servocon.model.conditions`).

Evaluated in numpy (batched LAPACK calls on 2 x 2 and 3 x 3 matrices, dominated by their per-matrix overhead)
these are slower than the pointwise CasADi function mapped over the rows, in CasADi's virtual machine and far
more in machine code (:mod:`servocon.symbolic.jit`).  Inputs are bound
to the callers' row-major arrays and every output is written, transposed, straight into a fresh row-major
array: no conversion and no copy.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np

from servocon.symbolic.jit import machine_code

BLOCK = 1024  # rows per compiled call: the per-call overhead is then negligible; a map over all rows
# of a function in machine code costs more per row in calls than the crane's row itself.


def without_subnormals(x: np.ndarray) -> np.ndarray:
    """``x`` with its subnormal numbers (below 2.2e-308, e.g. the velocities a BDF loop leaves at rest, ~1e-320)
    replaced by zeros: each operation on one costs ~100 cycles on x86 (they made the crane's call 10x slower),
    and a term changes by less than 1e-308 of its size."""
    subnormal = (np.abs(x) < np.finfo(float).tiny) & (x != 0)
    return np.where(subnormal, 0.0, x) if subnormal.any() else x


def zero_subnormals(x: np.ndarray) -> np.ndarray:
    """Sets the subnormal numbers of ``x`` (an array of the caller's own) to zero, in place, as
    :func:`without_subnormals` (a zero's sign does not matter to any term); returns ``|x|`` as it is then, for
    the caller's maxima."""
    magnitude = np.abs(x)
    small = magnitude < np.finfo(float).tiny
    if small.any():
        np.putmask(x, small, 0.0)
        np.putmask(magnitude, small, 0.0)
    return magnitude


def _row_items(x: np.ndarray, width: int) -> np.ndarray | None:
    """The first ``width`` doubles of each row of ``x`` (a view of a row-major array, its rows' values adjacent)
    as one item per row, where they lie so in ``x``'s base array, else None.  Copied item by item, such rows are
    one strided copy of ``8 width`` bytes each: numpy copies a narrow 2-d array row by row, one inner loop of
    ``width`` numbers per row, at about twice the time (a Result's ``q``, ``v`` and ``u`` are column views of its
    loop's state array)."""
    base = x.base
    if x.dtype != float or x.ndim != 2 or not x.shape[0] or x.strides[1] != x.itemsize:
        return None
    if not isinstance(base, np.ndarray) or not base.flags.c_contiguous:
        return None
    offset = x.__array_interface__["data"][0] - base.__array_interface__["data"][0]
    if offset < 0 or offset + (x.shape[0] - 1) * x.strides[0] + width * x.itemsize > base.nbytes:
        return None
    item = np.dtype((np.void, width * x.itemsize))
    return np.ndarray((x.shape[0],), dtype=item, buffer=base, offset=offset, strides=(x.strides[0],))


def copy_rows(x: np.ndarray, out: np.ndarray, width: int | None = None) -> bool:
    """Copy the first ``width`` columns' worth of each row of ``x`` (default: its own columns) into the
    C-contiguous ``out`` item by item (:func:`_row_items`); False where ``x``'s rows do not lie so."""
    width = x.shape[1] if width is None else width
    items = _row_items(x, width)
    if items is None:
        return False
    out.view(items.dtype).reshape(out.shape[0])[...] = items
    return True


def same_view(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether ``a`` and ``b`` are the same numbers in the same memory: the same address, shape, strides and
    type (two views of one array; a copy is another array, even with equal values)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.size == 0 or b.size == 0:
        return a.shape == b.shape
    return (
        a.__array_interface__["data"][0] == b.__array_interface__["data"][0]
        and a.shape == b.shape
        and a.strides == b.strides
        and a.dtype == b.dtype
    )


def joined_motion(Q: np.ndarray, V: np.ndarray, magnitude: bool = False):
    """``[q, v]`` as one C-contiguous array ``(N, 2 f)`` of its own, its subnormal numbers zero
    (:func:`zero_subnormals`): one copy where ``V``'s columns follow ``Q``'s in one array (a loop's state array,
    whose column views a Result's ``q`` and ``v`` are).  ``magnitude``: also its ``|[q, v]|``, as
    ``(motion, magnitude)``."""
    N, f = Q.shape
    motion = np.empty((N, 2 * f))
    adjacent = Q.strides == V.strides and (
        V.__array_interface__["data"][0] == Q.__array_interface__["data"][0] + f * Q.itemsize
    )
    if not (adjacent and Q.base is not None and Q.base is V.base and copy_rows(Q, motion, 2 * f)):
        motion[:, :f], motion[:, f:] = Q, V
    magnitudes = zero_subnormals(motion)
    return (motion, magnitudes) if magnitude else motion


class Rows:
    """A pointwise CasADi function of ``(x_1, ..., x_n, p)`` evaluated at every row of arrays ``(N, n_i)``
    with the same ``p``; each output (``rows x cols``) as a C-contiguous array ``(N, rows, cols)``.

    The function is mapped over ``BLOCK`` rows (in machine code where cached or asked for) and called on
    consecutive blocks of the caller's arrays; fewer than ``BLOCK`` rows go through a padded copy."""

    def __init__(self, pointwise: ca.Function):
        # MX where the function has no SX form (a piecewise trajectory's interval lookup, casadi.low)
        inputs = pointwise.sx_in() if pointwise.is_a("SXFunction") else pointwise.mx_in()
        outputs = pointwise.call(inputs)
        self.shapes = [o.shape for o in outputs]
        self.n_rows = len(inputs) - 1
        # Transposed and dense: a mapped c x r output is c x (r N), column-major, i.e. row-major (N, r, c).
        row = ca.Function(pointwise.name(), inputs, [ca.densify(o.T) for o in outputs], {"cse": True})
        mapped = row.map(f"{pointwise.name()}_block", "serial", BLOCK, [self.n_rows], [])
        arguments = mapped.mx_in()
        self.block = ca.Function(mapped.name(), arguments, mapped.call(arguments))
        # A buffer holds the pointers bound to it and its function's work memory: each thread has its own (two
        # threads running one plan bound and evaluated one shared buffer, and crashed the process).
        self._local = threading.local()

    def _buffer(self, jit: bool | None):
        buffers = getattr(self._local, "buffers", None)
        if buffers is None:  # this thread's first call
            buffers = self._local.buffers = {}
        if jit is None and True in buffers:  # compiled since: machine code from now on
            jit = True
        if jit not in buffers:
            function = machine_code(self.block, jit)
            if jit == "auto" and function is self.block:  # compiling in the background: ask again next time
                return function.buffer()
            buffers[jit] = (function, *function.buffer())  # the function is kept alive with its buffer
        return buffers[jit][1:]

    @staticmethod
    def _evaluate(buffer, evaluate, arguments, results) -> None:
        for i, x in enumerate(arguments):
            buffer.set_arg(i, memoryview(x.reshape(-1)))
        for i, x in enumerate(results):
            buffer.set_res(i, memoryview(x.reshape(-1)))
        evaluate()

    def __call__(self, *rows: np.ndarray, p: np.ndarray, jit: bool | None = None) -> list[np.ndarray]:
        buffer, evaluate = self._buffer(jit)
        N = rows[0].shape[0]
        # Every bound array is held by a local until the last evaluation: the buffer keeps only pointers.
        rows = [np.ascontiguousarray(x, dtype=float) for x in rows]
        p = np.ascontiguousarray(p, dtype=float).reshape(-1)
        buffer.set_arg(self.n_rows, memoryview(p))
        results = [np.empty((N, r, c)) for r, c in self.shapes]
        if N == 0:
            return results
        if N < BLOCK:  # one block, padded with copies of the last row
            padded = [np.concatenate([x, np.repeat(x[-1:], BLOCK - N, axis=0)]) for x in rows]
            tails = [np.empty((BLOCK, r, c)) for r, c in self.shapes]
            self._evaluate(buffer, evaluate, padded, tails)
            for result, tail in zip(results, tails, strict=True):
                result[:] = tail[:N]
            return results
        # Whole blocks; the last one ends at row N and overlaps the one before (its rows are evaluated twice,
        # to the same numbers), so that no row is copied.  Each block's arguments are slices of one memoryview
        # of each whole array (no numpy slice, reshape and view per argument and block).
        arrays = [(memoryview(x.reshape(-1)), x.size // N) for x in (*rows, *results)]
        set_arg, set_res, n_rows = buffer.set_arg, buffer.set_res, len(rows)
        for start in [*range(0, N - BLOCK, BLOCK), N - BLOCK]:
            for i, (view, width) in enumerate(arrays):
                bound = view[start * width : (start + BLOCK) * width]
                if i < n_rows:
                    set_arg(i, bound)
                else:
                    set_res(i - n_rows, bound)
            evaluate()
        return results


def _unit_rows(A):
    norms = ca.sqrt(ca.sum2(A * A))
    return A / ca.repmat(ca.if_else(norms > 0, norms, 1), 1, A.shape[1])


def accelerations_and_decoupling(M, rhs, H, B):
    """``a = M^-1 rhs`` and ``Y^ / (||H^|| ||M^^-1 B^||)`` (:func:`servocon.analysis.singularity.
    decoupling_singular_values`: its singular values are the scaled ones) as CasADi expressions, with one
    factorization of the scaled ``M^ = D M D`` (``a = D M^^-1 D rhs``).  NaN where a diagonal entry of ``M``
    is not positive (then ``M`` is singular: the caller's numpy fallbacks report it)."""
    d = ca.diag(M)
    positive = ca.mmin(d) > 0
    D = 1 / ca.sqrt(ca.if_else(d > 0, d, 1))
    Hs = _unit_rows(H * ca.repmat(D.T, H.shape[0], 1))
    Bs = _unit_rows((ca.repmat(D, 1, B.shape[1]) * B).T).T
    Z = ca.solve(M * ca.mtimes(D, D.T), ca.horzcat(D * rhs, Bs))
    X = Z[:, 1:]
    scale = ca.norm_fro(Hs) * ca.norm_fro(X)
    Y = ca.if_else(scale > 0, ca.mtimes(Hs, X) / ca.if_else(scale > 0, scale, 1), 0)
    return ca.if_else(positive, D * Z[:, 0], np.nan), ca.if_else(positive, Y, np.nan)


@dataclass(frozen=True)
class MotionValues:
    """The model along a motion (:func:`evaluate`): arrays with one row per time point."""

    Phi: np.ndarray
    H: np.ndarray
    h: np.ndarray
    A: np.ndarray
    M: np.ndarray
    k: np.ndarray
    g: np.ndarray
    B: np.ndarray
    decoupling: np.ndarray  # scaled Y (N, outputs, inputs)
    acceleration_residual: np.ndarray  # H a + h - y~''
    conditions: np.ndarray | None  # (N, conditions), None for a model without conditions
    check: np.ndarray | None = None  # (N, columns) of the check's row terms, where evaluate was given them


def _rows(problem, check_row=None) -> tuple[Rows, bool]:
    """The evaluator of the problem's compiled model (with its model's conditions), built once; with
    ``check_row`` (a function of ``(M, k, g, B, [q, v], [q', v'], u, sizes)`` giving a CasADi column), also that
    column at every row, from two more inputs: ``[q', v']`` per row and ``sizes`` after the parameters."""
    from servocon.model.conditions import compiled_conditions

    compiled = problem.compiled
    conditions = compiled_conditions(problem)

    def build():
        q, v = compiled.q, compiled.v
        motion = ca.vertcat(q, v)  # one input: the rows of joined_motion
        if check_row is None:
            p = parameters = compiled.p
        else:  # the parameters, then the sizes: one shared input
            f, n_p = q.numel(), compiled.p.numel()
            parameters = ca.SX.sym("p_sizes", n_p + 2 * f)
            p = parameters[:n_p]
        M, k, g, B = compiled.dynamics(q, v, p)
        Phi, H, h = compiled.outputs(q, v, p)
        u = ca.SX.sym("u", B.shape[1])
        y = ca.SX.sym("y", Phi.shape[0])  # y~'' at the row's time
        A, decoupling = accelerations_and_decoupling(M, g - k + ca.mtimes(B, u), H, B)
        outputs = [Phi, H, h, A, M, k, g, B, decoupling, ca.mtimes(H, A) + h - y]
        if conditions is not None:
            outputs.append(conditions(q, v, u, A, p))
        inputs = [motion, u, y]
        if check_row is not None:
            derivative = ca.SX.sym("dqdv", 2 * f)
            outputs.append(check_row(M, k, g, B, motion, derivative, u, parameters[n_p:]))
            inputs.append(derivative)
        name = "motion_terms" if check_row is None else "motion_terms_checked"
        return conditions, Rows(ca.Function(name, [*inputs, parameters], outputs))

    # The conditions' function is kept with the rows so that its id is not reused.
    key = ("motion rows", id(conditions)) if check_row is None else ("checked motion rows", id(conditions), check_row)
    return compiled.functions.get(key, build)[1], conditions is not None


def evaluate(problem, motion, U, acceleration=None, jit: bool | None = None, check=None) -> MotionValues:
    """:class:`MotionValues` at every row of ``(motion, U)`` (``motion``: ``[q, v]`` per row, as
    :func:`joined_motion` gives it), with the acceleration residual against ``acceleration`` (``y~''`` at the
    rows; where None, against zero); machine code where cached or ``jit``.  Give the rows
    :func:`without_subnormals`: the call is ~10x slower on a motion at rest otherwise.  ``check``: the
    independent check's row terms to evaluate in the same pass (an object with ``row``, the column's function
    as :func:`_rows` takes it, ``derivative``, ``[q', v']`` at the rows, and ``sizes``, ``max |q_j|`` and
    ``max |v_j|``); their values are then :attr:`MotionValues.check`."""
    rows, has_conditions = _rows(problem, None if check is None else check.row)
    if acceleration is None:
        acceleration = np.zeros((motion.shape[0], problem.compiled.outputs.size1_out(0)))
    if check is None:
        values = rows(motion, U, acceleration, p=problem.parameter_vector, jit=jit)
    else:
        p = np.concatenate([problem.parameter_vector, check.sizes])
        values = rows(motion, U, acceleration, check.derivative, p=p, jit=jit)
    return MotionValues(
        *values[:10], values[10] if has_conditions else None, values[-1][:, :, 0] if check is not None else None
    )
