"""How the step's loops are compiled: `kernel`, numba's njit without reference counting.

Numba's runtime (NRT) counts the references to every array a function holds. A helper inlined
into a loop (inline="always") receives its arrays as new variables, and each one costs an atomic
increment on the way in and a decrement on every way out, per call: in the narrow phase a dozen
arrays a polygon pair, half of detection's time (perf, 950 grains;
docs/performance/constant-factors.md). Numba's pruning pass removes such pairs only within one
basic block, and the helpers' loops and early returns spread them over many.

A kernel that allocates no array and returns none holds only arrays its caller owns, so there is
nothing to count: `kernel` compiles it with the runtime off (numba's `_nrt=False`), the code and
its arithmetic otherwise unchanged: the same bits.

The rule is the author's to keep: a kernel must not allocate an array, nor return one (not even
an argument), nor call a plain njit function that does. Numba catches some of it, not all: it
refuses an allocation in the kernel's own code and in a plain njit callee that it compiles for
the kernel (a callee inherits the setting: hence residual.velocity_residual's e=None), but a
callee it finds already compiled for the same types, in the process or in the on-disk cache,
is used as it is and would leak; and an argument returned compiles, and its caller would drop a
reference it never had. tests/test_step_stages.py checks what the rule gives: the per-contact
loops are kernels, no compiled kernel returns an array, and ten steps of every solver path free
as many arrays as they allocate (numba's own counts). The functions that allocate (the step,
nlgs, the detection's grid, the tables, the warm start) keep plain `njit`, and so do the small
per-contact helpers that both kinds call (impulse.local_velocity, apply_impulse): a plain
function calling a kernel per contact pays a call each time (the warm start at 9,500 grains
0.64 → 0.75 ms), while a plain helper is compiled into each caller with the caller's setting.

The threading layer of numba's parallel regions (the coloured order's phases, threaded
detection) is GNU OpenMP when numba can load it, before TBB: OpenMP's static schedule gives a
strip to the same thread in every region, so the sweep's and the pass's strip finds its rows in
the same core's L2, where TBB's work stealing moves strips between cores from one region to the
next. Prepared 9,500 grains, two threads: 50–51 → 44–46 ms a step (docs/performance/scale.md).
The layer changes no bits (coloured.py); NUMBA_THREADING_LAYER or
NUMBA_THREADING_LAYER_PRIORITY set in the environment choose it instead.
"""
from __future__ import annotations

import os

import numba
from numba import njit

THREADING_LAYERS = "omp tbb workqueue"    # numba's choice in this order, the first that loads


def prefer_openmp():
    """Make THREADING_LAYERS numba's priority unless the environment chooses a layer; in the
    environment as well, so numba's reloads of its configuration (at a compile, when a NUMBA_
    variable changed) and child processes keep it. No effect once numba's threads run."""
    if "NUMBA_THREADING_LAYER" in os.environ or "NUMBA_THREADING_LAYER_PRIORITY" in os.environ:
        return
    os.environ["NUMBA_THREADING_LAYER_PRIORITY"] = THREADING_LAYERS
    numba.config.THREADING_LAYER_PRIORITY = THREADING_LAYERS.split()


prefer_openmp()


def kernel(fn):
    """@kernel: njit(cache=True) without reference counting (above). No parallel kernels: a
    prange reduction needs the runtime."""
    return njit(cache=True, _nrt=False)(fn)
