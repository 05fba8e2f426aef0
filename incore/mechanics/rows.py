"""The threaded step's row-by-row stages: shares of the bodies or the contacts side by side.

    vertices_and_edges   each grain's world vertices, then its edges' normals (detection's
                         first pass: detect.grain_vertices, detect.grain_edges)
    detect_contacts_threaded   detect.detect_contacts with its grain pairs in DETECT_CHUNKS
                         bands of cell rows side by side, joined in band order (the one-thread
                         order)
    contact_rows         each contact's lever arms and W block, its free term q and its row in
                         last step's impulse memory (solve.local_row, free_row; memory.match_rows);
                         the warm start's pushes into v follow in one thread
                         (memory.warm_start_matched)
    end_rows             each contact's terms of the step's error and accuracy measure, its
                         impulse memory and its impulse in x, y; end_sums adds them up

Every row is computed by the one-thread kernel's own per-row helper, and a share writes only
its own rows. Whatever sums over rows (the warm start's pushes into v, the error's and the
measure's sums, the reactions) is summed afterwards, in one thread and in row order, from what
the rows left: so these stages give the bits of the one-thread kernels (kernels.step) on any
number of threads (tests/test_parallel.py). A stage runs on threads when more than one is
allowed and it has ROWS_PAR_MIN rows or more; nthreads shares, one per thread under OpenMP's
static schedule. Kernels on flat arrays, as everywhere in the step (jit.py).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .detect import (DETECT_CHUNKS, DETECT_PAR_MIN, _cell_contacts, _cell_grid, _wall_contacts,
                     grain_edges, grain_vertices)
from .impulse import local_velocity
from .jit import kernel
from .layout import A, B, FID, GAP, GRAIN, MU, NX, NY, PX, PY, QN, QT, RN, RT, SHIFT
from .residual import error_term, residual_term
from .memory import contact_key, match_rows
from .solve import free_row, local_row

ROWS_PAR_MIN = 500    # rows below which a stage runs in one thread: a 2-thread region costs
                      # 1.6 µs under OpenMP on free cores, a row 20–400 ns (measured on the 950-
                      # and 9,500-grain boxes)
NEND = 5              # end_rows' per-contact columns: error term, q², e_c², impulse x, y
NPART = 4             # end_rows' per-share results: closed contacts, Coulomb excess, e_max,
                      # overlap


def _share(n, k, nshare):
    """Rows [lo, hi) of share k of nshare over n rows."""
    return k * n // nshare, (k + 1) * n // nshare


share = njit(cache=True, inline="always")(_share)


def on_threads(n, nthreads):
    """Whether a stage of n rows runs on nthreads threads."""
    return nthreads > 1 and n >= ROWS_PAR_MIN


threads_pay = njit(cache=True, inline="always")(on_threads)


# ----------------------------------------------------------------------------- bodies
@kernel
def vertex_rows(qm, kind, voff, vbody, vworld, edges, inner, lo, hi):
    """Bodies lo … hi − 1: each grain's world vertices, then its edges (transform_vertices and
    edge_normals grain by grain)."""
    for i in range(lo, hi):
        if kind[i] == GRAIN:
            grain_vertices(qm, voff, vbody, vworld, i)
            grain_edges(qm, voff, vworld, edges, inner, i)


@njit(cache=True, parallel=True)
def _vertex_threads(qm, kind, voff, vbody, vworld, edges, inner, nshare):
    for k in prange(nshare):
        lo, hi = share(qm.shape[0], k, nshare)
        vertex_rows(qm, kind, voff, vbody, vworld, edges, inner, lo, hi)


@njit(cache=True)
def vertices_and_edges(qm, kind, voff, vbody, vworld, edges, inner, nthreads):
    """vertex_rows over every body, in nthreads shares when it pays."""
    if threads_pay(qm.shape[0], nthreads):
        _vertex_threads(qm, kind, voff, vbody, vworld, edges, inner, nthreads)
    else:
        vertex_rows(qm, kind, voff, vbody, vworld, edges, inner, 0, qm.shape[0])


# ----------------------------------------------------------------------------- detection
@njit(cache=True, parallel=True)
def _bands_on_threads(bounds, counts, share, start, order, gx, gy, qm, voff, vworld, edges,
                      inner, radius, mat, mutab, margin, cint, cflt):
    """Band k's contacts into rows k·share … (k+1)·share − 1, all bands at the same time."""
    for k in prange(bounds.shape[0] - 1):
        lo = k * share
        counts[k] = _cell_contacts(bounds[k], bounds[k + 1], start, order, gx, gy, qm, voff,
                                   vworld, edges, inner, radius, mat, mutab, margin,
                                   cint[lo:lo + share],
                                   cflt[lo:lo + share])


@njit(cache=True)
def _grain_contacts_on_threads(start, order, gx, gy, qm, voff, vworld, edges, inner, radius,
                               mat, mutab, margin, cint, cflt):
    """The grain–grain contacts of _cell_contacts over the whole grid, on threads: DETECT_CHUNKS
    bands of cell rows, each into its share of the arrays, then moved together in band order,
    which is the one-thread order; returns their number, or −1 when a band overflowed its share."""
    nbands = min(DETECT_CHUNKS, gy)
    share = cint.shape[0] // nbands
    bounds = np.empty(nbands + 1, np.int64)
    for k in range(nbands + 1):
        bounds[k] = (k * gy // nbands) * gx
    counts = np.zeros(nbands, np.int64)
    _bands_on_threads(bounds, counts, share, start, order, gx, gy, qm, voff, vworld, edges,
                      inner, radius, mat, mutab, margin, cint, cflt)
    if counts.max() > share:
        return -1
    return _join_bands(counts, share, cint, cflt)


@kernel
def _join_bands(counts, share, cint, cflt):
    """The bands' rows moved together in band order; returns their number. (A kernel with
    element copies: slices of a row, with numba's reference counts, cost 20 ns a row.)"""
    nc = 0
    for k in range(counts.shape[0]):
        for r in range(k * share, k * share + counts[k]):   # rows only move up: never over
            if nc != r:                                     # a row not yet moved
                for col in range(cint.shape[1]):
                    cint[nc, col] = cint[r, col]
                cflt[nc, NX] = cflt[r, NX]
                cflt[nc, NY] = cflt[r, NY]
                cflt[nc, GAP] = cflt[r, GAP]
                cflt[nc, PX] = cflt[r, PX]
                cflt[nc, PY] = cflt[r, PY]
                cflt[nc, MU] = cflt[r, MU]
            nc += 1
    return nc


@njit(cache=True)
def detect_contacts_threaded(qm, kind, voff, vworld, edges, inner, radius, wnorm, mat, mutab,
                             margin, cint, cflt, nthreads):
    """detect_contacts, its grain–grain part on nthreads threads for DETECT_PAR_MIN grains or
    more: the same contacts in the same rows, bit for bit (a separate kernel, so that the
    sequential step never compiles a parallel region); the edges and inner radii as
    edge_normals leaves them, from the caller (rows.vertices_and_edges)."""
    ng = 0
    for i in range(qm.shape[0]):
        if kind[i] == GRAIN:
            ng += 1
    nc = 0
    if ng > 0:
        start, order, gx, gy = _cell_grid(qm, kind, radius, margin)
        nc = -1
        if nthreads > 1 and ng >= DETECT_PAR_MIN and gy > 1:
            nc = _grain_contacts_on_threads(start, order, gx, gy, qm, voff, vworld, edges, inner,
                                            radius, mat, mutab, margin, cint, cflt)
        if nc < 0:
            nc = _cell_contacts(0, gx * gy, start, order, gx, gy, qm, voff, vworld, edges, inner,
                                radius, mat, mutab, margin, cint, cflt)
    return _wall_contacts(qm, kind, voff, vworld, radius, wnorm, mat, mutab, margin, cint, cflt,
                          nc)


# ----------------------------------------------------------------------------- the local problem
@kernel
def _contact_share(qm, invm, v, cint, cflt, lo, hi, inv_th, beta, slop, wkeys, wr, nw, found):
    for c in range(lo, hi):
        local_row(qm, invm, cint, cflt, c)
        free_row(v, cint, cflt, c, inv_th, beta, slop)
    match_rows(cint, cflt, lo, hi, wkeys, wr, nw, v.shape[0], found)


@njit(cache=True, parallel=True)
def _contact_threads(qm, invm, v, cint, cflt, nc, inv_th, beta, slop, wkeys, wr, nw, found,
                     nshare):
    for k in prange(nshare):
        lo, hi = share(nc, k, nshare)
        _contact_share(qm, invm, v, cint, cflt, lo, hi, inv_th, beta, slop, wkeys, wr, nw,
                       found)


@njit(cache=True)
def contact_rows(qm, invm, v, cint, cflt, nc, h, theta, beta, slop, wkeys, wr, nw, nthreads):
    """build_local_problem and free_local_velocity (v = v_free), and each contact's row in the
    memory wkeys[:nw], wr and its impulse (match_rows), in nthreads shares when it pays;
    returns the rows found, for memory.warm_start_matched."""
    found = np.empty(nc, np.int64)
    inv_th = 1.0 / (theta * h)
    if threads_pay(nc, nthreads):
        _contact_threads(qm, invm, v, cint, cflt, nc, inv_th, beta, slop, wkeys, wr, nw, found,
                         nthreads)
    else:
        _contact_share(qm, invm, v, cint, cflt, 0, nc, inv_th, beta, slop, wkeys, wr, nw,
                       found)
    return found


# ----------------------------------------------------------------------------- the step's end
@kernel
def end_rows(v, cint, cflt, lo, hi, nb, wkeys, wr, terms, part, k):
    """Contacts lo … hi − 1 after NLGS: terms[c] = (natural_map_error's term, q_n² + q_t²,
    velocity_residual's e_c², the impulse's x and y as contact_reactions adds them), the impulse
    memory's row c (store_impulses); part[k] = (closed contacts, the largest Coulomb excess over
    them, the largest e_c, the largest overlap) over the share, each as its kernel counts it."""
    nclosed = 0
    cex = 0.0
    emax = 0.0
    overlap = 0.0
    for c in range(lo, hi):
        un, ut = local_velocity(v, cint, cflt, c)
        wn = un + cflt[c, SHIFT]
        terms[c, 0] = error_term(cflt, c, wn, ut)
        terms[c, 1] = cflt[c, QN] * cflt[c, QN] + cflt[c, QT] * cflt[c, QT]
        ec = residual_term(cflt, c, wn, ut)
        terms[c, 2] = ec * ec
        if ec > emax:
            emax = ec
        nx = cflt[c, NX]
        ny = cflt[c, NY]
        rn = cflt[c, RN]
        rt = cflt[c, RT]
        terms[c, 3] = nx * rn - ny * rt
        terms[c, 4] = ny * rn + nx * rt
        if rn > 0.0:
            nclosed += 1
            cex = max(cex, (abs(rt) - cflt[c, MU] * rn) / rn)
        overlap = max(overlap, -cflt[c, GAP])
        wkeys[c] = contact_key(cint[c, A], cint[c, B], cint[c, FID], nb)
        wr[c, 0] = rn
        wr[c, 1] = rt
    part[k, 0] = nclosed
    part[k, 1] = cex
    part[k, 2] = emax
    part[k, 3] = overlap


@njit(cache=True, parallel=True)
def _end_threads(v, cint, cflt, nc, nb, wkeys, wr, terms, part, nshare):
    for k in prange(nshare):
        lo, hi = share(nc, k, nshare)
        end_rows(v, cint, cflt, lo, hi, nb, wkeys, wr, terms, part, k)


@kernel
def end_sums(cint, nc, terms, part, react):
    """The sums over end_rows' rows in contact order, and over its shares: (Σ error terms, Σ q²,
    Σ e_c², closed contacts, Coulomb excess, e_max, overlap); react[i] = the impulses on body i
    (contact_reactions)."""
    err2 = 0.0
    q2 = 0.0
    s2 = 0.0
    for c in range(nc):
        err2 += terms[c, 0]
        q2 += terms[c, 1]
        s2 += terms[c, 2]
    react[:, :] = 0.0
    for c in range(nc):
        b = cint[c, B]
        a = cint[c, A]
        react[b, 0] += terms[c, 3]
        react[b, 1] += terms[c, 4]
        react[a, 0] -= terms[c, 3]
        react[a, 1] -= terms[c, 4]
    nclosed = 0
    cex = 0.0
    emax = 0.0
    overlap = 0.0
    for k in range(part.shape[0]):
        nclosed += int(part[k, 0])
        cex = max(cex, part[k, 1])
        emax = max(emax, part[k, 2])
        overlap = max(overlap, part[k, 3])
    return err2, q2, s2, nclosed, cex, emax, overlap


@njit(cache=True)
def step_end(v, cint, cflt, nc, wkeys, wr, react, nthreads):
    """end_rows over every contact (in nthreads shares when it pays), then end_sums."""
    terms = np.empty((nc, NEND))
    nshare = nthreads if threads_pay(nc, nthreads) else 1
    part = np.zeros((nshare, NPART))
    if nshare > 1:
        _end_threads(v, cint, cflt, nc, v.shape[0], wkeys, wr, terms, part, nshare)
    else:
        end_rows(v, cint, cflt, 0, nc, v.shape[0], wkeys, wr, terms, part, 0)
    return end_sums(cint, nc, terms, part, react)
