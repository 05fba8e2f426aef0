"""Contact detection at the predicted configuration: the first stage of the step.

    transform_vertices   world coordinates of every grain vertex at q_m
    detect_contacts      broad phase (uniform cell grid, O(N); row bands on threads when big:
                         rows.detect_contacts_threaded) and the narrow phase per pair:
    collide_polygons     polygon–polygon, Box2D's reference-face clipping (0, 1 or 2 points;
                         one at the true closest points when corners face each other)
    collide_wall         polygon–half-plane (the two vertices closest to the face)

Every contact point closer than the margin (speculative contacts) gets a row in (cint, cflt)
with A, B, its feature id, the normal from A to B, the gap and the point; the later stages fill
in the rest (layout.py).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .closest import closest_points
from .jit import kernel
from .layout import (A, B, CORNER_FID, CORNER_SEP, FID, FLIP_TOL, GAP, GRAIN, MU, NX, NY, OPEN, PX, PY, STATUS,
                     WALL)

# The narrow phase is inlined into the pair loop (inline="always": numba's own inlining, before
# LLVM): as calls, each pair paid for passing a dozen arrays and their reference counts, ~20 %
# of detection.


@njit(cache=True, inline="always")
def grain_vertices(qm, voff, vbody, vworld, i):
    """World coordinates of grain i's vertices at configuration qm."""
    c = math.cos(qm[i, 2])
    s = math.sin(qm[i, 2])
    for k in range(voff[i], voff[i + 1]):
        vworld[k, 0] = qm[i, 0] + c * vbody[k, 0] - s * vbody[k, 1]
        vworld[k, 1] = qm[i, 1] + s * vbody[k, 0] + c * vbody[k, 1]


@kernel
def transform_vertices(qm, kind, voff, vbody, vworld):
    """World coordinates of every grain vertex at configuration qm."""
    for i in range(qm.shape[0]):
        if kind[i] == GRAIN:
            grain_vertices(qm, voff, vbody, vworld, i)


# ----------------------------------------------------------------------------- narrow phase
SAT_SKIP_TOL = 1e-9   # m: an edge is skipped only when it is sure to lose by more than this,
                      # far above the round-off of a separation (~1e-17 m)


@njit(cache=True, inline="always")
def grain_edges(qm, voff, vworld, edges, inner, i):
    """edge_normals for grain i."""
    o = voff[i]
    n = voff[i + 1] - o
    rin = np.inf
    for k in range(n):
        j = k + 1 if k + 1 < n else 0
        ex = vworld[o + j, 0] - vworld[o + k, 0]
        ey = vworld[o + j, 1] - vworld[o + k, 1]
        length = math.sqrt(ex * ex + ey * ey)
        inv = 1.0 / length
        nx = ey * inv
        ny = -ex * inv
        edges[o + k, 0] = nx
        edges[o + k, 1] = ny
        edges[o + k, 2] = length
        rin = min(rin, nx * (vworld[o + k, 0] - qm[i, 0]) + ny * (vworld[o + k, 1] - qm[i, 1]))
    inner[i] = rin


@kernel
def edge_normals(qm, voff, vworld, kind, edges, inner):
    """edges[k] = (n_x, n_y, length) of the edge from vertex k to the next vertex of its grain:
    the outward unit normal and the length, computed once per step for every pair that uses the
    edge (as 1/√(e·e) times the edge, the same arithmetic as the pair test had); inner[i] = the
    distance from grain i's centre to its nearest edge line (a disc of that radius about the
    centre lies inside the grain)."""
    for i in range(kind.shape[0]):
        if kind[i] == GRAIN:
            grain_edges(qm, voff, vworld, edges, inner, i)


@njit(cache=True, inline="always")
def _edge_separation(vw, edges, i, ob, nb):
    """Smallest separation of the nb vertices from ob along the outward normal of edge i."""
    x1 = vw[i, 0]
    y1 = vw[i, 1]
    nx = edges[i, 0]
    ny = edges[i, 1]
    s = np.inf
    for k in range(nb):
        d = nx * (vw[ob + k, 0] - x1) + ny * (vw[ob + k, 1] - y1)
        if d < s:
            s = d
    return s


@njit(cache=True, inline="always")
def _max_separation(vw, edges, oa, na, ob, nb, cbx, cby, rin_b, margin):
    """Largest over A's edges of the smallest separation of B's vertices along that edge's
    outward normal (separating-axis test); returns (separation, edge index), the first such edge
    on a tie. Stops at the first edge that separates by more than `margin` (no contact then).

    An edge's separation is at most that of B's inner disc, (centre − edge)·n − rin_b (the disc
    lies in B); the edge with the largest such bound is tried first, and an edge whose bound is
    below its separation by more than SAT_SKIP_TOL cannot be the largest: it is skipped. The
    answer is the full test's, bit for bit."""
    top = 0
    bmax = -np.inf
    for i in range(na):
        bound = edges[oa + i, 0] * (cbx - vw[oa + i, 0]) + edges[oa + i, 1] * (cby - vw[oa + i, 1])
        if bound > bmax:
            bmax = bound
            top = i
    s_top = _edge_separation(vw, edges, oa + top, ob, nb)
    if s_top > margin:
        return s_top, top
    floor = s_top + rin_b - SAT_SKIP_TOL
    best = -np.inf
    best_i = 0
    for i in range(na):
        if i == top:
            s = s_top
        else:
            bound = edges[oa + i, 0] * (cbx - vw[oa + i, 0]) \
                + edges[oa + i, 1] * (cby - vw[oa + i, 1])
            if bound < floor:
                continue
            s = _edge_separation(vw, edges, oa + i, ob, nb)
        if s > best:
            best = s
            best_i = i
            if s > margin:
                break
    return best, best_i


@njit(cache=True, inline="always")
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


@njit(cache=True, inline="always")
def collide_polygons(ia, ib, qm, vw, edges, inner, voff, margin, mu, cint, cflt, nc):
    """Contact points of two convex polygons (Box2D's reference-face clipping).

    The reference face is the edge of largest separation (SAT) over both polygons; the incident
    face is the other polygon's edge most anti-parallel to it; the incident edge is clipped to the
    reference face's extent and every clipped end closer than `margin` becomes a point, placed
    midway between the incident point and the reference face. 0, 1 or 2 points; the normal points
    from the reference polygon (A) to the incident one (B). edges, inner: edge_normals of vw.

    FID = reference edge·8 + the incident vertex the point comes from (its clipped end), so a
    vertex keeps its id when the incident edge turns over to its neighbour (a corner resting on a
    face); a pair's points are written in FID order. When the incident edge lies wholly beyond the
    reference face's extent and the polygons are apart by more than CORNER_SEP·margin (corner
    facing corner), the face pair is not where they are closest: the pair gets one point at
    their true closest points instead (closest.closest_points), whose gap is the true distance
    and whose normal joins the two points. Closer than that (a contact that may carry a load)
    the clipped face points stay, as in Box2D: the direction between two points a round-off
    apart is not a normal.
    """
    oa = voff[ia]
    na = voff[ia + 1] - oa
    ob = voff[ib]
    nb = voff[ib + 1] - ob
    sa, ea = _max_separation(vw, edges, oa, na, ob, nb, qm[ib, 0], qm[ib, 1], inner[ib], margin)
    if sa > margin:
        return nc
    sb, eb = _max_separation(vw, edges, ob, nb, oa, na, qm[ia, 0], qm[ia, 1], inner[ia], margin)
    if sb > margin:
        return nc
    if sb > sa + FLIP_TOL:
        ra, oref, nref, eref, sref, oinc, ninc, ri = ib, ob, nb, eb, sb, oa, na, ia
    else:
        ra, oref, nref, eref, sref, oinc, ninc, ri = ia, oa, na, ea, sa, ob, nb, ib
    # reference edge v1 -> v2, outward normal n, tangent te along the edge
    j = eref + 1 if eref + 1 < nref else 0
    v1x = vw[oref + eref, 0]
    v1y = vw[oref + eref, 1]
    ex = vw[oref + j, 0] - v1x
    ey = vw[oref + j, 1] - v1y
    length = edges[oref + eref, 2]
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
        d = (nx * fy - ny * fx) / edges[oinc + i, 2]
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
    if (upper2 < 0.0 or lower2 > length) and sref > CORNER_SEP * margin:   # corner facing corner
        d, ax, ay, bx, by, fref, finc = closest_points(vw, oref, nref, oinc, ninc)
        if d < margin:
            nc = _add_contact(cint, cflt, nc, ra, ri, CORNER_FID + fref * 8 + finc, (bx - ax) / d,
                              (by - ay) / d, d, 0.5 * (ax + bx), 0.5 * (ay + by), mu)
        return nc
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
    fid_lo = eref * 8 + k           # the lower end comes from vertex k, the upper from einc
    fid_up = eref * 8 + einc
    sep_lo = nx * (lox - v1x) + ny * (loy - v1y)
    sep_up = nx * (upx - v1x) + ny * (upy - v1y)
    if fid_up < fid_lo and sep_up < margin:      # the pair's points in FID order
        nc = _add_contact(cint, cflt, nc, ra, ri, fid_up, nx, ny, sep_up,
                          upx - 0.5 * sep_up * nx, upy - 0.5 * sep_up * ny, mu)
    if sep_lo < margin:
        nc = _add_contact(cint, cflt, nc, ra, ri, fid_lo, nx, ny, sep_lo,
                          lox - 0.5 * sep_lo * nx, loy - 0.5 * sep_lo * ny, mu)
    if fid_lo < fid_up and sep_up < margin:
        nc = _add_contact(cint, cflt, nc, ra, ri, fid_up, nx, ny, sep_up,
                          upx - 0.5 * sep_up * nx, upy - 0.5 * sep_up * ny, mu)
    return nc


@njit(cache=True, inline="always")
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
DETECT_CHUNKS = 8         # row bands of the cell grid detected side by side (fixed: the contact
                          # order is the one-thread order whatever the number of threads)
DETECT_PAR_MIN = 500      # grains from which detection runs in bands on threads and a sequential
                          # run takes kernels.step_threaded (950 grains: 0.94× a step, 2 threads)


@njit(cache=True)
def _cell_grid(qm, kind, radius, margin):
    """Counting sort of the grain centres into a uniform grid of cells (cell = largest bounding
    diameter + margin): (start, order, gx, gy); order[start[c]:start[c+1]] are cell c's grains.

    The grid covers the grains' bounding box, in at most 4 cells per grain + 16. When that box
    is too big for it (a few grains flung far from the rest), the grid covers the central 98 %
    of the centres instead (all but the outermost one on each side below 100 grains), doubling the cell until it fits, and the grains outside fall in its
    border cells (a clamp keeps neighbours in neighbouring cells, so no contact is lost): the
    memory stays O(N) and the pile keeps its small cells. A centre that is not a finite number
    raises FloatingPointError (the dynamics blew up: nothing sensible can be detected)."""
    nb = qm.shape[0]
    ng = 0
    rmax = 0.0
    xmin = np.inf
    ymin = np.inf
    xmax = -np.inf
    ymax = -np.inf
    for i in range(nb):
        if kind[i] == GRAIN:
            if not (math.isfinite(qm[i, 0]) and math.isfinite(qm[i, 1])):
                raise FloatingPointError("contact detection: a grain's position is not finite "
                                         "(NaN or infinite): the simulation blew up")
            ng += 1
            rmax = max(rmax, radius[i])
            xmin = min(xmin, qm[i, 0])
            xmax = max(xmax, qm[i, 0])
            ymin = min(ymin, qm[i, 1])
            ymax = max(ymax, qm[i, 1])
    cell = 2.0 * rmax + margin
    if (xmax - xmin) / cell * ((ymax - ymin) / cell) > 4.0 * ng + 16.0:
        xs = np.empty(ng)
        ys = np.empty(ng)
        k = 0
        for i in range(nb):
            if kind[i] == GRAIN:
                xs[k] = qm[i, 0]
                ys[k] = qm[i, 1]
                k += 1
        xs.sort()
        ys.sort()
        cut = max(ng // 100, 1) if ng > 2 else 0
        xmin, xmax, ymin, ymax = xs[cut], xs[ng - 1 - cut], ys[cut], ys[ng - 1 - cut]
        if not (math.isfinite(xmax - xmin) and math.isfinite(ymax - ymin)):
            raise FloatingPointError("contact detection: the grains are spread over more than "
                                     "1e308 m: the simulation blew up")
        while (xmax - xmin) / cell * ((ymax - ymin) / cell) > 4.0 * ng + 16.0:
            cell *= 2.0
    gx = int((xmax - xmin) / cell) + 1
    gy = int((ymax - ymin) / cell) + 1
    ncell = gx * gy
    cell_of = np.empty(nb, np.int64)
    start = np.zeros(ncell + 1, np.int64)
    for i in range(nb):
        if kind[i] == GRAIN:     # clamped as floats: a far grain's index would overflow an int
            cx = int(min(max((qm[i, 0] - xmin) / cell, 0.0), gx - 1.0))
            cy = int(min(max((qm[i, 1] - ymin) / cell, 0.0), gy - 1.0))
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
    return start, order, gx, gy


@kernel
def _cell_contacts(c0, c1, start, order, gx, gy, qm, voff, vworld, edges, inner, radius, mat,
                   mutab, margin, cint, cflt):
    """Grain–grain contacts of cells c0 … c1 − 1 with the grains of their half stencil (same
    cell, later entries; then E, NW, N, NE), in cell order, into cint/cflt from row 0; returns
    their number (may exceed the arrays' length)."""
    nc = 0
    for c in range(c0, c1):
        cx = c % gx
        cy = c // gx
        for p in range(start[c], start[c + 1]):
            i = order[p]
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
                        nc = collide_polygons(a, b, qm, vworld, edges, inner, voff, margin,
                                              mutab[mat[a], mat[b]], cint, cflt, nc)
    return nc


@kernel
def _wall_contacts(qm, kind, voff, vworld, radius, wnorm, mat, mutab, margin, cint, cflt, nc):
    """Every grain against every wall, by the distance of its centre to the face: O(N·walls)."""
    nb = qm.shape[0]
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


@njit(cache=True)
def detect_contacts(qm, kind, voff, vworld, radius, wnorm, mat, mutab, margin, cint, cflt):
    """All contact points at configuration qm; returns their number (may exceed capacity).

    Broad phase on a uniform cell grid (_cell_grid: counting sort of the grain centres, half
    stencil of neighbour cells): O(N); then the walls against every grain (O(N·walls))."""
    nc = 0
    for i in range(qm.shape[0]):
        if kind[i] == GRAIN:
            edges = np.empty((vworld.shape[0], 3))
            inner = np.empty(qm.shape[0])
            edge_normals(qm, voff, vworld, kind, edges, inner)
            start, order, gx, gy = _cell_grid(qm, kind, radius, margin)
            nc = _cell_contacts(0, gx * gy, start, order, gx, gy, qm, voff, vworld, edges, inner,
                                radius, mat, mutab, margin, cint, cflt)
            break
    return _wall_contacts(qm, kind, voff, vworld, radius, wnorm, mat, mutab, margin, cint, cflt,
                          nc)
