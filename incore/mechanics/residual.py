"""The residual of a local problem's solution, whatever solved it (the stopping rules' accuracy
check, the step's statistics, the tests):

    natural_map_residual one contact's natural-map residual (the projection onto its cone)
    natural_map_error    Siconos's fc2d error of the whole problem, over ‖q‖ + 1
    iterate_error        the same of the sweeps' iterate, from the sweep table (the check)
    free_term_norm       ‖q‖, the error's scale
    velocity_residual    per contact, the natural-map residual in velocity units [m/s]: the
                         size-free accuracy measure (docs/method/accuracy.md)
    residual_rms         its RMS over the closed contacts
    error_term, residual_term   one contact's terms of the two (rows.py sums them as well)
    accurate             the accuracy part of every NLGS stopping rule, on the iterate
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .impulse import entry, local_velocity, relative_velocity, store_iterate
from .jit import kernel
from .layout import (A, B, MU, QN, QT, RN, RT, SHIFT, T_CNA, T_CNB, T_CTA, T_CTB, T_MU, T_NX, T_NY,
                     T_SHIFT, WNN)


@njit(cache=True, inline="always")
def natural_map_residual(sn, st, wn, wt, mu):
    """One contact's s − proj_K(s − w̃), w̃ = (w_n + μ|w_t|, w_t), K = {|s_t| ≤ μ s_n}: the
    natural map of De Saxcé's modified velocity, for s the impulse (natural_map_error) or the
    impulse in velocity units (velocity_residual)."""
    xn = sn - (wn + mu * abs(wt))
    xt = st - wt
    at = abs(xt)
    if mu * at <= -xn:            # in the polar cone: projects to the apex
        pn = 0.0
        pt = 0.0
    elif at > mu * xn:            # outside K: onto its edge
        pn = (mu * at + xn) / (mu * mu + 1.0)
        pt = mu * pn * (1.0 if xt > 0.0 else (-1.0 if xt < 0.0 else 0.0))
    else:                         # inside K
        pn = xn
        pt = xt
    return sn - pn, st - pt


@njit(cache=True, inline="always")
def error_term(cflt, c, wn, wt):
    """Contact c's term dn² + dt² of natural_map_error at its velocity w = (wn, wt) (gap term
    included)."""
    dn, dt = natural_map_residual(cflt[c, RN], cflt[c, RT], wn, wt, cflt[c, MU])
    return dn * dn + dt * dt


@njit(cache=True, inline="always")
def residual_term(cflt, c, wn, wt):
    """Contact c's e_c of velocity_residual at its velocity w = (wn, wt) (gap term included)."""
    wnn = cflt[c, WNN]
    dn, dt = natural_map_residual(wnn * cflt[c, RN], wnn * cflt[c, RT], wn, wt, cflt[c, MU])
    return math.sqrt(dn * dn + dt * dt)


@kernel
def accurate(v, cint, cflt, nc, hat, tab, ab, perm, row, qnorm, error_tol, res_tol):
    """The accuracy part of every NLGS stopping rule, on the sweeps' iterate hat (in the sweep
    table's order: row p for contact perm[p], contact c at row[c]; both None in contact order):
    its natural-map error ≤ error_tol (iterate_error, from the sweep table tab and its bodies
    ab; qnorm = free_term_norm) and residual_rms ≤ res_tol [m/s] (on the rows, hat written into
    cflt's RN, RT first), each only when its tolerance is positive."""
    if error_tol > 0.0 and iterate_error(v, tab, ab, row, hat, nc, qnorm) > error_tol:
        return False
    if res_tol > 0.0:
        store_iterate(cflt, nc, hat, hat[:0], perm)
        return not residual_rms(v, cint, cflt, nc) > res_tol
    return True


@kernel
def natural_map_error(v, cint, cflt, nc):
    """Residual of the step's 2D frictional contact problem, as Siconos's fc2d error defines it
    (De Saxcé's modified velocity, natural map with ρ = 1; Acary & Brogliato 2008, A.13):

        w  = W r + q = Hᵀ v + (SHIFT, 0)       from the final body velocities, O(contacts)
        w̃  = (w_n + μ |w_t|, w_t)             the modified velocity
        error = ‖r − proj_K(r − w̃)‖ / (‖q‖ + 1),   K = {|r_t| ≤ μ r_n} per contact,

    with r [N·s] and w [m/s] mixed as Siconos mixes them (ρ = 1 in SI). Zero exactly when every
    contact satisfies Signorini–Coulomb; needs no W and reads no NLGS state but r and v."""
    err2 = 0.0
    q2 = 0.0
    for c in range(nc):
        un, ut = local_velocity(v, cint, cflt, c)
        err2 += error_term(cflt, c, un + cflt[c, SHIFT], ut)
        q2 += cflt[c, QN] * cflt[c, QN] + cflt[c, QT] * cflt[c, QT]   # as free_term_norm, in
    return math.sqrt(err2) / (math.sqrt(q2) + 1.0)                    # the same pass over rows


@kernel
def free_term_norm(cflt, nc):
    """‖q‖ = √Σ (q_n² + q_t²) over the contacts in their order: the scale of natural_map_error
    (which sums it in its own pass, bit for bit the same), fixed for a step."""
    q2 = 0.0
    for c in range(nc):
        q2 += cflt[c, QN] * cflt[c, QN] + cflt[c, QT] * cflt[c, QT]
    return math.sqrt(q2)


@kernel
def iterate_error(v, tab, ab, row, hat, nc, qnorm):
    """natural_map_error of the sweeps' iterate hat before it is written back into the rows:
    each contact's iterate and fields from its row of hat, of the sweep table tab and of ab
    (contact c at row[c], or at row c with row None: impulse.sweep_table's order), ‖q‖ = qnorm
    (free_term_norm, once a step). The same arithmetic in the same order (the contacts'): the
    same number as natural_map_error once the iterate is in the rows, bit for bit, from the
    table's 16 columns instead of a row's 25 and with no write-back (the stopping rule's check,
    every ERROR_EVERY-th sweep)."""
    err2 = 0.0
    for c in range(nc):
        err2 += iterate_term(v, tab, ab, hat, np.uint64(entry(row, c)))
    return math.sqrt(err2) / (qnorm + 1.0)


@njit(cache=True, inline="always")
def iterate_term(v, tab, ab, hat, p):
    """iterate_error's term dn² + dt² of the contact at row p of the sweep table."""
    un, ut = relative_velocity(v, np.uint64(ab[p, A]), np.uint64(ab[p, B]), tab[p, T_NX],
                               tab[p, T_NY], tab[p, T_CNA], tab[p, T_CTA], tab[p, T_CNB],
                               tab[p, T_CTB])
    dn, dt = natural_map_residual(hat[p, 0], hat[p, 1], un + tab[p, T_SHIFT], ut, tab[p, T_MU])
    return dn * dn + dt * dt


@kernel
def velocity_residual(v, cint, cflt, nc, e=None):
    """Per contact, the natural-map residual of Signorini–Coulomb in velocity units,

        e_c = ‖s_c − proj_K(s_c − w̃_c)‖ [m/s],   s_c = W_nn r_c,   w̃ = (w_n + μ|w_t|, w_t),

    i.e. Siconos's fc2d residual with the contact's own ρ_c = 1/W_nn, divided by ρ_c (proj_K is
    positively homogeneous): zero exactly when the contact satisfies its law, about |w| for a
    closed sticking contact, about r_n W_nn for one that carries force while it opens. Writes
    e[c] when e is an array with room (None: nothing written, and nothing for a kernel to
    allocate, jit.py); returns (Σ e_c², max e_c, closed contacts (r_n > 0), the largest
    Coulomb excess (|r_t| − μ r_n)/r_n over them).

    The step's measure is e_rms = √(Σ e_c² / closed): an open contact that is open adds nothing
    and is not counted, and copies of a packing side by side have the measure of one (unlike
    natural_map_error, whose ‖q‖ + 1 grows with the box and with every open contact's gap term)."""
    s2 = 0.0
    emax = 0.0
    nclosed = 0
    cex = 0.0
    store = False
    if e is not None:           # numba prunes the branch for None
        store = e.shape[0] >= nc
    for c in range(nc):
        un, ut = local_velocity(v, cint, cflt, c)
        ec = residual_term(cflt, c, un + cflt[c, SHIFT], ut)
        if e is not None:
            if store:
                e[c] = ec
        s2 += ec * ec
        if ec > emax:
            emax = ec
        rn = cflt[c, RN]
        if rn > 0.0:
            nclosed += 1
            cex = max(cex, (abs(cflt[c, RT]) - cflt[c, MU] * rn) / rn)
    return s2, emax, nclosed, cex


@njit(cache=True)
def residual_rms(v, cint, cflt, nc):
    """e_rms of velocity_residual [m/s]: √(Σ e_c² / closed contacts), 0 with none closed."""
    s2, emax, nclosed, cex = velocity_residual(v, cint, cflt, nc, None)
    return math.sqrt(s2 / nclosed) if nclosed > 0 else 0.0
