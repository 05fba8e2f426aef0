"""The local problem and its solution: the middle stages of the step (maths in kernels.py).

    build_local_problem  lever arms and the Delassus blocks W_αα of every contact
    free_local_velocity  the problem's free term q = Hᵀ v_free + (s(g)/(θh), 0), per contact
    warm_start           last step's impulses on the same (pair, feature), added to v
                         (memory.py, with store_impulses; re-exported here)
    nlgs                 nonlinear Gauss–Seidel: solve_local on each contact in turn, until 'Quad'
                         (with chebyshev.py's semi-iteration between sweeps when ρ > 0)
    (residual.py: natural_map_error and velocity_residual, the residual of the solution)

Body velocities carry Σ M⁻¹ Hᵀ r, so a contact's u is read from them in O(1) and each impulse
change is pushed back (relative_velocity, push_impulse: both in impulse.py, with the sweep table
the sweeps read them from and the sum of the impulses on each body, contact_reactions).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .chebyshev import chebyshev_after_sweep, chebyshev_buffers, chebyshev_next
from .residual import (accurate, free_term_norm, iterate_error,  # noqa: F401 (re-exported)
                       natural_map_error, residual_rms, velocity_residual)
from .impulse import (apply_impulse, contact_reactions,  # noqa: F401
                      iterate_buffers, local_velocity,      # (re-exported)
                      push_impulse, relative_velocity, store_iterate, store_status,
                      sweep_table)
from .jit import kernel
from .memory import (MISS, contact_key, match_rows, store_impulses,  # noqa: F401 (re-exported)
                     warm_start, warm_start_matched)
from .layout import (A, B, CNA, CNB, CTA, CTB, GAP, INN, INT, ISM, ISP, ITT, MU, NX, NY,
                     OPEN, PX, PY, QN, QT, RN, RT, SHIFT, SLIDE, SLIDE_TOL, STICK_DET, ERROR_EVERY,
                     STATUS, STICK, UN, UT, WNN, WNT, WTT, ST_CONV, ST_ITER, T_CNA, T_CNB,
                     T_CTA, T_CTB, T_INN, T_INT, T_ISM, T_ISP, T_ITT, T_MU, T_NX, T_NY,
                     T_SHIFT, T_WNN, T_WNT, T_WTT,
                     ST_MDVOR, ST_NACT, ST_QDV, ST_QDVR)

# No fastmath anywhere: reassociation (and FMA contraction) would let the host CPU's vector
# width change the last bits, which the chaotic dynamics amplify into different runs on
# different machines. Measured on the NLGS inner loop (packaged box, 200 sweeps, min of 59
# repeats, three alternations): 15.5 ns per contact-sweep with fastmath, 16.9 ns without (+9 %).


# ----------------------------------------------------------------------------- local problem
@njit(cache=True, inline="always")
def local_row(qm, invm, cint, cflt, c):
    """build_local_problem for contact c."""
    a = cint[c, A]
    b = cint[c, B]
    nx = cflt[c, NX]
    ny = cflt[c, NY]
    tx = -ny
    ty = nx
    rax = cflt[c, PX] - qm[a, 0]
    ray = cflt[c, PY] - qm[a, 1]
    rbx = cflt[c, PX] - qm[b, 0]
    rby = cflt[c, PY] - qm[b, 1]
    cna = rax * ny - ray * nx
    cta = rax * ty - ray * tx
    cnb = rbx * ny - rby * nx
    ctb = rbx * ty - rby * tx
    cflt[c, CNA] = cna
    cflt[c, CTA] = cta
    cflt[c, CNB] = cnb
    cflt[c, CTB] = ctb
    ma = invm[a]
    mb = invm[b]
    cflt[c, WNN] = (ma[0] + mb[0]) * nx * nx + (ma[1] + mb[1]) * ny * ny \
        + ma[2] * cna * cna + mb[2] * cnb * cnb
    cflt[c, WNT] = (ma[0] + mb[0]) * nx * tx + (ma[1] + mb[1]) * ny * ty \
        + ma[2] * cna * cta + mb[2] * cnb * ctb
    cflt[c, WTT] = (ma[0] + mb[0]) * tx * tx + (ma[1] + mb[1]) * ty * ty \
        + ma[2] * cta * cta + mb[2] * ctb * ctb
    inn, int_, itt, isp, ism = local_inverses(cflt[c, WNN], cflt[c, WNT], cflt[c, WTT],
                                              cflt[c, MU])
    cflt[c, INN] = inn
    cflt[c, INT] = int_
    cflt[c, ITT] = itt
    cflt[c, ISP] = isp
    cflt[c, ISM] = ism


@kernel
def build_local_problem(qm, invm, cint, cflt, nc):
    """Lever arms and the Delassus block W_αα = Σ_bodies J M⁻¹ Jᵀ of every contact.

    With t = (−n_y, n_x) and r the arm from a body's centre to the contact point, the local
    velocity is u = (v_B + ω_B × r_B − v_A − ω_A × r_A)·(n, t).
    """
    for c in range(nc):
        local_row(qm, invm, cint, cflt, c)


@njit(cache=True, inline="always")
def local_inverses(wnn, wnt, wtt, mu):
    """What the local solve divides by, fixed for the step (layout INN … ISM): W⁻¹ (zeros when
    det W ≤ STICK_DET·W_nn·W_tt) and 1/(W_nn − s μ W_nt) for s = +1, −1 (0 when not positive).
    The sweep multiplies by them: a division on every update cost 15 % of it."""
    det = wnn * wtt - wnt * wnt
    inn = int_ = itt = 0.0
    if det > STICK_DET * wnn * wtt:
        inn = wtt / det
        int_ = -wnt / det
        itt = wnn / det
    dp = wnn - mu * wnt
    dm = wnn + mu * wnt
    return inn, int_, itt, 1.0 / dp if dp > 0.0 else 0.0, 1.0 / dm if dm > 0.0 else 0.0


@njit(cache=True, inline="always")
def free_row(v, cint, cflt, c, inv_th, beta, slop):
    """free_local_velocity for contact c (inv_th = 1/(θh))."""
    g = cflt[c, GAP]
    shift = (g if g > 0.0 else beta * min(0.0, g + slop)) * inv_th
    un, ut = local_velocity(v, cint, cflt, c)
    cflt[c, SHIFT] = shift
    cflt[c, QN] = un + shift
    cflt[c, QT] = ut


@kernel
def free_local_velocity(v, cint, cflt, nc, h, theta, beta, slop):
    """The free term of the local problem ũ = W r + q, from v = v_free (before the warm start):

        q = Hᵀ v_free + (s(g)/(θh), 0),   s(g) = g if g > 0;  0 if −slop < g ≤ 0;
                                                 β (g + slop) if g ≤ −slop,

    so q carries the gap and relaxation terms the solver really solves with (kernels docstring).
    Writes SHIFT = s(g)/(θh) and QN, QT [m/s]."""
    inv_th = 1.0 / (theta * h)
    for c in range(nc):
        free_row(v, cint, cflt, c, inv_th, beta, slop)


@njit(cache=True)
def solve_local(wnn, wnt, wtt, mu, bn, bt):
    """Exact solution r of the 2D Signorini–Coulomb problem u = W r + b:

        0 ≤ r_n ⊥ u_n ≥ 0,   |r_t| ≤ μ r_n,   u_t ≠ 0 ⇒ r_t = −μ r_n sign(u_t).

    Returns (r_n, r_t, status): solve_local_inverse with this W's local_inverses."""
    inn, int_, itt, isp, ism = local_inverses(wnn, wnt, wtt, mu)
    return solve_local_inverse(inn, int_, itt, isp, ism, wnn, wnt, wtt, mu, bn, bt)


@njit(cache=True, inline="always")    # inlined into the sweep: a call on every update cost 18 %
def solve_local_inverse(inn, int_, itt, isp, ism, wnn, wnt, wtt, mu, bn, bt):
    """solve_local with W's inverses given (local_inverses; the sweep reads them from its table).

    Cases in order: open (b_n ≥ 0), stick (u = 0 inside the cone: r = −W⁻¹b), slide in the
    direction the stick solution leaves the cone, then the other. Returns (r_n, r_t, status)."""
    if bn >= 0.0:
        return 0.0, 0.0, OPEN
    s = 1.0
    if inn > 0.0:
        rn = -(inn * bn + int_ * bt)
        rt = -(int_ * bn + itt * bt)
        if rn > 0.0 and abs(rt) <= mu * rn:
            return rn, rt, STICK
        s = 1.0 if rt < 0.0 else -1.0   # r_t = −s μ r_n
    for _ in range(2):
        iden = isp if s > 0.0 else ism   # 1/(W_nn − s μ W_nt)
        if iden > 0.0:
            rn = -bn * iden
            rt = -s * mu * rn
            ut = wnt * rn + wtt * rt + bt
            # on the cone's edge stick and slide coincide: allow round-off in the slip's sign
            if s * ut >= -SLIDE_TOL * (abs(wnt * rn) + abs(wtt * rt) + abs(bt)):
                return rn, rt, SLIDE
        s = -s
    rn = -bn / wnn   # not reached for a positive definite W (tested on cone-edge problems)
    return rn, 0.0, SLIDE


@njit(cache=True)
def sweep(v, invm, cint, cflt, nc, relax, quad=True):
    """One NLGS sweep in contact order on cflt's rows (scripts and tests; the solvers keep a
    sweep table and the iterate across sweeps); the Quad sums as sweep_range, ΔV from UN, UT."""
    hat = np.empty((nc, 2))
    uh = np.empty((nc, 2))
    status = np.empty(nc, np.int8)
    for c in range(nc):
        hat[c, 0] = cflt[c, RN]
        hat[c, 1] = cflt[c, RT]
        uh[c, 0] = cflt[c, UN]
        uh[c, 1] = cflt[c, UT]
    sums = sweep_range(v, invm, status, sweep_table(cflt, nc), cint, 0, nc, relax, quad, hat, uh,
                       False)[:6]
    store_iterate(cflt, nc, hat, uh)
    store_status(cint, nc, status)
    return sums


@kernel
def sweep_range(v, invm, status, tab, ab, lo, hi, relax, quad, hat, uh, skip_fixed_a,
                change=False):
    """The NLGS update of the sweep table's rows lo … hi−1 in turn: each local problem from the
    current v, solve_local, the impulse change pushed into v; returns the Quad sums (Σ|ΔV|²,
    Σ|WR|², Σ|ΔV|²|R|², Σ WR·R, Σ R·ΔV, active count) over the active contacts, and with
    change the sweep's change of the impulses Σ|x̂_s − x_{s−1}|² (x_{s−1} what the sweep
    started from; else 0), in the rows' order: the Chebyshev pass's restart test, which
    reading x_{s−1} again in the pass cost a sixth of the pass's traffic at 9,500 grains.

    Everything is read at row p for the p-th update, front to back: the contact's fields from
    the sweep table tab (impulse.sweep_table), its bodies from ab (cint itself in contact order;
    impulse.table_bodies in the coloured order's), the iterate from hat (nc, 2), which each
    update starts from and overwrites with its answer, the local velocities after the last
    update from uh (nc, 2), and the status goes to status (impulse.iterate_buffers: all in the
    table's order). cflt and cint are not touched: impulse.store_iterate and store_status write
    the iterate back into them. skip_fixed_a: leave a fixed wall's velocity unwritten
    (impulse.push_impulse; the coloured order, maybe on threads: 1-2 % slower).

    quad False: the impulses and v alone, no local velocities and no sums (zeros returned), for
    the sweeps whose norms nobody reads; a fifth fewer instructions an update. The sweep after
    one without them has wrong sums (its ΔV starts from stale uh): a sweep whose norms are read
    must follow one with quad True."""
    s_dvdv = 0.0
    s_wrwr = 0.0
    s_dvdvrr = 0.0
    s_wrr = 0.0
    s_dvor = 0.0
    nact = 0
    s_dx = 0.0
    for p in range(lo, hi):
        # unsigned indices: no negative-index wraparound on each of the ~20 reads (8-12 % at 950)
        q = np.uint64(p)
        # every field read before v is written: the compiler cannot know that v and tab differ
        a = np.uint64(ab[q, A])           # the bodies' rows, unsigned as well
        b = np.uint64(ab[q, B])
        nx = tab[q, T_NX]
        ny = tab[q, T_NY]
        cna = tab[q, T_CNA]
        cta = tab[q, T_CTA]
        cnb = tab[q, T_CNB]
        ctb = tab[q, T_CTB]
        rn0 = hat[q, 0]
        rt0 = hat[q, 1]
        un, ut = relative_velocity(v, a, b, nx, ny, cna, cta, cnb, ctb)
        if rn0 == 0.0 and rt0 == 0.0 and un + tab[q, T_SHIFT] >= 0.0:
            # open and staying open (b = u when r = 0): what the full update gives, r = 0 and
            # nothing pushed, without it (about 4 contacts in 10 are open in a jammed pile),
            # from the table's first line alone (layout)
            status[q] = OPEN
            hat[q, 0] = 0.0
            hat[q, 1] = 0.0
            if quad:
                uh[q, 0] = 0.0 + un           # W r + b with r = 0, as below (+0 for a −0)
                uh[q, 1] = 0.0 + ut
            continue
        wnn = tab[q, T_WNN]
        wnt = tab[q, T_WNT]
        wtt = tab[q, T_WTT]
        bn = un - wnn * rn0 - wnt * rt0
        bt = ut - wnt * rn0 - wtt * rt0
        mu = tab[q, T_MU]
        rn, rt, st = solve_local_inverse(tab[q, T_INN], tab[q, T_INT], tab[q, T_ITT],
                                         tab[q, T_ISP], tab[q, T_ISM], wnn, wnt, wtt, mu,
                                         bn + tab[q, T_SHIFT], bt)
        if relax != 1.0:
            rn = max(0.0, rn0 + relax * (rn - rn0))
            rt = min(mu * rn, max(-mu * rn, rt0 + relax * (rt - rt0)))
        push_impulse(v, invm, a, b, nx, ny, cna, cta, cnb, ctb, rn - rn0, rt - rt0,
                     skip_fixed_a)
        status[q] = st
        hat[q, 0] = rn
        hat[q, 1] = rt
        if change:                        # (an open contact staying open adds 0: left out)
            dn = rn - rn0
            dt = rt - rt0
            s_dx += dn * dn + dt * dt
        if not quad:
            continue
        wrn = wnn * rn + wnt * rt
        wrt = wnt * rn + wtt * rt
        un = wrn + bn
        ut = wrt + bt
        dvn = un - uh[q, 0]
        dvt = ut - uh[q, 1]
        uh[q, 0] = un
        uh[q, 1] = ut
        if rn > 0.0:
            nact += 1
            dv2 = dvn * dvn + dvt * dvt
            s_dvdv += dv2
            s_wrwr += wrn * wrn + wrt * wrt
            s_dvdvrr += dv2 * (rn * rn + rt * rt)
            s_wrr += wrn * rn + wrt * rt
            s_dvor += rn * dvn + rt * dvt
    return s_dvdv, s_wrwr, s_dvdvrr, s_wrr, s_dvor, nact, s_dx


@kernel
def stopping_rule(v, cint, cflt, nc, it, s_dvdv, s_wrwr, s_dvdvrr, s_wrr, s_dvor, nact, tol,
                  min_iter, error_tol, res_tol, hat, tab, ab, perm, row, qnorm):
    """(converged, QuadDV, QuadDVR, MeanDVoR) after sweep `it` from the sweep's Quad sums (nlgs's
    docstring; both orders): with no active contact r = 0 solves the problem and only min_iter
    counts; else the three norms below 1, at least min_iter sweeps, and `accurate` at every
    ERROR_EVERY-th sweep when a tolerance is set, on the iterate hat (its natural-map error
    from the sweep table tab, ab, in the order perm with its inverse row, both None in contact
    order, and qnorm = free_term_norm)."""
    if nact == 0:
        return it >= min_iter, 0.0, 0.0, 0.0
    quad_wr = math.sqrt(s_wrwr / nact)
    mean_wrr = s_wrr / nact
    qdv = math.sqrt(s_dvdv / nact) / (quad_wr * tol) if quad_wr > 0.0 else 0.0
    qdvr = math.sqrt(s_dvdvrr / nact) / (mean_wrr * tol) if mean_wrr > 0.0 else 0.0
    mdvor = abs(s_dvor) / (s_wrr * tol) if s_wrr > 0.0 else 0.0
    converged = qdv < 1.0 and qdvr < 1.0 and mdvor < 1.0 and it >= min_iter
    if converged and (error_tol > 0.0 or res_tol > 0.0):
        converged = it % ERROR_EVERY == 0
        if converged:
            converged = accurate(v, cint, cflt, nc, hat, tab, ab, perm, row, qnorm, error_tol,
                                 res_tol)
    return converged, qdv, qdvr, mdvor


@njit(cache=True)
def nlgs(v, invm, cint, cflt, nc, tol, min_iter, max_iter, error_tol, res_tol, relax, stats,
         rho=0.0):
    """Nonlinear Gauss–Seidel over the contacts until converged or max_iter sweeps.

    Converged: at least min_iter sweeps, 'Quad' below tol, and the accuracy check of `accurate`
    (error_tol on the natural-map error, read from the sweep table; res_tol [m/s] on
    residual_rms; 0 switches either off), made at every ERROR_EVERY-th sweep once the rest holds
    (a check costs about a third of a sweep): stopping_rule.

    ρ > 0: the Chebyshev semi-iteration over the sweeps (chebyshev.py) after every sweep that
    did not converge; the answer returned is always a sweep's.

    Body velocities carry Σ M⁻¹ H r, so each local solve reads its u from them (O(1) per
    contact) and pushes its impulse change back; the gap term SHIFT comes from
    free_local_velocity. Writes iterations, convergence and the three norms into stats; returns
    True when converged."""
    tab = sweep_table(cflt, nc)
    hat, uh, status = iterate_buffers(v, cint, cflt, nc)
    xh, mu, vh, cheb_state = chebyshev_buffers(nc, v.shape[0], cflt, rho)
    qnorm = free_term_norm(cflt, nc) if error_tol > 0.0 else 0.0
    it = 0
    converged = nc == 0
    qdv = 0.0
    qdvr = 0.0
    mdvor = 0.0
    nact = 0
    while not converged and it < max_iter:
        it += 1
        # the norms are read from sweep min_iter on: the sweeps before need none (sweep_range)
        quad = it >= min_iter - 1
        omega = chebyshev_next(it, rho, max_iter, cheb_state)    # the pass after this sweep
        s_dvdv, s_wrwr, s_dvdvrr, s_wrr, s_dvor, nact, change = sweep_range(
            v, invm, status, tab, cint, 0, nc, relax, quad, hat, uh, False,
            omega != 0.0 and omega != 1.0)
        converged, qdv, qdvr, mdvor = stopping_rule(v, cint, cflt, nc, it, s_dvdv, s_wrwr,
                                                    s_dvdvrr, s_wrr, s_dvor, nact, tol,
                                                    min_iter, error_tol, res_tol, hat, tab,
                                                    cint, None, None, qnorm)
        if not converged:
            chebyshev_after_sweep(v, invm, tab, cint, nc, it, omega, change, hat, xh, mu, vh,
                                  cheb_state)
    store_iterate(cflt, nc, hat, uh)
    store_status(cint, nc, status)
    stats[ST_ITER] = it
    stats[ST_CONV] = 1.0 if converged else 0.0
    stats[ST_QDV] = qdv
    stats[ST_QDVR] = qdvr
    stats[ST_MDVOR] = mdvor
    stats[ST_NACT] = nact
    return converged
