"""Numba kernels of one Moreau–Jean time step, on flat arrays only (layout in `layout.py`).

This module holds the step itself (`step`: one thread, the sequential NLGS order;
`step_threaded`: the same on numba's threads: detection in bands, the coloured order, and the
per-row passes of `rows.py`) and its kinematics; the stages it calls live by stage: `detect.py`
(vertices, broad and narrow phase), `solve.py` (local problem, NLGS), `memory.py` (warm start,
impulse memory) and `residual.py`.

The step (θ-method, Jean 1999; as in LMGC90):

    q_m   = q + (1−θ) h v                          predict_positions
    contacts detected at q_m                       transform_vertices, detect_contacts
    W_αα, lever arms of every contact              build_local_problem
    v_free = v + h M⁻¹ F(t + θh)                   free_velocity
    q = Hᵀ v_free + (s(g)/(θh), 0)                 free_local_velocity
    v = v_free + M⁻¹ H r_prev (matched ids)        warm_start
    nonlinear Gauss–Seidel on (W, q, μ)            nlgs (nlgs_coloured, anderson_nlgs: SolverParams)
    natural-map residual of (W, q, μ; r)           natural_map_error, velocity_residual
    q⁺ = q_m + θ h v⁺                               update_positions
    keep (pair, feature) → r for the next step     store_impulses

Unilateral constraint. A contact's gap at the end of the step is, to first order,
g⁺ = g_m + θ h u_n⁺. We impose velocity-level Signorini with the gap,

    0 ≤ r_n  ⊥  ũ_n = u_n + s(g_m) / (θ h) ≥ 0,
    s(g) = g if g > 0;  0 if −slop < g ≤ 0;  β (g + slop) if g ≤ −slop,

so a contact whose predicted gap stays open carries no impulse and a closing one stops exactly at
contact (g⁺ = 0). An overlap (g_m < 0, left by the θ-prediction after an impact: up to
(1−θ) h |u_n|) beyond the slop is removed by the fraction β per step; with β < θ this decays
without the two-step velocity-flip mode that a full correction (β = 1) excites at θ = 0.5.
Overlaps below the slop get no correction velocity, so a resting pile is not kept jittering by
the correction of its round-off overlaps (β = 0 is LMGC90's plain velocity Signorini). Friction: exact Coulomb,
|r_t| ≤ μ r_n, r_t = −μ r_n sign(u_t) when sliding. Each contact's 2×2 problem
ũ = W_αα r + b is solved exactly by cases (open / stick / slide+ / slide−).

Convergence ('Quad', as LMGC90), over the active contacts (r_n > 0), ΔV the change of a
contact's local velocity between two sweeps and WR = W_αα r:

    QuadWR   = √(Σ|WR|²/N)          QuadDV  = √(Σ|ΔV|²/N) / (QuadWR · tol)
    MeanWRR  = Σ WR·R / N            QuadDVR = √(Σ|ΔV|²|R|²/N) / (MeanWRR · tol)
    MeanDVoR = |Σ R·ΔV| / (Σ WR·R · tol)
    converged when all three are below 1.
"""
from __future__ import annotations

import hashlib
import math
import os
import sys
from pathlib import Path

import numpy as np
from numba import njit
from numba.core.registry import CPUDispatcher as Dispatcher

from . import (accel, chebyshev, closest, coloured, detect, impulse, jit, layout, memory,
               residual, rows, solve)
from .accel import anderson_nlgs
from .coloured import nlgs_coloured
from .detect import detect_contacts, transform_vertices
from .jit import kernel
from .layout import (GAP, P_BETA, P_DRIVEN, P_FAMP, P_FMEAN, P_H, P_MARGIN, P_MAXIT, P_MINIT, P_ETOL, P_OMEGA, P_RELAX,
                     P_SLOP, P_T, P_THETA, P_TOL, ST_ERROR, ST_NC, ST_OVERLAP, ORDER_COLOURED,
                     P_ORDER, P_STRIPS, P_THREADS, P_ANDERSON, ST_THREADED, P_RTOL, P_CHEB, G0, ST_RES,
                     ST_RES_MAX, ST_COULOMB)
from .rows import contact_rows, detect_contacts_threaded, step_end, vertices_and_edges
from .solve import (build_local_problem, contact_reactions, free_local_velocity,
                    natural_map_error, nlgs, store_impulses, velocity_residual, warm_start,
                    warm_start_matched)


# ----------------------------------------------------------------------------- kinematics
@kernel
def predict_positions(q, v, h, theta, qm):
    """q_m = q + (1−θ) h v."""
    c = (1.0 - theta) * h
    for i in range(q.shape[0]):
        for k in range(3):
            qm[i, k] = q[i, k] + c * v[i, k]


@kernel
def update_positions(qm, v, h, theta, q):
    """q⁺ = q_m + θ h v⁺."""
    c = theta * h
    for i in range(q.shape[0]):
        for k in range(3):
            q[i, k] = qm[i, k] + c * v[i, k]


@kernel
def free_velocity(v, invm, fext, h, driven, fdrive):
    """v_free = v + h M⁻¹ F; F = fext plus the drive force fdrive (N, along +x) on `driven`."""
    for i in range(v.shape[0]):
        for k in range(3):
            v[i, k] += h * invm[i, k] * fext[i, k]
    if driven >= 0:
        v[driven, 0] += h * invm[driven, 0] * fdrive


@kernel
def drive_force(t, fmean, famp, omega):
    """f(t) = (fmax+fmin)/2 − (fmax−fmin)/2 · sin(ω t): compressive force on the driven wall."""
    return fmean - famp * math.sin(omega * t)


# ----------------------------------------------------------------------------- the step
@njit(cache=True)
def _local_problem(q, v, invm, fext, par, qm, cint, cflt, nc, wkeys, wr, wcount, kind):
    """From the detected contacts to the start of NLGS: W, v_free, q, the warm start."""
    h = par[P_H]
    theta = par[P_THETA]
    build_local_problem(qm, invm, cint, cflt, nc)
    fdrive = -drive_force(par[P_T] + theta * h, par[P_FMEAN], par[P_FAMP], par[P_OMEGA])
    free_velocity(v, invm, fext, h, int(par[P_DRIVEN]), fdrive)
    free_local_velocity(v, cint, cflt, nc, h, theta, par[P_BETA], par[P_SLOP])
    warm_start(v, invm, cint, cflt, nc, wkeys, wr, wcount[0])


@kernel
def res_tol_velocity(par):
    """The bound P_RTOL on the accuracy measure as a residual velocity [m/s]: × G0 h."""
    return par[P_RTOL] * G0 * par[P_H]


@njit(cache=True)
def _sequential_nlgs(v, invm, cint, cflt, nc, par, stats):
    """NLGS in the detection order (solve.nlgs, with the Chebyshev semi-iteration when
    par[P_CHEB] > 0), or Anderson-accelerated (accel.py) when par[P_ANDERSON] > 0."""
    if par[P_ANDERSON] > 0.0:
        anderson_nlgs(v, invm, cint, cflt, nc, par[P_TOL], int(par[P_MINIT]), int(par[P_MAXIT]),
                      par[P_ETOL], res_tol_velocity(par), par[P_RELAX], int(par[P_ANDERSON]),
                      stats)
    else:
        nlgs(v, invm, cint, cflt, nc, par[P_TOL], int(par[P_MINIT]), int(par[P_MAXIT]),
             par[P_ETOL], res_tol_velocity(par), par[P_RELAX], stats, par[P_CHEB])


@njit(cache=True)
def _finish(q, v, par, qm, cint, cflt, nc, wkeys, wr, wcount, react, stats):
    """After NLGS: the error, q⁺, the impulse memory, the reactions and the step's statistics."""
    stats[ST_ERROR] = natural_map_error(v, cint, cflt, nc)
    s2, emax, nclosed, cex = velocity_residual(v, cint, cflt, nc, None)
    wcount[0] = store_impulses(cint, cflt, nc, q.shape[0], wkeys, wr)
    contact_reactions(cint, cflt, nc, react)
    overlap = 0.0
    for c in range(nc):
        overlap = max(overlap, -cflt[c, GAP])
    _record(q, v, par, qm, nc, s2, emax, nclosed, cex, overlap, stats)


@njit(cache=True)
def _record(q, v, par, qm, nc, s2, emax, nclosed, cex, overlap, stats):
    """The end of a step: its accuracy statistics from the residual's sums, q⁺, t + h."""
    stats[ST_RES] = math.sqrt(s2 / nclosed) / (G0 * par[P_H]) if nclosed > 0 else 0.0
    stats[ST_RES_MAX] = emax
    stats[ST_COULOMB] = cex
    update_positions(qm, v, par[P_H], par[P_THETA], q)
    stats[ST_NC] = nc
    stats[ST_OVERLAP] = overlap
    par[P_T] += par[P_H]


@njit(cache=True)
def step(q, v, invm, fext, kind, mat, voff, vbody, radius, wnorm, mutab, par,
         qm, vworld, cint, cflt, wkeys, wr, wcount, react, stats):
    """One Moreau–Jean step from t = par[P_T]; returns the number of contacts, or −n when the
    contact arrays (capacity) were too small for the n contacts (nothing is advanced then).
    One thread, the sequential NLGS order (step_threaded: the same on threads)."""
    predict_positions(q, v, par[P_H], par[P_THETA], qm)
    transform_vertices(qm, kind, voff, vbody, vworld)
    nc = detect_contacts(qm, kind, voff, vworld, radius, wnorm, mat, mutab, par[P_MARGIN], cint,
                         cflt)
    if nc > cint.shape[0]:
        return -nc
    _local_problem(q, v, invm, fext, par, qm, cint, cflt, nc, wkeys, wr, wcount, kind)
    _sequential_nlgs(v, invm, cint, cflt, nc, par, stats)
    stats[ST_THREADED] = 0.0
    _finish(q, v, par, qm, cint, cflt, nc, wkeys, wr, wcount, react, stats)
    return nc


@njit(cache=True)
def _local_problem_threaded(v, invm, fext, par, qm, cint, cflt, nc, wkeys, wr, wcount,
                            nthreads):
    """_local_problem with its per-contact passes in one, on threads (rows.contact_rows), and
    the warm start's pushes after it in contact order: the same bits."""
    h = par[P_H]
    theta = par[P_THETA]
    fdrive = -drive_force(par[P_T] + theta * h, par[P_FMEAN], par[P_FAMP], par[P_OMEGA])
    free_velocity(v, invm, fext, h, int(par[P_DRIVEN]), fdrive)
    found = contact_rows(qm, invm, v, cint, cflt, nc, h, theta, par[P_BETA], par[P_SLOP],
                         wkeys, wr, wcount[0], nthreads)
    warm_start_matched(v, invm, cint, cflt, nc, wkeys, wr, wcount[0], found)


@njit(cache=True)
def _finish_threaded(q, v, par, qm, cint, cflt, nc, wkeys, wr, wcount, react, stats, nthreads):
    """_finish with its per-contact passes in one, on threads (rows.step_end), the sums after
    it in contact order: the same bits."""
    err2, q2, s2, nclosed, cex, emax, overlap = step_end(v, cint, cflt, nc, wkeys, wr, react,
                                                         nthreads)
    stats[ST_ERROR] = math.sqrt(err2) / (math.sqrt(q2) + 1.0)
    _record(q, v, par, qm, nc, s2, emax, nclosed, cex, overlap, stats)
    wcount[0] = nc


@njit(cache=True)
def step_threaded(q, v, invm, fext, kind, mat, voff, vbody, radius, wnorm, mutab, par,
                  qm, vworld, cint, cflt, wkeys, wr, wcount, react, stats):
    """`step` on par[P_THREADS] threads: the per-body and per-contact passes in shares of the
    rows (rows.py), detection in row bands (the same contacts in the same order) and NLGS in
    the order par[P_ORDER] (the coloured one on threads); the same bits as `step` in the
    sequential order, and on any number of threads in either."""
    nthreads = int(par[P_THREADS])
    predict_positions(q, v, par[P_H], par[P_THETA], qm)
    edges = np.empty((vworld.shape[0], 3))
    inner = np.empty(qm.shape[0])
    vertices_and_edges(qm, kind, voff, vbody, vworld, edges, inner, nthreads)
    nc = detect_contacts_threaded(qm, kind, voff, vworld, edges, inner, radius, wnorm, mat,
                                  mutab, par[P_MARGIN], cint, cflt, nthreads)
    if nc > cint.shape[0]:
        return -nc
    _local_problem_threaded(v, invm, fext, par, qm, cint, cflt, nc, wkeys, wr, wcount, nthreads)
    if int(par[P_ORDER]) == ORDER_COLOURED:
        nlgs_coloured(v, invm, kind, qm, cint, cflt, nc, par[P_TOL], int(par[P_MINIT]),
                      int(par[P_MAXIT]), par[P_ETOL], res_tol_velocity(par), par[P_RELAX],
                      int(par[P_STRIPS]), nthreads, stats, par[P_CHEB])
    else:
        _sequential_nlgs(v, invm, cint, cflt, nc, par, stats)
        stats[ST_THREADED] = 0.0
    _finish_threaded(q, v, par, qm, cint, cflt, nc, wkeys, wr, wcount, react, stats, nthreads)
    return nc


def _sources_digest(modules) -> str:
    """SHA-256 over the source files of `modules`, in order."""
    h = hashlib.sha256()
    for m in modules:
        h.update(Path(m.__file__).read_bytes())
    return h.hexdigest()


def compiled_on_disk(dispatcher=None) -> bool:
    """Whether numba's on-disk cache holds compiled code of `dispatcher` (default: the step) for
    today's sources, so that a new process loads it at once instead of compiling the step and
    its stages (about 20 s of CPU); the CLI says so before a first step would compile."""
    d = step if dispatcher is None else dispatcher
    try:
        return bool(d._cache._cache_file._load_index())     # numba internals, as below
    except (AttributeError, OSError):
        return True         # a cache we cannot read: nothing to announce


def _drop_stale_cache(dispatcher, modules, digest=None):
    """numba's on-disk cache of a function is keyed on its own file alone, but `step` inlines
    the stages of detect.py (and closest.py), solve.py (and impulse.py, residual.py,
    chebyshev.py), every kernel freezes the constants of layout.py and compiles with jit.py's
    options:
    after an edit there, a cached kernel would keep running the old code (seen: `step` kept the
    fastmath callees after they were recompiled without). So each cache index gets a stamp
    beside it, the SHA-256 of the sources it was compiled from (its module and the modules it
    inlines); a cache whose stamp is not the sources' digest, or that has none, is dropped.
    Contents, not file times: an archive, `cp -p` or a wheel's fixed times cannot fool it."""
    try:
        index = Path(dispatcher._cache._cache_file._index_path)   # numba internals
    except AttributeError:
        return
    digest = digest or _sources_digest(modules)
    stamp = index.with_name(index.name + ".sources")
    try:
        if stamp.read_text() == digest:
            return
    except OSError:
        pass
    if index.exists():
        dispatcher._cache.flush()
    try:                                   # atomically: another process may read it meanwhile
        tmp = stamp.with_name(f"{stamp.name}.{os.getpid()}.tmp")
        tmp.write_text(digest)
        os.replace(tmp, stamp)
    except OSError:                        # a read-only cache: numba will not write there either
        pass


for _mod, _deps in ((closest, ()), (detect, (closest, layout, jit)), (impulse, (layout, jit)),
                    (residual, (impulse, layout, jit)), (chebyshev, (impulse, layout, jit)),
                    (memory, (impulse, layout, jit)),
                    (solve, (impulse, residual, chebyshev, memory, layout, jit)),
                    (rows, (detect, closest, solve, impulse, residual, chebyshev, memory, layout,
                            jit)),
                    (coloured, (rows, detect, closest, solve, impulse, residual, chebyshev, memory,
                                layout, jit)),
                    (accel, (solve, impulse, residual, memory, layout, jit)),
                    (sys.modules[__name__], (accel, closest, detect, impulse, residual, chebyshev,
                                             memory, solve, coloured, rows, layout, jit))):
    _digest = _sources_digest((_mod,) + _deps)
    for _f in list(vars(_mod).values()):
        if isinstance(_f, Dispatcher) and _f.__module__ == _mod.__name__:
            _drop_stale_cache(_f, (_mod,) + _deps, _digest)
