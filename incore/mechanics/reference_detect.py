"""Reference backend, stage 1: contact detection in plain numpy and Python (see reference.py).

All-pairs broad phase on bounding circles (O(N²), the kernels use a cell grid), then the same
Box2D reference-face clipping, feature ids, FLIP_TOL rule and midpoint placement as
detect.collide_*, written apart; contacts in the canonical order reference.py describes.
"""
from __future__ import annotations

import numpy as np

from .layout import (A, B, CORNER_FID, CORNER_SEP, FID, FLIP_TOL, GAP, GRAIN, MU, NX, NY, OPEN,
                     PX, PY, STATUS, WALL)

CLIP_SPAN = 1e-12    # m: an incident edge shorter than this along the reference face is not clipped


def transform_vertices(qm, kind, voff, vbody, vworld):
    """World coordinates of every grain vertex at qm: x = x_c + R(θ) x_body."""
    owner = np.repeat(np.arange(len(kind)), np.diff(voff))     # body of every vertex
    k = np.flatnonzero(kind[owner] == GRAIN)
    x, y, theta = qm[owner[k], 0], qm[owner[k], 1], qm[owner[k], 2]
    c, s = np.cos(theta), np.sin(theta)
    vworld[k, 0] = x + c * vbody[k, 0] - s * vbody[k, 1]
    vworld[k, 1] = y + s * vbody[k, 0] + c * vbody[k, 1]


# ----------------------------------------------------------------------------- narrow phase
# A contact point, as the narrow phase returns it:
#     (a, b, fid, nx, ny, gap, px, py, mu)   normal from a to b, gap [m], point (px, py) [m]

def _edges(poly):
    """Lengths and outward unit normals of the edges v_i → v_i+1 of a CCW polygon (n, 2)."""
    e = np.roll(poly, -1, axis=0) - poly
    length = np.hypot(e[:, 0], e[:, 1])
    return length, np.column_stack([e[:, 1], -e[:, 0]]) / length[:, None]


def _max_separation(pa, pb):
    """Separating-axis test: for every edge of pa the smallest distance of pb's vertices along
    its outward normal; returns the largest of these and its edge (first one on a tie)."""
    _, normal = _edges(pa)
    d = ((pb[None, :, :] - pa[:, None, :]) * normal[:, None, :]).sum(axis=2)   # (edge, vertex)
    sep = d.min(axis=1)
    edge = int(np.argmax(sep))
    return float(sep[edge]), edge


def collide_polygons(ia, ib, pa, pb, margin, mu):
    """Contact points of convex polygons ia, ib with world vertices pa, pb (CCW): Box2D's
    reference-face clipping, as documented in detect.collide_polygons.

    1. Reference face: the edge of largest SAT separation over both polygons, on A unless B's
       is larger by more than FLIP_TOL. Nothing if either separation exceeds the margin.
    2. Incident face: the other polygon's edge whose outward normal is most anti-parallel.
    3. If the incident edge lies wholly outside the reference edge's extent [0, length] along
       its tangent and the polygons are apart by more than CORNER_SEP·margin (corner facing
       corner; closer, a contact that may carry a load keeps its face points), one point
       at their true closest points (`corner_contact`), FID = CORNER_FID + reference
       feature·8 + incident feature, gap = their distance, normal along the line joining them.
    4. Otherwise clip the incident edge to that extent; each clipped end closer than the margin
       becomes a point, placed midway between the incident point and the reference face,
       FID = ref edge·8 + the incident vertex of that end. The normal points from the reference
       polygon to the other.
    Returns a list of 0, 1 or 2 contact tuples.
    """
    sa, ea = _max_separation(pa, pb)
    sb, eb = _max_separation(pb, pa)
    if sa > margin or sb > margin:
        return []
    if sb > sa + FLIP_TOL:
        ref, inc, iref, iinc, eref, sref = pb, pa, ib, ia, eb, sb
    else:
        ref, inc, iref, iinc, eref, sref = pa, pb, ia, ib, ea, sa
    ref_len, ref_normal = _edges(ref)
    n = ref_normal[eref]
    tangent = np.array([-n[1], n[0]])          # along the reference edge v1 → v2
    length = ref_len[eref]
    v1 = ref[eref]

    _, inc_normal = _edges(inc)
    einc = int(np.argmin(inc_normal @ n))
    i1, i2 = inc[einc], inc[(einc + 1) % len(inc)]
    # an anti-parallel incident edge runs against the reference edge: i2 is at the lower abscissa
    u_hi = float(tangent @ (i1 - v1))
    u_lo = float(tangent @ (i2 - v1))
    if (u_hi < 0.0 or u_lo > length) and sref > CORNER_SEP * margin:     # corner facing corner
        return corner_contact(iref, iinc, ref, inc, margin, mu)
    span = u_hi - u_lo
    lo, hi = i2, i1
    if span > CLIP_SPAN:
        if u_lo < 0.0:
            lo = i2 + ((0.0 - u_lo) / span) * (i1 - i2)
        if u_hi > length:
            hi = i2 + ((length - u_lo) / span) * (i1 - i2)

    out = []
    for vertex, p in (((einc + 1) % len(inc), lo), (einc, hi)):
        gap = float(n @ (p - v1))
        if gap < margin:
            point = p - 0.5 * gap * n
            out.append((iref, iinc, eref * 8 + vertex, float(n[0]), float(n[1]), gap,
                        float(point[0]), float(point[1]), mu))
    return sorted(out, key=lambda c: c[2])


def vertex_edge_min(pv, pe):
    """The closest (vertex of pv, point on an edge of pe) pair: (d², vertex, edge, point);
    the first in (vertex, edge) order on a tie."""
    a = pe[None, :, :]
    d = (np.roll(pe, -1, axis=0) - pe)[None, :, :]
    rel = pv[:, None, :] - a
    s = (rel[..., 0] * d[..., 0] + rel[..., 1] * d[..., 1]) / (d[..., 0] * d[..., 0]
                                                                 + d[..., 1] * d[..., 1])
    s = np.minimum(np.maximum(s, 0.0), 1.0)
    q = a + s[..., None] * d                     # (vertex, edge, xy)
    dq = pv[:, None, :] - q
    d2 = dq[..., 0] * dq[..., 0] + dq[..., 1] * dq[..., 1]
    v, e = np.unravel_index(int(np.argmin(d2)), d2.shape)
    return float(d2[v, e]), int(v), int(e), q[v, e]


def corner_contact(iref, iinc, ref, inc, margin, mu):
    """One contact at the closest points of two disjoint convex polygons, if within margin."""
    d2i, vi, ei, on_ref = vertex_edge_min(inc, ref)
    d2r, vr, er, on_inc = vertex_edge_min(ref, inc)
    if d2i <= d2r:
        d2, pa, pb, fid = d2i, on_ref, inc[vi], CORNER_FID + ei * 8 + vi
    else:
        d2, pa, pb, fid = d2r, ref[vr], on_inc, CORNER_FID + vr * 8 + er
    d = float(np.sqrt(d2))
    if not d < margin:
        return []
    n = (pb - pa) / d
    mid = 0.5 * (pa + pb)
    return [(iref, iinc, fid, float(n[0]), float(n[1]), d, float(mid[0]), float(mid[1]), mu)]


def collide_wall(iw, ig, wall_point, wall_normal, poly, margin, mu):
    """Contact points of grain ig (world vertices poly) with the half-plane wall iw: its two
    vertices closest to the face (closest first; the lower index on a tie), when closer than
    the margin. FID = vertex index; normal = the wall's inward normal, taken as a world
    direction (walls do not turn with q[w, θ]; the kernel does the same)."""
    n = wall_normal
    gap = n[0] * (poly[:, 0] - wall_point[0]) + n[1] * (poly[:, 1] - wall_point[1])
    out = []
    for k in np.argsort(gap, kind="stable")[:2]:
        if gap[k] < margin:
            point = poly[k] - 0.5 * gap[k] * n
            out.append((iw, ig, int(k), float(n[0]), float(n[1]), float(gap[k]),
                        float(point[0]), float(point[1]), mu))
    return out


# ----------------------------------------------------------------------------- broad phase
def _canonical_key(contact, kind):
    """Sort key of a contact tuple: polygon pairs first by unordered pair, then FID; then wall
    contacts by (wall, grain, gap, FID). See the module docstring."""
    a, b, fid, _, _, gap = contact[:6]
    if kind[a] == WALL:
        return (1, a, b, gap, fid)
    return (0, min(a, b), max(a, b), 0.0, fid)


def detect_contacts(qm, kind, voff, vworld, radius, wnorm, mat, mutab, margin, cint, cflt):
    """All contact points at configuration qm, written to cint/cflt in canonical order (see the
    module docstring); returns their number, which may exceed the capacity (then only the first
    rows are written).

    Broad phase: every pair of grains whose bounding circles come closer than the margin,
    |x_i − x_j| < r_i + r_j + margin (numpy distance matrix, O(N²)), and every grain whose centre
    is closer than r_i + margin to a wall face. Friction: mutab[mat[lower index], mat[higher]].
    """
    grains = np.flatnonzero(kind == GRAIN)
    walls = np.flatnonzero(kind == WALL)
    poly = {i: vworld[voff[i]: voff[i + 1]] for i in grains}
    contacts = []

    x = qm[grains, :2]
    d = x[None, :, :] - x[:, None, :]
    dist2 = d[:, :, 0] * d[:, :, 0] + d[:, :, 1] * d[:, :, 1]
    reach = radius[grains][:, None] + radius[grains][None, :] + margin
    near = np.triu(dist2 < reach * reach, k=1)
    for k, l in zip(*np.nonzero(near)):
        i, j = int(grains[k]), int(grains[l])
        contacts += collide_polygons(i, j, poly[i], poly[j], margin, mutab[mat[i], mat[j]])

    for w in walls:
        n = wnorm[w]
        dist = n[0] * (x[:, 0] - qm[w, 0]) + n[1] * (x[:, 1] - qm[w, 1])
        for i in grains[dist < radius[grains] + margin]:
            contacts += collide_wall(int(w), int(i), qm[w, :2], n, poly[i], margin,
                                     mutab[mat[w], mat[i]])

    contacts.sort(key=lambda c: _canonical_key(c, kind))
    cap = cint.shape[0]
    for row, (a, b, fid, nx, ny, gap, px, py, mu) in enumerate(contacts[:cap]):
        cint[row, [A, B, FID, STATUS]] = (a, b, fid, OPEN)
        cflt[row, [NX, NY, GAP, PX, PY, MU]] = (nx, ny, gap, px, py, mu)
    return len(contacts)
