"""The two maps between a contact and its bodies, on the flat arrays (layout.py):

    local_velocity         u = H v, the contact's relative velocity (normal, tangential)
    apply_impulse          v += M⁻¹ Hᵀ Δr, an impulse change pushed into its two bodies
    sweep_table            the fields of cflt the NLGS update reads, compact (16 a contact)
    table_bodies           the bodies of its rows, when they are in another order than cint's
    relative_velocity, push_impulse the two maps on a contact's fields (the sweep's, from the table)
    iterate_buffers, store_iterate, store_status  the iterate (r, u, status per contact) the
                           sweeps move, in the table's order, and back into the rows
    contact_reactions      Σ of the impulses on each body (the wall forces)

Body velocities carry Σ M⁻¹ Hᵀ r, so a contact's u is read in O(1) and every impulse change is
pushed back: the whole of NLGS's bookkeeping (solve.py, coloured.py, chebyshev.py).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .jit import kernel
from .layout import (A, B, CNA, CNB, CTA, CTB, INN, INT, ISM, ISP, ITT, MU, NTAB, NX, NY, RN, RT,
                     SHIFT, STATUS, TAB_LINE, T_CNA, T_CNB, T_CTA, T_CTB, T_INN, T_INT, T_ISM,
                     T_ISP, T_ITT, T_MU, T_NX, T_NY, T_SHIFT, T_WNN, T_WNT, T_WTT, UN, UT, WNN, WNT, WTT)


@njit(cache=True, inline="always")
def relative_velocity(v, a, b, nx, ny, cna, cta, cnb, ctb):
    """(u_n, u_t) = H v of a contact between bodies a and b with normal (nx, ny) and lever-arm
    cross products cna … ctb: the one formula, whether the contact is read from its row of cflt
    (local_velocity) or of the sweep table (solve.sweep_range)."""
    dvx = v[b, 0] - v[a, 0]
    dvy = v[b, 1] - v[a, 1]
    un = nx * dvx + ny * dvy + cnb * v[b, 2] - cna * v[a, 2]
    ut = -ny * dvx + nx * dvy + ctb * v[b, 2] - cta * v[a, 2]
    return un, ut


@njit(cache=True, inline="always")
def push_impulse(v, invm, a, b, nx, ny, cna, cta, cnb, ctb, drn, drt, skip_fixed_a):
    """v += M⁻¹ Hᵀ Δr for the contact of relative_velocity (+Δr on b, −Δr on a); skip_fixed_a:
    leave a's row unwritten when a cannot move (a fixed wall: its M⁻¹ is 0, so the update would
    write back its own value, ±0 added)."""
    px = nx * drn - ny * drt
    py = ny * drn + nx * drt
    if not skip_fixed_a or invm[a, 0] + invm[a, 1] + invm[a, 2] > 0.0:
        v[a, 0] -= invm[a, 0] * px
        v[a, 1] -= invm[a, 1] * py
        v[a, 2] -= invm[a, 2] * (cna * drn + cta * drt)
    v[b, 0] += invm[b, 0] * px
    v[b, 1] += invm[b, 1] * py
    v[b, 2] += invm[b, 2] * (cnb * drn + ctb * drt)


@njit(cache=True, inline="always")
def entry(order, k):
    """k, or order[k]: the contact (or body) at row k of an order given as an index array, None
    for the identity (sweep_table's perm, the error check's row)."""
    if order is None:
        return k
    return order[k]


@njit(cache=True)
def local_velocity(v, cint, cflt, c):
    """(u_n, u_t) of contact c from the body velocities (the bodies' rows unsigned: no check
    for a negative index on each read, as in the sweep)."""
    return relative_velocity(v, np.uint64(cint[c, A]), np.uint64(cint[c, B]), cflt[c, NX],
                             cflt[c, NY], cflt[c, CNA], cflt[c, CTA], cflt[c, CNB], cflt[c, CTB])


@njit(cache=True)
def apply_impulse(v, invm, cint, cflt, c, drn, drt, skip_fixed_a=False):
    """v += M⁻¹ Hᵀ Δr for contact c (impulse +Δr on B, −Δr on A); skip_fixed_a: as push_impulse
    (B is a grain, a wall is always A)."""
    push_impulse(v, invm, np.uint64(cint[c, A]), np.uint64(cint[c, B]), cflt[c, NX],
                 cflt[c, NY], cflt[c, CNA], cflt[c, CTA], cflt[c, CNB], cflt[c, CTB], drn, drt,
                 skip_fixed_a)


@njit(cache=True)
def sweep_table(cflt, nc, perm=None):
    """The sweep table: per contact, the NLGS update's fields of its cflt row (layout's T_
    columns, 16 = two cache lines a row against cflt's 25), copied once per solve, in contact
    order, or row p for contact perm[p] (the coloured order: its sweeps then read the table
    front to back). The sweeps read it instead of cflt: in a big box the rows stream from
    beyond L2 at every sweep. Each row starts on a 64-byte line (numba aligns to 32 bytes), so
    a row is two lines, not three, and an update that reads the first half touches one."""
    buf = np.empty(nc * NTAB + TAB_LINE)
    off = ((-buf.ctypes.data) % (8 * TAB_LINE)) // 8
    tab = buf[off:off + nc * NTAB].reshape((nc, NTAB))
    for p in range(nc):
        c = entry(perm, p)
        tab[p, T_NX] = cflt[c, NX]
        tab[p, T_NY] = cflt[c, NY]
        tab[p, T_CNA] = cflt[c, CNA]
        tab[p, T_CTA] = cflt[c, CTA]
        tab[p, T_CNB] = cflt[c, CNB]
        tab[p, T_CTB] = cflt[c, CTB]
        tab[p, T_SHIFT] = cflt[c, SHIFT]
        tab[p, T_MU] = cflt[c, MU]
        tab[p, T_WNN] = cflt[c, WNN]
        tab[p, T_WNT] = cflt[c, WNT]
        tab[p, T_WTT] = cflt[c, WTT]
        tab[p, T_INN] = cflt[c, INN]
        tab[p, T_INT] = cflt[c, INT]
        tab[p, T_ITT] = cflt[c, ITT]
        tab[p, T_ISP] = cflt[c, ISP]
        tab[p, T_ISM] = cflt[c, ISM]
    return tab


@njit(cache=True)
def table_bodies(cint, perm):
    """The bodies (A, B) of the sweep table's rows in the order perm (sweep_table's): row p is
    contact perm[p]'s. In contact order the sweeps read them from cint itself."""
    ab = np.empty((perm.shape[0], 2), np.int64)
    for p in range(perm.shape[0]):
        ab[p, 0] = cint[perm[p], A]
        ab[p, 1] = cint[perm[p], B]
    return ab


@njit(cache=True)
def iterate_buffers(v, cint, cflt, nc, perm=None):
    """(hat, uh, status): the iterate r = (r_n, r_t) per contact from cflt's RN, RT (the warm
    start), its local velocities u = H v now (what the first sweep's ΔV counts from) and its
    status, in the sweep table's order (row p for contact perm[p], or contact order with perm
    None): the sweeps read and write these, not cflt and cint, until store_iterate. Everything
    a sweep touches then streams front to back with the table (the coloured order's rows are
    not the contacts')."""
    hat = np.empty((nc, 2))
    uh = np.empty((nc, 2))
    status = np.empty(nc, np.int8)
    for p in range(nc):
        c = entry(perm, p)
        hat[p, 0] = cflt[c, RN]
        hat[p, 1] = cflt[c, RT]
        un, ut = local_velocity(v, cint, cflt, c)
        uh[p, 0] = un
        uh[p, 1] = ut
        status[p] = cint[c, STATUS]
    return hat, uh, status


@kernel
def store_iterate(cflt, nc, hat, uh, perm=None):
    """The iterate and its local velocities (in the table's order, iterate_buffers) back into
    cflt's RN, RT (and UN, UT unless uh is empty) of each contact's row: before anything that
    reads the rows (the step after NLGS, the res_tol check)."""
    with_u = uh.shape[0] == nc
    for p in range(nc):
        c = entry(perm, p)
        cflt[c, RN] = hat[p, 0]
        cflt[c, RT] = hat[p, 1]
        if with_u:
            cflt[c, UN] = uh[p, 0]
            cflt[c, UT] = uh[p, 1]


@kernel
def store_status(cint, nc, status, perm=None):
    """The sweeps' statuses (table order) into cint's STATUS, at the end of a solve."""
    for p in range(nc):
        c = entry(perm, p)
        cint[c, STATUS] = status[p]


@kernel
def contact_reactions(cint, cflt, nc, react):
    """react[i] = Σ of the contact impulses (x, y) on body i over the step [N·s]."""
    react[:, :] = 0.0
    for c in range(nc):
        nx = cflt[c, NX]
        ny = cflt[c, NY]
        px = nx * cflt[c, RN] - ny * cflt[c, RT]
        py = ny * cflt[c, RN] + nx * cflt[c, RT]
        react[cint[c, B], 0] += px
        react[cint[c, B], 1] += py
        react[cint[c, A], 0] -= px
        react[cint[c, A], 1] -= py
