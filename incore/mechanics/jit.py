"""How the step's loops are compiled: `kernel`, numba's njit without reference counting.

Numba's runtime (NRT) counts the references to every array a function holds. A helper inlined
into a loop (inline="always") receives its arrays as new variables, and each one costs an atomic
increment on the way in and a decrement on every way out, per call: in the narrow phase a dozen
arrays a polygon pair, half of detection's time; in the NLGS sweep 8 % of it (perf, 950 grains;
docs/performance/constant-factors.md). Numba's pruning pass removes such pairs only within one
basic block, and the helpers' loops and early returns spread them over many.

A kernel that allocates no array and returns none holds only arrays its caller owns, so there is
nothing to count: `kernel` compiles it with the runtime off (numba's `_nrt=False`), the code and
its arithmetic otherwise unchanged: the same bits. Numba refuses, when it compiles, a kernel that
allocates or returns an array, and a plain njit function a kernel calls inherits the setting
(it is compiled for the kernel without counting too: it must not allocate either, hence
residual.velocity_residual's e=None). The functions that allocate (the step, nlgs, the
detection's grid, the tables, the warm start) keep plain `njit`; the step compiles every
kernel, and tests/test_step_stages.py checks that the per-contact loops are kernels.
"""
from __future__ import annotations

from numba import njit


def kernel(fn=None, **options):
    """@kernel or @kernel(parallel=…): njit(cache=True) without reference counting (above)."""
    jit = njit(cache=True, _nrt=False, **options)
    return jit if fn is None else jit(fn)
