"""The true closest points of two convex polygons, for the narrow phase's corner case.

detect.collide_polygons calls closest_points when two polygons are apart and the incident face
lies wholly beyond the reference face's extent (corner facing corner): there, clipping would
extrapolate the incident edge and report the face's separation. reference_detect.py computes
the same in numpy with the same arithmetic (the same bits, the same feature ids).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def vertex_edge_min(vw, ov, nv, oe, ne):
    """The closest (vertex of polygon v, point of an edge of polygon e) pair: (d², vertex, edge,
    point x, point y); vertices in order, then edges, the first on a tie."""
    best = np.inf
    bv = 0
    be = 0
    cx = 0.0
    cy = 0.0
    for i in range(nv):
        px = vw[ov + i, 0]
        py = vw[ov + i, 1]
        for e in range(ne):
            k = e + 1 if e + 1 < ne else 0
            ax = vw[oe + e, 0]
            ay = vw[oe + e, 1]
            dx = vw[oe + k, 0] - ax
            dy = vw[oe + k, 1] - ay
            s = ((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy)
            s = min(max(s, 0.0), 1.0)
            qx = ax + s * dx
            qy = ay + s * dy
            d2 = (px - qx) * (px - qx) + (py - qy) * (py - qy)
            if d2 < best:
                best = d2
                bv = i
                be = e
                cx = qx
                cy = qy
    return best, bv, be, cx, cy


@njit(cache=True, inline="always")
def closest_points(vw, oa, na, ob, nb):
    """The closest points of two disjoint convex polygons a, b (every vertex of each against
    every edge of the other): (distance, point on a x, y, point on b x, y, feature of a,
    feature of b); a feature is the vertex, or the edge's first vertex, the point comes from.
    b's vertices against a's edges win a tie."""
    d2b, vb, ea, cx, cy = vertex_edge_min(vw, ob, nb, oa, na)     # b's vertices, a's edges
    d2a, va, eb, dx, dy = vertex_edge_min(vw, oa, na, ob, nb)     # a's vertices, b's edges
    if d2b <= d2a:
        return math.sqrt(d2b), cx, cy, vw[ob + vb, 0], vw[ob + vb, 1], ea, vb
    return math.sqrt(d2a), vw[oa + va, 0], vw[oa + va, 1], dx, dy, va, eb
