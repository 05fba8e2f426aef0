"""Anderson-accelerated NLGS: the same sweeps as solve.nlgs, with an extrapolation between them.

NLGS is a fixed-point iteration r ← G(r) on the impulse vector r = (r_n, r_t) of all contacts
(G: one sweep of exact local solves). In a jammed, warm-started packing G contracts slowly along
the force chains, so the plain iteration creeps. Anderson acceleration (type II, depth m) keeps
the last m secant pairs of the map,

    f_k = G(x_k) − x_k,   ΔF_j = f_{j+1} − f_j,   ΔG_j = G(x_{j+1}) − G(x_j),

and replaces the next iterate by the combination of the recent G-values whose residual is the
least-squares smallest:

    γ = argmin ‖f_k − ΔF γ‖  (normal equations, m × m, a tiny Tikhonov term, own Cholesky)
    x_{k+1} = proj_K(G(x_k) − ΔG γ),   K the Coulomb cones (r_n ≥ 0, |r_t| ≤ μ r_n)

and the body velocities are moved by M⁻¹ Hᵀ (x_{k+1} − G(x_k)) so they carry the new impulses.
Safeguard: when a sweep's residual ‖f‖ grows over the previous one, the history is dropped and
the iteration restarts from plain sweeps.

Stopping rule: at least min_iter sweeps and the natural-map error ≤ error_tol, checked at every
ERROR_EVERY-th sweep, on the state right after a sweep (before any extrapolation), so the answer
returned is always an NLGS sweep's: each contact's impulse solves its own Signorini–Coulomb
problem exactly given the others. 'Quad' (solve.nlgs) is computed and reported but decides only
when error_tol = 0: it measures how much a sweep changes the local velocities, which for an
accelerated iteration is large exactly when it makes progress (measured on the 950-grain box:
requiring Quad < 1 as well took 65–205 sweeps to the plain default's error, against 60–125
without). ΔV is then the change since the previous sweep's output, the extrapolation included.

Everything is serial loops in a fixed order (no BLAS, no fastmath): the same bits on any machine.
`anderson_reference` is the same algorithm in numpy on the assembled (W, q, μ) of problem.py,
sharing nothing with the kernel but the layout's constants; the tests compare the two.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .layout import ERROR_EVERY, MU, ST_CONV, ST_ITER, ST_MDVOR, ST_NACT, ST_QDV, ST_QDVR
from .solve import (accurate, apply_impulse, free_term_norm, iterate_buffers, store_iterate,
                    store_status, sweep_range, sweep_table)

REG = 1.0e-10        # Tikhonov term of the normal equations, relative to their mean diagonal


@njit(cache=True)
def _least_squares(gram, rhs, k, gamma):
    """γ[:k] = (gram + λ I)⁻¹ rhs by Cholesky (k ≤ depth, in place on a copy); False when a
    pivot is not positive (then no extrapolation is made)."""
    a = np.empty((k, k))
    tr = 0.0
    for i in range(k):
        tr += gram[i, i]
    lam = REG * tr / k
    for i in range(k):
        for j in range(k):
            a[i, j] = gram[i, j]
        a[i, i] += lam
    for j in range(k):
        s = a[j, j]
        for p in range(j):
            s -= a[j, p] * a[j, p]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        a[j, j] = d
        for i in range(j + 1, k):
            s = a[i, j]
            for p in range(j):
                s -= a[i, p] * a[j, p]
            a[i, j] = s / d
    for i in range(k):              # L y = rhs
        s = rhs[i]
        for p in range(i):
            s -= a[i, p] * gamma[p]
        gamma[i] = s / a[i, i]
    for i in range(k - 1, -1, -1):  # Lᵀ γ = y
        s = gamma[i]
        for p in range(i + 1, k):
            s -= a[p, i] * gamma[p]
        gamma[i] = s / a[i, i]
    return True


@njit(cache=True)
def anderson_nlgs(v, invm, cint, cflt, nc, tol, min_iter, max_iter, error_tol, res_tol, relax, depth,
                  stats):
    """NLGS sweeps with Anderson extrapolation of depth ≥ 1 between them (module docstring);
    arguments, convergence test, stats and return value as solve.nlgs."""
    n2 = 2 * nc
    m = depth
    x = np.empty(n2)          # the iterate the last sweep started from
    g = np.empty(n2)          # the sweep's result G(x), contiguous
    f_old = np.empty(n2)
    g_old = np.empty(n2)
    dF = np.empty((n2, m))      # secant pairs, one row per unknown
    dG = np.empty((n2, m))
    gram = np.zeros((m, m))
    rhs = np.zeros(m)         # ΔF_pᵀ f of the current f, kept up to date column by column
    gamma = np.empty(m)
    dots = np.empty(m + 1)
    tab = sweep_table(cflt, nc)
    hat, uh, status = iterate_buffers(v, cint, cflt, nc)   # the sweeps' iterate, not the rows
    qnorm = free_term_norm(cflt, nc) if error_tol > 0.0 else 0.0
    for c in range(nc):
        x[2 * c] = hat[c, 0]
        x[2 * c + 1] = hat[c, 1]
    k = 0                     # secant pairs held (ring slots 0..k−1, or all m once full)
    head = 0                  # next slot to write
    have_old = False
    fn_old = 0.0
    it = 0
    converged = nc == 0
    qdv = 0.0
    qdvr = 0.0
    mdvor = 0.0
    nact = 0
    while not converged and it < max_iter:
        it += 1
        s_dvdv, s_wrwr, s_dvdvrr, s_wrr, s_dvor, nact, _ = sweep_range(v, invm, status, tab,
                                                                       cint, 0, nc, relax, True,
                                                                       hat, uh, False)
        if nact == 0:
            qdv = qdvr = mdvor = 0.0
            converged = it >= min_iter
        else:                             # ΔV: since the last sweep's output (module docstring)
            quad_wr = math.sqrt(s_wrwr / nact)
            mean_wrr = s_wrr / nact
            qdv = math.sqrt(s_dvdv / nact) / (quad_wr * tol) if quad_wr > 0.0 else 0.0
            qdvr = math.sqrt(s_dvdvrr / nact) / (mean_wrr * tol) if mean_wrr > 0.0 else 0.0
            mdvor = abs(s_dvor) / (s_wrr * tol) if s_wrr > 0.0 else 0.0
            if error_tol > 0.0 or res_tol > 0.0:   # the error alone decides (module docstring)
                converged = it >= min_iter and it % ERROR_EVERY == 0
                if converged:
                    converged = accurate(v, cint, cflt, nc, hat, tab, cint, None, None, qnorm,
                                         error_tol, res_tol)
            else:
                converged = qdv < 1.0 and qdvr < 1.0 and mdvor < 1.0 and it >= min_iter
        if converged or it >= max_iter:
            break
        # one pass: g = G(x), f = g − x and its norm, the candidate secant pair in slot head,
        # its dot products with the held pairs and with f; then f, g become the old ones
        j = head
        kk = min(k + 1, m) if have_old else 0     # pairs held if this one is kept
        for p in range(m + 1):
            dots[p] = 0.0
        fn = 0.0
        for c in range(nc):
            g[2 * c] = hat[c, 0]
            g[2 * c + 1] = hat[c, 1]
        for i in range(n2):
            gi = g[i]
            fi = gi - x[i]
            fn += fi * fi
            if kk > 0:
                dfi = fi - f_old[i]
                dF[i, j] = dfi
                dG[i, j] = gi - g_old[i]
                for p in range(kk):
                    dots[p] += dF[i, p] * dfi
                dots[m] += dfi * fi
            f_old[i] = fi
            g_old[i] = gi
        if kk > 0 and fn > fn_old:            # the residual grew: drop the history
            k = 0
            head = 0
        elif kk > 0:                          # keep the pair; f = f_prev + ΔF_j updates rhs
            for p in range(kk):
                if p != j:
                    rhs[p] += dots[p]
                gram[j, p] = dots[p]
                gram[p, j] = dots[p]
            rhs[j] = dots[m]
            k = kk
            head = (head + 1) % m
        fn_old = fn
        have_old = True
        if k > 0 and _least_squares(gram, rhs, k, gamma):
            for c in range(nc):
                rn = g[2 * c]
                rt = g[2 * c + 1]
                for p in range(k):
                    rn -= gamma[p] * dG[2 * c, p]
                    rt -= gamma[p] * dG[2 * c + 1, p]
                mu = cflt[c, MU]
                rn = max(0.0, rn)
                rt = min(mu * rn, max(-mu * rn, rt))
                apply_impulse(v, invm, cint, cflt, c, rn - g[2 * c], rt - g[2 * c + 1])
                hat[c, 0] = rn
                hat[c, 1] = rt
                x[2 * c] = rn
                x[2 * c + 1] = rt
        else:
            if k > 0:                     # singular normal equations: restart
                k = 0
                head = 0
            for i in range(n2):
                x[i] = g[i]
    store_iterate(cflt, nc, hat, uh)
    store_status(cint, nc, status)
    stats[ST_ITER] = it
    stats[ST_CONV] = 1.0 if converged else 0.0
    stats[ST_QDV] = qdv
    stats[ST_QDVR] = qdvr
    stats[ST_MDVOR] = mdvor
    stats[ST_NACT] = nact
    return converged
