"""NLGS in a coloured order: strips of the box swept side by side, on several threads.

The sequential sweep (solve.nlgs) visits the contacts in detection order; a contact's update
reads and writes the velocities of its two bodies, so two updates can run at the same time only
when they share no body that moves. This order groups the contacts so that they do:

    strips     the box cut along x into K strips of equal width over the grain centres; every
               mobile body (some invm > 0: grains, wall D) belongs to the strip of its centre,
               clamped to [0, K−1]; fixed walls belong to none: an update would add M⁻¹ Hᵀ Δr = 0
               to their v, and the sweep leaves it unwritten (impulse.push_impulse's
               skip_fixed_a), so no two threads ever write the same row
    groups     internal s       both mobile bodies in strip s (or only one body mobile)
               interface s      bodies in strips s and s + 1
               leftover         bodies further apart (strips narrower than a contact's reach)
    a sweep    1. the K internal groups, side by side (no body is in two strips)
               2. the even interfaces side by side, 3. the odd ones, 4. the leftovers
               each group in detection order, Gauss–Seidel within it

Every update computes exactly what solve.nlgs's update computes (same local solve, same
relaxation), on the velocities the previous updates left, and the sweep's norms are summed per
group and then over the groups in a fixed order. So the result depends on K (a solver
parameter) but not on the number of threads, nor on which thread runs which group: the same bits
with NUMBA_NUM_THREADS = 1 or 2, on any machine. With K = 1 the order is the sequential one, bit
for bit (tests/test_parallel.py). A phase runs on threads (numba prange) only when it has at
least PAR_MIN_CONTACTS contacts and more than one thread is allowed; otherwise the same groups
run in a plain loop (a parallel region costs microseconds: more than a sweep of the paper box).
A sweep joins its threads at least once, so on a machine whose cores are all busy with other jobs
every join waits for a time slice: one thread is faster there, and the thread guard of a run's
Simulation finds it (threads.py).

Stopping rule, error checks and statistics are solve.nlgs's; the sweeps before min_iter − 1
leave out the local velocities and the norms, which no one reads (solve.sweep_range's quad).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .chebyshev import (chebyshev_buffers, chebyshev_done, chebyshev_next, chebyshev_record,
                        combine_velocities, extrapolate_range)
from .impulse import table_bodies
from .jit import kernel
from .layout import (A, B, ERROR_EVERY, GRAIN, ST_CONV, ST_ITER, ST_MDVOR, ST_NACT, ST_QDV,
                     ST_QDVR, ST_THREADED)
from .residual import accurate, iterate_term
from .rows import share, threads_pay
from .solve import (free_term_norm, iterate_buffers, stopping_rule, store_iterate, store_status,
                    sweep_range, sweep_table)

PAR_MIN_CONTACTS = 1500   # a phase with fewer contacts runs in one thread: at ~20 ns a contact,
                          # 1,500 take 30 µs, against a 2-thread region's 1.6 µs under OpenMP on
                          # free cores (TBB: 2–15 µs; on busy cores far more: threads.py)
NSUM = 7                  # per-group sums: dv², wr², dv²r², wr·r, dv·r, active contacts, and the
                          # sweep's change of the impulses (sweep_range's change)


@njit(cache=True)
def strip_groups(qm, invm, kind, cint, nc, nstrip, perm, goff):
    """Order the contacts by group (module docstring) into perm[:nc]; goff (2K + 1,) gets the
    group offsets: internal s at s, interface s at K + s (s < K − 1), leftovers at 2K − 1.
    Returns each body's strip (−1: a body that cannot move)."""
    nb = qm.shape[0]
    mobile = np.empty(nb, np.bool_)     # some invm > 0
    xmin = np.inf
    xmax = -np.inf
    for i in range(nb):
        mobile[i] = invm[i, 0] > 0.0 or invm[i, 1] > 0.0 or invm[i, 2] > 0.0
        if kind[i] == GRAIN:
            xmin = min(xmin, qm[i, 0])
            xmax = max(xmax, qm[i, 0])
    width = (xmax - xmin) / nstrip if xmax > xmin else 1.0
    strip = np.empty(nb, np.int64)
    for i in range(nb):
        s = int((qm[i, 0] - xmin) / width) if mobile[i] else -1
        strip[i] = -1 if not mobile[i] else max(0, min(nstrip - 1, s))
    ngroup = 2 * nstrip
    group = np.empty(nc, np.int64)
    goff[:] = 0
    for c in range(nc):
        sa = strip[cint[c, A]]
        sb = strip[cint[c, B]]
        if sa < 0:
            sa = sb
        if sb < 0:
            sb = sa
        lo = max(0, min(sa, sb))
        hi = max(0, max(sa, sb))
        if lo == hi:
            g = lo
        elif hi == lo + 1:
            g = nstrip + lo
        else:
            g = ngroup - 1
        group[c] = g
        goff[g + 1] += 1
    for g in range(ngroup):
        goff[g + 1] += goff[g]
    fill = goff[:-1].copy()
    for c in range(nc):           # stable: detection order within a group
        perm[fill[group[c]]] = c
        fill[group[c]] += 1
    return strip


@njit(cache=True)
def strip_bodies(strip, nstrip):
    """(border, boff): the bodies by strip, in index order within one: strip s's in
    border[boff[s]:boff[s + 1]], the bodies that cannot move last (from boff[nstrip])."""
    nb = strip.shape[0]
    boff = np.zeros(nstrip + 2, np.int64)
    for i in range(nb):
        boff[(strip[i] if strip[i] >= 0 else nstrip) + 1] += 1
    for s in range(nstrip + 1):
        boff[s + 1] += boff[s]
    fill = boff[:-1].copy()
    border = np.empty(nb, np.int64)
    for i in range(nb):
        s = strip[i] if strip[i] >= 0 else nstrip
        border[fill[s]] = i
        fill[s] += 1
    return border, boff


@kernel
def _sweep_group(v, invm, status, tab, ab, lo, hi, relax, sums, g, quad, hat, uh, change):
    """One Gauss–Seidel pass over the table's rows lo … hi − 1, contacts perm[lo:hi]
    (solve.sweep_range, everything in perm's order), its Quad sums into sums[g, :6] and its
    change (with change) into sums[g, 6]."""
    s_dvdv, s_wrwr, s_dvdvrr, s_wrr, s_dvor, nact, dx = sweep_range(v, invm, status, tab, ab, lo,
                                                                    hi, relax, quad, hat, uh,
                                                                    True, change)
    sums[g, 0] = s_dvdv
    sums[g, 1] = s_wrwr
    sums[g, 2] = s_dvdvrr
    sums[g, 3] = s_wrr
    sums[g, 4] = s_dvor
    sums[g, 5] = nact
    sums[g, 6] = dx


@kernel
def _record_strip(v, vh, border, boff, s, b):
    """Strip s's bodies' velocities into slot b of vh (the pass's record, chebyshev.py)."""
    for j in range(boff[s], boff[s + 1]):
        i = border[j]
        for k in range(3):
            vh[i, 3 * b + k] = v[i, k]


@njit(cache=True, parallel=True)
def _phase_threads(v, invm, status, tab, ab, goff, g0, step, n, relax, sums, quad, hat, uh,
                   change, vh, border, boff, rec):
    """Groups g0, g0 + step, … (n of them) at the same time: they share no mobile body (nor
    a contact: each writes its own rows of hat and uh). rec ≥ 0 (the internal groups, g = the
    strip): each strip's velocities first recorded into slot rec (the last pass's record,
    deferred to here: until its strip's sweep starts, nothing writes a strip's bodies)."""
    for k in prange(n):
        g = g0 + k * step
        if rec >= 0:
            _record_strip(v, vh, border, boff, g, rec)
        _sweep_group(v, invm, status, tab, ab, goff[g], goff[g + 1], relax, sums, g, quad, hat,
                     uh, change)


@kernel
def _threads_pay(goff, g0, step, n, threads):
    """Whether groups g0, g0 + step, … (n of them) run on threads (module docstring): more than
    one thread allowed, more than one of them busy, PAR_MIN_CONTACTS contacts among them."""
    size = 0
    busy = 0
    for k in range(n):
        m = goff[g0 + k * step + 1] - goff[g0 + k * step]
        size += m
        busy += 1 if m > 0 else 0
    return threads and busy > 1 and size >= PAR_MIN_CONTACTS


@njit(cache=True)
def _phase(v, invm, status, tab, ab, goff, g0, step, n, relax, sums, threads, quad, hat, uh,
           change, vh, border, boff, rec):
    """The same groups as _phase_threads, in one thread unless it pays (_threads_pay); returns 1
    when they ran on threads."""
    if _threads_pay(goff, g0, step, n, threads):
        _phase_threads(v, invm, status, tab, ab, goff, g0, step, n, relax, sums, quad, hat, uh,
                       change, vh, border, boff, rec)
        return 1
    for k in range(n):
        g = g0 + k * step
        if rec >= 0:
            _record_strip(v, vh, border, boff, g, rec)
        _sweep_group(v, invm, status, tab, ab, goff[g], goff[g + 1], relax, sums, g, quad, hat,
                     uh, change)
    return 0


@kernel
def _extrapolate_strip(v, invm, tab, ab, goff, border, boff, s, omega, hat, xh, mu, vh, b):
    """Strip s's share of the pass: its bodies' velocities combined, then its internal contacts
    extrapolated and clipped (their pushes reach its bodies alone: fixed walls stay
    unwritten)."""
    combine_velocities(v, vh, border, boff[s], boff[s + 1], omega, b)
    extrapolate_range(v, invm, tab, ab, goff[s], goff[s + 1], omega, hat, xh, mu, b, True)


@njit(cache=True, parallel=True)
def _extrapolate_strips_threads(v, invm, tab, ab, goff, border, boff, nstrip, omega, hat, xh,
                                mu, vh, b):
    """The strips' shares side by side: no strip's contacts reach another strip's bodies."""
    for s in prange(nstrip):
        _extrapolate_strip(v, invm, tab, ab, goff, border, boff, s, omega, hat, xh, mu, vh, b)


@njit(cache=True)
def chebyshev_extrapolate_coloured(v, invm, tab, ab, goff, border, boff, nstrip, omega, hat, xh,
                                   mu, vh, a, threads):
    """chebyshev.chebyshev_extrapolate by strips, on threads when they pay (_threads_pay): the
    bodies that cannot move combined first; each strip's bodies and then its internal contacts
    (side by side); then the interfaces and the leftovers in group order. Each contact and body
    gets the same arithmetic as in the pass in contact order, but a body's clipping pushes come
    strip's first, then the interfaces': bits of the coloured order's own, the same on any
    number of threads. The velocities' record into slot 1 − a is the fixed bodies' here, the
    strips' at the start of the next sweep (_phase_threads' rec). Returns 1 when the strips ran
    on threads."""
    b = 1 - a
    combine_velocities(v, vh, border, boff[nstrip], boff[nstrip + 1], omega, b)
    on = _threads_pay(goff, 0, 1, nstrip, threads)     # the strips' internal groups
    if on:
        _extrapolate_strips_threads(v, invm, tab, ab, goff, border, boff, nstrip, omega, hat,
                                    xh, mu, vh, b)
    else:
        for s in range(nstrip):
            _extrapolate_strip(v, invm, tab, ab, goff, border, boff, s, omega, hat, xh, mu, vh, b)
    for g in range(nstrip, 2 * nstrip):
        extrapolate_range(v, invm, tab, ab, goff[g], goff[g + 1], omega, hat, xh, mu, b, True)
    _record_strip(v, vh, border, boff, nstrip, b)    # the bodies that cannot move; the strips'
    return 1 if on else 0                           # at the next sweep (_phase_threads)


@kernel
def _error_terms(v, tab, ab, hat, perm, lo, hi, terms):
    """terms[perm[p]] = residual.iterate_term of table rows lo … hi − 1."""
    for p in range(lo, hi):
        terms[perm[p]] = iterate_term(v, tab, ab, hat, np.uint64(p))


@njit(cache=True, parallel=True)
def _error_terms_threads(v, tab, ab, hat, perm, nc, terms, nshare):
    for k in prange(nshare):
        lo, hi = share(nc, k, nshare)
        _error_terms(v, tab, ab, hat, perm, lo, hi, terms)


@njit(cache=True)
def _accurate(v, cint, cflt, nc, hat, tab, ab, perm, row, qnorm, error_tol, res_tol, terms,
              nthreads):
    """residual.accurate with iterate_error's terms computed in shares of the table's rows on
    threads (when rows.threads_pay) and summed after them in contact order: the same bits."""
    if error_tol > 0.0 and threads_pay(nc, nthreads):
        _error_terms_threads(v, tab, ab, hat, perm, nc, terms, nthreads)
        err2 = 0.0
        for c in range(nc):
            err2 += terms[c]
        if math.sqrt(err2) / (qnorm + 1.0) > error_tol:
            return False
        error_tol = 0.0                   # checked: the rest of accurate
    return accurate(v, cint, cflt, nc, hat, tab, ab, perm, row, qnorm, error_tol, res_tol)


@njit(cache=True)
def nlgs_coloured(v, invm, kind, qm, cint, cflt, nc, tol, min_iter, max_iter, error_tol, res_tol, relax,
                  nstrip, nthreads, stats, rho=0.0):
    """solve.nlgs with the sweep in the coloured order (module docstring), K = nstrip strips;
    nthreads = numba.get_num_threads() of the caller (it is no numba-cacheable call inside).
    ρ > 0: the Chebyshev semi-iteration between sweeps, as solve.nlgs, its pass by strips
    (chebyshev_extrapolate_coloured, on threads when they pay; the two sweeps that only record
    the iterate in one thread, in contact order): the same bits on any thread count."""
    perm = np.empty(nc, np.int64)
    goff = np.zeros(2 * nstrip + 1, np.int64)
    strip = strip_groups(qm, invm, kind, cint, nc, nstrip, perm, goff)
    border, boff = strip_bodies(strip, nstrip)
    sums = np.zeros((2 * nstrip, NSUM))
    threads = nthreads > 1
    tab = sweep_table(cflt, nc, perm)     # rows in perm's order: each group reads its own rows
    ab = table_bodies(cint, perm)
    row = np.empty(nc, np.int64)          # contact c's row of the table (the sums in its order)
    for p in range(nc):
        row[perm[p]] = p
    qnorm = free_term_norm(cflt, nc) if error_tol > 0.0 else 0.0
    hat, uh, status = iterate_buffers(v, cint, cflt, nc, perm)     # all in the table's order
    xh, mu, vh, cheb_state = chebyshev_buffers(nc, v.shape[0], cflt, rho, perm)
    terms = np.empty(nc if error_tol > 0.0 else 0)     # the error check's terms (_accurate)
    it = 0
    converged = nc == 0
    qdv = 0.0
    qdvr = 0.0
    mdvor = 0.0
    nact = 0
    threaded = 0
    n_even = nstrip // 2                  # interfaces 0, 2, 4, … of the nstrip − 1
    n_odd = (nstrip - 1) // 2
    rec = -1                              # the slot of a pass's record still to make, or −1
    while not converged and it < max_iter:
        it += 1
        quad = it >= min_iter - 1         # the norms are read from sweep min_iter on
        omega = chebyshev_next(it, rho, max_iter, cheb_state)    # the pass after this sweep
        change = omega != 0.0 and omega != 1.0   # an extrapolation: the sweep sums its change
        threaded += _phase(v, invm, status, tab, ab, goff, 0, 1, nstrip, relax, sums, threads,
                           quad, hat, uh, change, vh, border, boff, rec)
        rec = -1
        threaded += _phase(v, invm, status, tab, ab, goff, nstrip, 2, n_even, relax, sums,
                           threads, quad, hat, uh, change, vh, border, boff, rec)
        threaded += _phase(v, invm, status, tab, ab, goff, nstrip + 1, 2, n_odd, relax, sums,
                           threads, quad, hat, uh, change, vh, border, boff, rec)
        g = 2 * nstrip - 1
        _sweep_group(v, invm, status, tab, ab, goff[g], goff[g + 1], relax, sums, g, quad, hat,
                     uh, change)
        s_dvdv = 0.0
        s_wrwr = 0.0
        s_dvdvrr = 0.0
        s_wrr = 0.0
        s_dvor = 0.0
        nact = 0
        for g in range(2 * nstrip):       # a fixed order: the same sums on any thread count
            if goff[g + 1] == goff[g]:
                continue
            s_dvdv += sums[g, 0]
            s_wrwr += sums[g, 1]
            s_dvdvrr += sums[g, 2]
            s_wrr += sums[g, 3]
            s_dvor += sums[g, 4]
            nact += int(sums[g, 5])
        converged, qdv, qdvr, mdvor = stopping_rule(v, cint, cflt, nc, it, s_dvdv, s_wrwr,
                                                    s_dvdvrr, s_wrr, s_dvor, nact, tol,
                                                    min_iter, 0.0, 0.0, hat, tab, ab, perm, row,
                                                    qnorm)
        if converged and nact > 0 and (error_tol > 0.0 or res_tol > 0.0):   # stopping_rule's
            converged = it % ERROR_EVERY == 0 and _accurate(v, cint, cflt, nc, hat, tab, ab,
                                                            perm, row, qnorm, error_tol,
                                                            res_tol, terms, nthreads)
        if converged:
            break
        if omega == 0.0:
            continue
        a = int(cheb_state[3])
        if omega == 1.0:
            dsum = chebyshev_record(v, hat, nc, xh, vh, a, row)
        else:
            dsum = 0.0
            for g in range(2 * nstrip):   # per group, then in group order: the same sum on any
                dsum += sums[g, 6]        # thread count
            threaded += chebyshev_extrapolate_coloured(v, invm, tab, ab, goff, border, boff,
                                                       nstrip, omega, hat, xh, mu, vh, a,
                                                       threads)
            rec = 1 - a                   # the strips' record, at the next sweep's start
        chebyshev_done(it, omega, dsum, cheb_state)
    store_iterate(cflt, nc, hat, uh, perm)
    store_status(cint, nc, status, perm)
    stats[ST_ITER] = it
    stats[ST_CONV] = 1.0 if converged else 0.0
    stats[ST_QDV] = qdv
    stats[ST_QDVR] = qdvr
    stats[ST_MDVOR] = mdvor
    stats[ST_NACT] = nact
    stats[ST_THREADED] = threaded
    return converged
