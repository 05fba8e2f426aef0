"""Numba kernels of one Moreau–Jean time step, on flat arrays only (layout in `layout.py`).

The step (θ-method, Jean 1999; as in LMGC90):

    q_m   = q + (1−θ) h v                          predict_positions
    contacts detected at q_m                       transform_vertices, detect_contacts
    W_αα, lever arms of every contact              build_local_problem
    v_free = v + h M⁻¹ F(t + θh)                   free_velocity
    v = v_free + M⁻¹ H r_prev (matched ids)        warm_start
    nonlinear Gauss–Seidel on (W, u_free, μ)       nlgs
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

import math

import numpy as np
from numba import njit

from .layout import (A, B, CNA, CNB, CTA, CTB, FID, FID_BASE, GAP, GRAIN, MU, NCF, NX, NY,
                     OPEN, PX, PY, RN, RT, SLIDE, STATUS, STICK, UN, UT, WALL, WNN, WNT, WTT,
                     ST_CONV, ST_ITER, ST_MDVOR, ST_NACT, ST_NC, ST_OVERLAP, ST_QDV, ST_QDVR)

# Parameter vector of a step (floats), filled by the Python wrapper.
P_H, P_THETA, P_TOL, P_MAXIT, P_MARGIN, P_T, P_FMEAN, P_FAMP, P_OMEGA, P_DRIVEN, P_BETA, P_SLOP, P_MINIT = range(13)
NPAR = 13

FLIP_TOL = 1.0e-6   # m: prefer polygon A as reference unless B separates by more (stable ids)
# The NLGS inner loop (nlgs, solve_local, local_velocity, apply_impulse) is compiled with
# fastmath: reassociation cuts a local solve from 18 to 15 ns; results stay deterministic.
SLIDE_TOL = 1.0e-12  # round-off allowance of the slide test, relative to the terms of u_t
MAX_VERTICES = 8     # feature ids (ref edge · 8 + incident edge) need at most 8 vertices


# ----------------------------------------------------------------------------- kinematics
@njit(cache=True)
def predict_positions(q, v, h, theta, qm):
    """q_m = q + (1−θ) h v."""
    c = (1.0 - theta) * h
    for i in range(q.shape[0]):
        for k in range(3):
            qm[i, k] = q[i, k] + c * v[i, k]


@njit(cache=True)
def update_positions(qm, v, h, theta, q):
    """q⁺ = q_m + θ h v⁺."""
    c = theta * h
    for i in range(q.shape[0]):
        for k in range(3):
            q[i, k] = qm[i, k] + c * v[i, k]


@njit(cache=True)
def transform_vertices(qm, kind, voff, vbody, vworld):
    """World coordinates of every grain vertex at configuration qm."""
    for i in range(qm.shape[0]):
        if kind[i] != GRAIN:
            continue
        c = math.cos(qm[i, 2])
        s = math.sin(qm[i, 2])
        for k in range(voff[i], voff[i + 1]):
            vworld[k, 0] = qm[i, 0] + c * vbody[k, 0] - s * vbody[k, 1]
            vworld[k, 1] = qm[i, 1] + s * vbody[k, 0] + c * vbody[k, 1]


# ----------------------------------------------------------------------------- narrow phase
@njit(cache=True)
def _max_separation(vw, oa, na, ob, nb):
    """Largest over A's edges of the smallest separation of B's vertices along that edge's
    outward normal (separating-axis test); returns (separation, edge index)."""
    best = -np.inf
    best_i = 0
    for i in range(na):
        j = i + 1 if i + 1 < na else 0
        x1 = vw[oa + i, 0]
        y1 = vw[oa + i, 1]
        ex = vw[oa + j, 0] - x1
        ey = vw[oa + j, 1] - y1
        inv = 1.0 / math.sqrt(ex * ex + ey * ey)
        nx = ey * inv
        ny = -ex * inv
        s = np.inf
        for k in range(nb):
            d = nx * (vw[ob + k, 0] - x1) + ny * (vw[ob + k, 1] - y1)
            if d < s:
                s = d
        if s > best:
            best = s
            best_i = i
    return best, best_i


@njit(cache=True)
def _add_contact(cint, cflt, nc, a, b, fid, nx, ny, gap, px, py, mu):
    if nc < cint.shape[0]:
        cint[nc, A] = a
        cint[nc, B] = b
        cint[nc, FID] = fid
        cint[nc, STATUS] = OPEN
        cflt[nc, NX] = nx
        cflt[nc, NY] = ny
        cflt[nc, GAP] = gap
        cflt[nc, PX] = px
        cflt[nc, PY] = py
        cflt[nc, MU] = mu
    return nc + 1


@njit(cache=True)
def collide_polygons(ia, ib, vw, voff, margin, mu, cint, cflt, nc):
    """Contact points of two convex polygons (Box2D's reference-face clipping).

    The reference face is the edge of largest separation (SAT) over both polygons; the incident
    face is the other polygon's edge most anti-parallel to it; the incident edge is clipped to the
    reference face's extent and every clipped end closer than `margin` becomes a point, placed
    midway between the incident point and the reference face. 0, 1 or 2 points; the normal points
    from the reference polygon (A) to the incident one (B).
    """
    oa = voff[ia]
    na = voff[ia + 1] - oa
    ob = voff[ib]
    nb = voff[ib + 1] - ob
    sa, ea = _max_separation(vw, oa, na, ob, nb)
    if sa > margin:
        return nc
    sb, eb = _max_separation(vw, ob, nb, oa, na)
    if sb > margin:
        return nc
    if sb > sa + FLIP_TOL:
        ra, oref, nref, eref, oinc, ninc, ri = ib, ob, nb, eb, oa, na, ia
    else:
        ra, oref, nref, eref, oinc, ninc, ri = ia, oa, na, ea, ob, nb, ib
    # reference edge v1 -> v2, outward normal n, tangent te along the edge
    j = eref + 1 if eref + 1 < nref else 0
    v1x = vw[oref + eref, 0]
    v1y = vw[oref + eref, 1]
    ex = vw[oref + j, 0] - v1x
    ey = vw[oref + j, 1] - v1y
    length = math.sqrt(ex * ex + ey * ey)
    tex = ex / length
    tey = ey / length
    nx = tey
    ny = -tex
    # incident edge: most anti-parallel outward normal
    einc = 0
    dmin = np.inf
    for i in range(ninc):
        k = i + 1 if i + 1 < ninc else 0
        fx = vw[oinc + k, 0] - vw[oinc + i, 0]
        fy = vw[oinc + k, 1] - vw[oinc + i, 1]
        d = (nx * fy - ny * fx) / math.sqrt(fx * fx + fy * fy)
        if d < dmin:
            dmin = d
            einc = i
    k = einc + 1 if einc + 1 < ninc else 0
    i1x = vw[oinc + einc, 0]
    i1y = vw[oinc + einc, 1]
    i2x = vw[oinc + k, 0]
    i2y = vw[oinc + k, 1]
    # incident edge runs against the reference edge: i2 is at the lower abscissa
    upper2 = tex * (i1x - v1x) + tey * (i1y - v1y)
    lower2 = tex * (i2x - v1x) + tey * (i2y - v1y)
    span = upper2 - lower2
    lox, loy = i2x, i2y
    upx, upy = i1x, i1y
    if span > 1e-12:
        if lower2 < 0.0:
            s = (0.0 - lower2) / span
            lox = i2x + s * (i1x - i2x)
            loy = i2y + s * (i1y - i2y)
        if upper2 > length:
            s = (length - lower2) / span
            upx = i2x + s * (i1x - i2x)
            upy = i2y + s * (i1y - i2y)
    base = (eref * 8 + einc) * 2
    sep = nx * (lox - v1x) + ny * (loy - v1y)
    if sep < margin:
        nc = _add_contact(cint, cflt, nc, ra, ri, base, nx, ny, sep,
                          lox - 0.5 * sep * nx, loy - 0.5 * sep * ny, mu)
    sep = nx * (upx - v1x) + ny * (upy - v1y)
    if sep < margin:
        nc = _add_contact(cint, cflt, nc, ra, ri, base + 1, nx, ny, sep,
                          upx - 0.5 * sep * nx, upy - 0.5 * sep * ny, mu)
    return nc


@njit(cache=True)
def collide_wall(iw, ig, qm, wnorm, vw, voff, margin, mu, cint, cflt, nc):
    """Contact points of grain ig with the half-plane wall iw: its (at most) two vertices
    closest to the wall face, when closer than `margin`. Normal = the wall's inward normal."""
    nx = wnorm[iw, 0]
    ny = wnorm[iw, 1]
    og = voff[ig]
    ng = voff[ig + 1] - og
    k1 = -1
    k2 = -1
    s1 = np.inf
    s2 = np.inf
    for k in range(ng):
        s = nx * (vw[og + k, 0] - qm[iw, 0]) + ny * (vw[og + k, 1] - qm[iw, 1])
        if s < s1:
            k2, s2 = k1, s1
            k1, s1 = k, s
        elif s < s2:
            k2, s2 = k, s
    if s1 < margin:
        nc = _add_contact(cint, cflt, nc, iw, ig, k1, nx, ny, s1,
                          vw[og + k1, 0] - 0.5 * s1 * nx, vw[og + k1, 1] - 0.5 * s1 * ny, mu)
    if s2 < margin:
        nc = _add_contact(cint, cflt, nc, iw, ig, k2, nx, ny, s2,
                          vw[og + k2, 0] - 0.5 * s2 * nx, vw[og + k2, 1] - 0.5 * s2 * ny, mu)
    return nc


# ----------------------------------------------------------------------------- broad phase
@njit(cache=True)
def detect_contacts(qm, kind, voff, vworld, radius, wnorm, mat, mutab, margin, cint, cflt):
    """All contact points at configuration qm; returns their number (may exceed capacity).

    Broad phase on a uniform cell grid (cell = largest bounding diameter + margin, counting sort
    of the grain centres, half stencil of neighbour cells): O(N). Walls are tested against every
    grain by the distance of its centre to the wall face: O(N·walls).
    """
    nb = qm.shape[0]
    ng = 0
    rmax = 0.0
    xmin = np.inf
    ymin = np.inf
    xmax = -np.inf
    ymax = -np.inf
    for i in range(nb):
        if kind[i] == GRAIN:
            ng += 1
            rmax = max(rmax, radius[i])
            xmin = min(xmin, qm[i, 0])
            xmax = max(xmax, qm[i, 0])
            ymin = min(ymin, qm[i, 1])
            ymax = max(ymax, qm[i, 1])
    nc = 0
    if ng > 0:
        cell = 2.0 * rmax + margin
        gx = int((xmax - xmin) / cell) + 1
        gy = int((ymax - ymin) / cell) + 1
        ncell = gx * gy
        cell_of = np.empty(nb, np.int64)
        start = np.zeros(ncell + 1, np.int64)
        for i in range(nb):
            if kind[i] == GRAIN:
                cx = min(int((qm[i, 0] - xmin) / cell), gx - 1)
                cy = min(int((qm[i, 1] - ymin) / cell), gy - 1)
                cell_of[i] = cy * gx + cx
                start[cell_of[i] + 1] += 1
        for c in range(ncell):
            start[c + 1] += start[c]
        fill = start[:-1].copy()
        order = np.empty(ng, np.int64)
        for i in range(nb):
            if kind[i] == GRAIN:
                order[fill[cell_of[i]]] = i
                fill[cell_of[i]] += 1
        for c in range(ncell):
            cx = c % gx
            cy = c // gx
            for p in range(start[c], start[c + 1]):
                i = order[p]
                # same cell (later entries), then the half stencil E, NW, N, NE
                for nbr in range(5):
                    if nbr == 0:
                        ox, oy = 0, 0
                    elif nbr == 1:
                        ox, oy = 1, 0
                    elif nbr == 2:
                        ox, oy = -1, 1
                    elif nbr == 3:
                        ox, oy = 0, 1
                    else:
                        ox, oy = 1, 1
                    kx = cx + ox
                    ky = cy + oy
                    if kx < 0 or kx >= gx or ky >= gy:
                        continue
                    c2 = ky * gx + kx
                    p0 = p + 1 if nbr == 0 else start[c2]
                    for p2 in range(p0, start[c2 + 1]):
                        j = order[p2]
                        dx = qm[j, 0] - qm[i, 0]
                        dy = qm[j, 1] - qm[i, 1]
                        rr = radius[i] + radius[j] + margin
                        if dx * dx + dy * dy < rr * rr:
                            a, b = (i, j) if i < j else (j, i)
                            nc = collide_polygons(a, b, vworld, voff, margin,
                                                  mutab[mat[a], mat[b]], cint, cflt, nc)
    for w in range(nb):
        if kind[w] != WALL:
            continue
        for i in range(nb):
            if kind[i] != GRAIN:
                continue
            d = wnorm[w, 0] * (qm[i, 0] - qm[w, 0]) + wnorm[w, 1] * (qm[i, 1] - qm[w, 1])
            if d < radius[i] + margin:
                nc = collide_wall(w, i, qm, wnorm, vworld, voff, margin,
                                  mutab[mat[w], mat[i]], cint, cflt, nc)
    return nc


# ----------------------------------------------------------------------------- local problem
@njit(cache=True)
def build_local_problem(qm, invm, cint, cflt, nc):
    """Lever arms and the Delassus block W_αα = Σ_bodies J M⁻¹ Jᵀ of every contact.

    With t = (−n_y, n_x) and r the arm from a body's centre to the contact point, the local
    velocity is u = (v_B + ω_B × r_B − v_A − ω_A × r_A)·(n, t).
    """
    for c in range(nc):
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


@njit(cache=True)
def free_velocity(v, invm, fext, h, driven, fdrive):
    """v_free = v + h M⁻¹ F; F = fext plus the drive force fdrive (N, along +x) on `driven`."""
    for i in range(v.shape[0]):
        for k in range(3):
            v[i, k] += h * invm[i, k] * fext[i, k]
    if driven >= 0:
        v[driven, 0] += h * invm[driven, 0] * fdrive


@njit(cache=True, fastmath=True)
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


@njit(cache=True)
def contact_key(a, b, fid, nb):
    """Warm-start key of a contact: (A·nb + B)·FID_BASE + FID (scalars or int arrays)."""
    return (a * nb + b) * FID_BASE + fid


def split_key(key, nb):
    """(A, B, FID) of warm-start keys, the inverse of contact_key (numpy, not compiled)."""
    pair, fid = np.divmod(key, FID_BASE)
    a, b = np.divmod(pair, nb)
    return a, b, fid


@njit(cache=True)
def warm_start(v, invm, cint, cflt, nc, wkeys, wr, nw):
    """Start every contact from last step's impulse on the same (pair, feature), and add it to v.

    wkeys[:nw] are sorted; unmatched contacts start from zero."""
    nb = v.shape[0]
    for c in range(nc):
        key = contact_key(cint[c, A], cint[c, B], cint[c, FID], nb)
        k = np.searchsorted(wkeys[:nw], key)
        if k < nw and wkeys[k] == key:
            cflt[c, RN] = wr[k, 0]
            cflt[c, RT] = wr[k, 1]
            apply_impulse(v, invm, cint, cflt, c, wr[k, 0], wr[k, 1])
        else:
            cflt[c, RN] = 0.0
            cflt[c, RT] = 0.0


@njit(cache=True, fastmath=True)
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


@njit(cache=True, fastmath=True)
def solve_local(wnn, wnt, wtt, mu, bn, bt):
    """Exact solution r of the 2D Signorini–Coulomb problem u = W r + b:

        0 ≤ r_n ⊥ u_n ≥ 0,   |r_t| ≤ μ r_n,   u_t ≠ 0 ⇒ r_t = −μ r_n sign(u_t).

    Cases in order: open (b_n ≥ 0), stick (u = 0 inside the cone), slide in the direction the
    stick solution leaves the cone, then the other. Returns (r_n, r_t, status)."""
    if bn >= 0.0:
        return 0.0, 0.0, OPEN
    det = wnn * wtt - wnt * wnt
    s = 1.0
    if det > 1e-12 * wnn * wtt:
        rn = (wnt * bt - wtt * bn) / det
        rt = (wnt * bn - wnn * bt) / det
        if rn > 0.0 and abs(rt) <= mu * rn:
            return rn, rt, STICK
        s = 1.0 if rt < 0.0 else -1.0   # r_t = −s μ r_n
    for _ in range(2):
        den = wnn - s * mu * wnt
        if den > 0.0:
            rn = -bn / den
            rt = -s * mu * rn
            ut = wnt * rn + wtt * rt + bt
            # on the cone's edge stick and slide coincide: allow round-off in the slip's sign
            if s * ut >= -SLIDE_TOL * (abs(wnt * rn) + abs(wtt * rt) + abs(bt)):
                return rn, rt, SLIDE
        s = -s
    rn = -bn / wnn   # not reached for a positive definite W (tested on cone-edge problems)
    return rn, 0.0, SLIDE


@njit(cache=True, fastmath=True)
def nlgs(v, invm, cint, cflt, nc, h, theta, beta, slop, tol, min_iter, max_iter, stats):
    """Nonlinear Gauss–Seidel over the contacts until 'Quad' convergence or max_iter sweeps.

    Body velocities carry Σ M⁻¹ H r, so each local solve reads its u from them (O(1) per
    contact) and pushes its impulse change back. Writes iterations, convergence and the three
    norms into stats; returns True when converged."""
    inv_th = 1.0 / (theta * h)
    shift = np.empty(nc)
    for c in range(nc):
        g = cflt[c, GAP]
        shift[c] = (g if g > 0.0 else beta * min(0.0, g + slop)) * inv_th
        un, ut = local_velocity(v, cint, cflt, c)
        cflt[c, UN] = un
        cflt[c, UT] = ut
    it = 0
    converged = nc == 0
    qdv = 0.0
    qdvr = 0.0
    mdvor = 0.0
    nact = 0
    while not converged and it < max_iter:
        it += 1
        s_dvdv = 0.0
        s_wrwr = 0.0
        s_dvdvrr = 0.0
        s_wrr = 0.0
        s_dvor = 0.0
        nact = 0
        for c in range(nc):
            wnn = cflt[c, WNN]
            wnt = cflt[c, WNT]
            wtt = cflt[c, WTT]
            rn0 = cflt[c, RN]
            rt0 = cflt[c, RT]
            un, ut = local_velocity(v, cint, cflt, c)
            bn = un - wnn * rn0 - wnt * rt0
            bt = ut - wnt * rn0 - wtt * rt0
            rn, rt, st = solve_local(wnn, wnt, wtt, cflt[c, MU], bn + shift[c], bt)
            apply_impulse(v, invm, cint, cflt, c, rn - rn0, rt - rt0)
            cflt[c, RN] = rn
            cflt[c, RT] = rt
            cint[c, 3] = st
            wrn = wnn * rn + wnt * rt
            wrt = wnt * rn + wtt * rt
            un = wrn + bn
            ut = wrt + bt
            dvn = un - cflt[c, UN]
            dvt = ut - cflt[c, UT]
            cflt[c, UN] = un
            cflt[c, UT] = ut
            if rn > 0.0:
                nact += 1
                dv2 = dvn * dvn + dvt * dvt
                s_dvdv += dv2
                s_wrwr += wrn * wrn + wrt * wrt
                s_dvdvrr += dv2 * (rn * rn + rt * rt)
                s_wrr += wrn * rn + wrt * rt
                s_dvor += rn * dvn + rt * dvt
        if nact == 0:
            qdv = qdvr = mdvor = 0.0
            converged = it >= min_iter
            continue
        quad_wr = math.sqrt(s_wrwr / nact)
        mean_wrr = s_wrr / nact
        qdv = math.sqrt(s_dvdv / nact) / (quad_wr * tol) if quad_wr > 0.0 else 0.0
        qdvr = math.sqrt(s_dvdvrr / nact) / (mean_wrr * tol) if mean_wrr > 0.0 else 0.0
        mdvor = abs(s_dvor) / (s_wrr * tol) if s_wrr > 0.0 else 0.0
        converged = qdv < 1.0 and qdvr < 1.0 and mdvor < 1.0 and it >= min_iter
    stats[ST_ITER] = it
    stats[ST_CONV] = 1.0 if converged else 0.0
    stats[ST_QDV] = qdv
    stats[ST_QDVR] = qdvr
    stats[ST_MDVOR] = mdvor
    stats[ST_NACT] = nact
    return converged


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


@njit(cache=True)
def store_impulses(cint, cflt, nc, nb, wkeys, wr):
    """Keep (pair, feature) → (r_n, r_t) of this step, sorted by key; returns their number."""
    keys = np.empty(nc, np.int64)
    for c in range(nc):
        keys[c] = contact_key(cint[c, A], cint[c, B], cint[c, FID], nb)
    order = np.argsort(keys)
    for k in range(nc):
        c = order[k]
        wkeys[k] = keys[c]
        wr[k, 0] = cflt[c, RN]
        wr[k, 1] = cflt[c, RT]
    return nc


@njit(cache=True)
def drive_force(t, fmean, famp, omega):
    """f(t) = (fmax+fmin)/2 − (fmax−fmin)/2 · sin(ω t): compressive force on the driven wall."""
    return fmean - famp * math.sin(omega * t)


# ----------------------------------------------------------------------------- the step
@njit(cache=True)
def step(q, v, invm, fext, kind, mat, voff, vbody, radius, wnorm, mutab, par,
         qm, vworld, cint, cflt, wkeys, wr, wcount, react, stats):
    """One Moreau–Jean step from t = par[P_T]; returns the number of contacts, or −n when the
    contact arrays (capacity) were too small for the n contacts (nothing is advanced then)."""
    h = par[P_H]
    theta = par[P_THETA]
    margin = par[P_MARGIN]
    predict_positions(q, v, h, theta, qm)
    transform_vertices(qm, kind, voff, vbody, vworld)
    nc = detect_contacts(qm, kind, voff, vworld, radius, wnorm, mat, mutab, margin, cint, cflt)
    if nc > cint.shape[0]:
        return -nc
    build_local_problem(qm, invm, cint, cflt, nc)
    fdrive = -drive_force(par[P_T] + theta * h, par[P_FMEAN], par[P_FAMP], par[P_OMEGA])
    free_velocity(v, invm, fext, h, int(par[P_DRIVEN]), fdrive)
    warm_start(v, invm, cint, cflt, nc, wkeys, wr, wcount[0])
    nlgs(v, invm, cint, cflt, nc, h, theta, par[P_BETA], par[P_SLOP], par[P_TOL], int(par[P_MINIT]),
         int(par[P_MAXIT]), stats)
    update_positions(qm, v, h, theta, q)
    wcount[0] = store_impulses(cint, cflt, nc, q.shape[0], wkeys, wr)
    contact_reactions(cint, cflt, nc, react)
    overlap = 0.0
    for c in range(nc):
        overlap = max(overlap, -cflt[c, GAP])
    stats[ST_NC] = nc
    stats[ST_OVERLAP] = overlap
    par[P_T] += h
    return nc


assert NCF == 17
