"""Calling CasADi functions from Python without conversion overhead.

A CasADi ``Function`` called with numpy arrays converts every input and
output, which costs far more than a small step function itself; evaluating
through ``Function.buffer()`` into preallocated numpy arrays avoids that.
The outputs are densified so the buffers hold full column-major matrices.
"""

from __future__ import annotations

import threading

import casadi as ca
import numpy as np


class BufferedFunction:
    """``f(*inputs) -> tuple of numpy arrays`` through a CasADi function buffer.

    The returned arrays are 2-D (column vectors have shape ``(n, 1)``) and
    are reused by the next call in the same thread: copy what you keep.
    Inputs are 1-D arrays (or scalars) with the function's input sizes.
    Each thread has its own buffer and arrays (a buffer is not safe to share:
    two threads evaluating one corrupt each other's results and memory).
    """

    def __init__(self, function: ca.Function):
        if all(function.sparsity_out(i).is_dense() for i in range(function.n_out())):
            dense = function  # as it is: a wrapper would inline machine code back into the virtual machine
        else:
            inputs = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
            outputs = function.call(inputs)
            dense = ca.Function(function.name() + "_dense", inputs, [ca.densify(o) for o in outputs])
        self._dense = dense
        self._local = threading.local()

    def _bound(self) -> tuple[list[np.ndarray], tuple[np.ndarray, ...], object]:
        """This thread's input arrays, output arrays and evaluation, bound once."""
        bound = getattr(self._local, "bound", None)
        if bound is None:
            dense = self._dense
            inputs = [np.zeros(dense.numel_in(i)) for i in range(dense.n_in())]
            outputs = [np.zeros((dense.size1_out(i), dense.size2_out(i)), order="F") for i in range(dense.n_out())]
            buffer, evaluate = dense.buffer()
            for i, array in enumerate(inputs):
                buffer.set_arg(i, memoryview(array))
            for i, array in enumerate(outputs):
                buffer.set_res(i, memoryview(array.reshape(-1, order="F")))
            bound = self._local.bound = (inputs, tuple(outputs), evaluate, buffer)  # the buffer kept alive
        return bound[:3]

    def __call__(self, *args) -> tuple[np.ndarray, ...]:
        inputs, outputs, evaluate = self._bound()
        for array, value in zip(inputs, args, strict=True):
            array[:] = value
        evaluate()
        return outputs
