"""Calling CasADi functions from Python without conversion overhead.

A CasADi ``Function`` called with numpy arrays converts every input and
output, which costs far more than a small step function itself; evaluating
through ``Function.buffer()`` into preallocated numpy arrays avoids that.
The outputs are densified so the buffers hold full column-major matrices.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class BufferedFunction:
    """``f(*inputs) -> tuple of numpy arrays`` through a CasADi function buffer.

    The returned arrays are 2-D (column vectors have shape ``(n, 1)``) and
    are reused by the next call: copy what you keep.  Inputs are 1-D arrays
    (or scalars) with the function's input sizes.
    """

    def __init__(self, function: ca.Function):
        if all(function.sparsity_out(i).is_dense() for i in range(function.n_out())):
            dense = function  # as it is: a wrapper would inline machine code back into the virtual machine
        else:
            inputs = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
            outputs = function.call(inputs)
            dense = ca.Function(function.name() + "_dense", inputs, [ca.densify(o) for o in outputs])
        self._inputs = [np.zeros(dense.numel_in(i)) for i in range(dense.n_in())]
        self._outputs = [np.zeros((dense.size1_out(i), dense.size2_out(i)), order="F") for i in range(dense.n_out())]
        self._buffer, self._eval = dense.buffer()
        for i, array in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(array))
        for i, array in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(array.reshape(-1, order="F")))

    def __call__(self, *args) -> tuple[np.ndarray, ...]:
        for array, value in zip(self._inputs, args, strict=True):
            array[:] = value
        self._eval()
        return tuple(self._outputs)
