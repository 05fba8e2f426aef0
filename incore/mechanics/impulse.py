"""The two maps between a contact and its bodies, on the flat arrays (layout.py):

    local_velocity         u = H v, the contact's relative velocity (normal, tangential)
    apply_impulse          v += M⁻¹ Hᵀ Δr, an impulse change pushed into its two bodies
    apply_impulse_mobile   the same, leaving a fixed wall's row unwritten (the coloured order)
    contact_reactions      Σ of the impulses on each body (the wall forces)

Body velocities carry Σ M⁻¹ Hᵀ r, so a contact's u is read in O(1) and every impulse change is
pushed back: the whole of NLGS's bookkeeping (solve.py, coloured.py, chebyshev.py).
"""
from __future__ import annotations

from numba import njit

from .layout import A, B, CNA, CNB, CTA, CTB, NX, NY, RN, RT


@njit(cache=True)
def local_velocity(v, cint, cflt, c):
    """(u_n, u_t) of contact c from the body velocities."""
    a = cint[c, A]
    b = cint[c, B]
    nx = cflt[c, NX]
    ny = cflt[c, NY]
    dvx = v[b, 0] - v[a, 0]
    dvy = v[b, 1] - v[a, 1]
    un = nx * dvx + ny * dvy + cflt[c, CNB] * v[b, 2] - cflt[c, CNA] * v[a, 2]
    ut = -ny * dvx + nx * dvy + cflt[c, CTB] * v[b, 2] - cflt[c, CTA] * v[a, 2]
    return un, ut


@njit(cache=True)
def apply_impulse(v, invm, cint, cflt, c, drn, drt):
    """v += M⁻¹ Hᵀ Δr for contact c (impulse +Δr on B, −Δr on A)."""
    a = cint[c, A]
    b = cint[c, B]
    nx = cflt[c, NX]
    ny = cflt[c, NY]
    px = nx * drn - ny * drt
    py = ny * drn + nx * drt
    v[a, 0] -= invm[a, 0] * px
    v[a, 1] -= invm[a, 1] * py
    v[a, 2] -= invm[a, 2] * (cflt[c, CNA] * drn + cflt[c, CTA] * drt)
    v[b, 0] += invm[b, 0] * px
    v[b, 1] += invm[b, 1] * py
    v[b, 2] += invm[b, 2] * (cflt[c, CNB] * drn + cflt[c, CTB] * drt)


@njit(cache=True, inline="always")
def apply_impulse_mobile(v, invm, cint, cflt, c, drn, drt):
    """apply_impulse, leaving A's v alone when A cannot move (a fixed wall: its M⁻¹ is 0, so the
    update would write back its own value, ±0 added). B is a grain (a wall is always A). The
    coloured order's threads use this: no two of them write a fixed wall's row at once."""
    a = cint[c, A]
    b = cint[c, B]
    nx = cflt[c, NX]
    ny = cflt[c, NY]
    px = nx * drn - ny * drt
    py = ny * drn + nx * drt
    if invm[a, 0] + invm[a, 1] + invm[a, 2] > 0.0:
        v[a, 0] -= invm[a, 0] * px
        v[a, 1] -= invm[a, 1] * py
        v[a, 2] -= invm[a, 2] * (cflt[c, CNA] * drn + cflt[c, CTA] * drt)
    v[b, 0] += invm[b, 0] * px
    v[b, 1] += invm[b, 1] * py
    v[b, 2] += invm[b, 2] * (cflt[c, CNB] * drn + cflt[c, CTB] * drt)


@njit(cache=True)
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
