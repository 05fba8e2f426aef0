"""Anderson-accelerated NLGS in plain numpy on the assembled problem u = W r + q (accel.py's
algorithm, written again: it shares nothing with the kernel but the layout's constants).

`anderson_solve` works on a dense Delassus matrix W (2nc × 2nc, per contact normal then
tangential), q and μ; `anderson_nlgs` is the reference backend's stage on the flat arrays: it
assembles H and W = H M⁻¹ Hᵀ from the contact columns, solves, and moves v by M⁻¹ Hᵀ Δr.
"""
from __future__ import annotations

import math

import numpy as np

from .layout import (A, B, ERROR_EVERY, MU, QN, QT, RN, RT, SHIFT, STATUS, ST_CONV, ST_ITER, ST_MDVOR,
                     ST_NACT, ST_QDV, ST_QDVR, UN, UT)
from .reference import _jacobians, project_cone, residual_velocities, solve_local

REG = 1.0e-10


def error_of(W, q, mu, r):
    """Natural-map error of r (as reference.natural_map_error, from W r + q)."""
    w = W @ r + q
    x = np.column_stack([r[0::2] - (w[0::2] + mu * np.abs(w[1::2])), r[1::2] - w[1::2]])
    proj = project_cone(x, mu)
    return float(np.linalg.norm(r.reshape(-1, 2) - proj) / (np.linalg.norm(q) + 1.0))


def _sweep(W, q, mu, r, u_prev, relax):
    """One Gauss–Seidel sweep on W in place of r; returns (statuses, u after, Quad sums)."""
    nc = len(mu)
    status = np.zeros(nc, np.int64)
    u_now = u_prev.copy()
    sums = np.zeros(5)
    nact = 0
    for c in range(nc):
        i = slice(2 * c, 2 * c + 2)
        blk = W[i, i]
        rold = r[i].copy()
        u = W[i] @ r + q[i]
        b = u - blk @ rold
        rn, rt, status[c] = solve_local(blk[0, 0], blk[0, 1], blk[1, 1], mu[c], b[0], b[1])
        if relax != 1.0:
            rn = max(0.0, rold[0] + relax * (rn - rold[0]))
            rt = float(np.clip(rold[1] + relax * (rt - rold[1]), -mu[c] * rn, mu[c] * rn))
        r[i] = (rn, rt)
        wr = blk @ r[i]
        unew = wr + b
        dv = unew - u_now[i]
        u_now[i] = unew
        if rn > 0.0:
            nact += 1
            dv2 = dv @ dv
            sums += (dv2, wr @ wr, dv2 * (r[i] @ r[i]), wr @ r[i], r[i] @ dv)
    return status, u_now, sums, nact


def res_of(W, q, mu, r):
    """e_rms [m/s] of r (as reference.residual_rms, from W r + q and W's diagonal)."""
    w = (W @ r + q).reshape(-1, 2)
    rr = r.reshape(-1, 2)
    e = residual_velocities(rr, w, mu, np.diag(W)[0::2])
    closed = int((rr[:, 0] > 0.0).sum())
    return math.sqrt(float((e * e).sum()) / closed) if closed else 0.0


def anderson_solve(W, q, mu, r0, depth, tol=1e-300, min_iter=1, max_iter=100, error_tol=0.0,
                   relax=1.0, res_tol=0.0):
    """Sweeps with Anderson extrapolation of the given depth (accel.py); returns (r, u, status,
    sweeps, converged, (QuadDV, QuadDVR, MeanDVoR, active)), u = W r + q of each contact as its
    last local solve left it (as the kernels' UN, UT, plus the gap term)."""
    W = np.asarray(W, float)
    r = np.array(r0, float)
    u = W @ r + q
    status = np.zeros(len(mu), np.int64)
    hist_f, hist_g = [], []          # the last depth+1 (f, g), oldest first
    f_old = None
    it, converged, quad = 0, len(mu) == 0, (0.0, 0.0, 0.0, 0)
    x = r.copy()
    while not converged and it < max_iter:
        it += 1
        status, u, s, nact = _sweep(W, q, mu, r, u, relax)
        if nact == 0:
            quad = (0.0, 0.0, 0.0, 0)
            converged = it >= min_iter
        else:
            qwr, mwrr = math.sqrt(s[1] / nact), s[3] / nact
            quad = (math.sqrt(s[0] / nact) / (qwr * tol) if qwr > 0 else 0.0,
                    math.sqrt(s[2] / nact) / (mwrr * tol) if mwrr > 0 else 0.0,
                    abs(s[4]) / (s[3] * tol) if s[3] > 0 else 0.0, nact)
            if error_tol > 0.0 or res_tol > 0.0:
                converged = (it >= min_iter and it % ERROR_EVERY == 0
                             and (error_tol <= 0.0 or error_of(W, q, mu, r) <= error_tol)
                             and (res_tol <= 0.0 or res_of(W, q, mu, r) <= res_tol))
            else:
                converged = max(quad[:3]) < 1.0 and it >= min_iter
        if converged or it >= max_iter:
            break
        g = r.copy()
        f = g - x
        if f_old is not None and f @ f > f_old @ f_old:
            hist_f, hist_g = [], []          # the residual grew: restart
        hist_f.append(f)
        hist_g.append(g)
        hist_f, hist_g = hist_f[-(depth + 1):], hist_g[-(depth + 1):]
        f_old = f
        x = g
        if len(hist_f) >= 2:
            dF = np.diff(np.array(hist_f), axis=0)
            dG = np.diff(np.array(hist_g), axis=0)
            gram = dF @ dF.T
            gram += REG * np.trace(gram) / len(gram) * np.eye(len(gram))
            try:
                gamma = np.linalg.solve(gram, dF @ f)
            except np.linalg.LinAlgError:
                hist_f, hist_g = [f], [g]
                continue
            xm = (g - gamma @ dG).reshape(-1, 2)
            xm[:, 0] = np.maximum(xm[:, 0], 0.0)
            xm[:, 1] = np.clip(xm[:, 1], -mu * xm[:, 0], mu * xm[:, 0])
            x = xm.ravel()
            r = x.copy()     # u stays the sweep's: ΔV spans the extrapolation (accel.py)
    return r, u, status, it, converged, quad


def delassus_dense(invm, cint, cflt, nc):
    """H (2nc × 3nb) and W = H M⁻¹ Hᵀ, dense, from the contact columns."""
    nb = invm.shape[0]
    ha, hb = _jacobians(cflt, nc)
    H = np.zeros((2 * nc, 3 * nb))
    for c in range(nc):
        H[2 * c:2 * c + 2, 3 * cint[c, A]:3 * cint[c, A] + 3] += ha[c]
        H[2 * c:2 * c + 2, 3 * cint[c, B]:3 * cint[c, B] + 3] += hb[c]
    return H, (H * invm.ravel()) @ H.T


def anderson_nlgs(v, invm, cint, cflt, nc, tol, min_iter, max_iter, error_tol, res_tol, relax,
                  depth, stats):
    """The reference backend's accelerated NLGS stage (arguments and effects as accel's)."""
    H, W = delassus_dense(invm, cint, cflt, nc)
    q = np.column_stack([cflt[:nc, QN], cflt[:nc, QT]]).ravel()
    r0 = np.column_stack([cflt[:nc, RN], cflt[:nc, RT]]).ravel()
    r, u, status, it, conv, quad = anderson_solve(W, q, cflt[:nc, MU], r0, depth, tol, min_iter,
                                               max_iter, error_tol, relax, res_tol)
    v += (invm.ravel() * (H.T @ (r - r0))).reshape(v.shape)
    if nc:
        cflt[:nc, RN], cflt[:nc, RT] = r[0::2], r[1::2]
        # UN, UT hold H v at each contact's last solve, without the gap term (as nlgs)
        cflt[:nc, UN], cflt[:nc, UT] = u[0::2] - cflt[:nc, SHIFT], u[1::2]
        if it:
            cint[:nc, STATUS] = status
    stats[ST_ITER], stats[ST_CONV] = it, float(conv)
    stats[ST_QDV], stats[ST_QDVR], stats[ST_MDVOR], stats[ST_NACT] = quad
    return conv
