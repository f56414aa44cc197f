"""CasADi functions evaluated through fixed numpy buffers (``Function.buffer()``).

Converting arguments costs more than evaluating small compiled functions; binding
preallocated arrays once removes that overhead on the hot paths (the MCP solver's ``F`` and
Jacobian, the env's simulator step).
"""
from __future__ import annotations

import casadi as ca
import numpy as np


class BufferedFunction:
    """``fn`` with its inputs and outputs bound to preallocated arrays.

    ``inputs[i]`` holds input ``i`` and ``outputs[j]`` output ``j`` (``output`` is the first):
    their structural nonzeros in column-major order (shapes default to flat; a row-major
    ``(n, 6)`` array is CasADi's column-major ``(6, n)``; ``out_shape`` shapes the first
    output). ``f(*arrays)`` copies the given leading inputs in, evaluates and returns a copy
    of the first output; :meth:`all_outputs` returns copies of every output. A failed evaluation
    gives NaN outputs (CasADi would leave the previous ones in place). Inputs not given keep their
    last values (a parameter set once for many calls). Not thread-safe: one instance owns its
    buffers.
    """

    def __init__(self, fn: ca.Function, in_shapes=None, out_shape=None):
        self.fn = fn
        in_shapes = in_shapes or [(fn.nnz_in(i),) for i in range(fn.n_in())]
        self.inputs = [np.zeros(shape) for shape in in_shapes]
        self.outputs = [np.zeros(out_shape or (fn.nnz_out(0),))] + [np.zeros(fn.nnz_out(j)) for j in range(1, fn.n_out())]
        self.output = self.outputs[0]
        self._buffer, self._evaluate = fn.buffer()
        for i, array in enumerate(self.inputs):
            self._buffer.set_arg(i, memoryview(array))
        for j, array in enumerate(self.outputs):
            self._buffer.set_res(j, memoryview(array))

    def _run(self, arrays) -> None:
        for bound, array in zip(self.inputs, arrays):
            bound[...] = array
        self._evaluate()
        if self._buffer.ret() != 0:  # a failed evaluation leaves the outputs as they were: never stale values
            for out in self.outputs:
                out.fill(np.nan)

    def __call__(self, *arrays) -> np.ndarray:
        self._run(arrays)
        return self.output.copy()

    def all_outputs(self, *arrays) -> tuple[np.ndarray, ...]:
        """Like calling, but copies of every output."""
        self._run(arrays)
        return tuple(out.copy() for out in self.outputs)
