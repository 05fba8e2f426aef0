"""Convex-polygon geometry in plain numpy (no YADE): the outline of the sphere clumps and the
exact solid fraction in the control volume (Sutherland–Hodgman clipping of each grain polygon
against the control rectangle, as incore/geometry.py computes it).

Imported by the YADE scripts of this folder and, by file path, by the tests (to check that
phi agrees with incore's to 1e-9 on the same sample).
"""
import math

import numpy as np


def clip_halfplane(poly, n, h):
    """Sutherland–Hodgman step: the part of the polygon `poly` (k, 2) where n·p <= h."""
    out = []
    k = len(poly)
    for i in range(k):
        p, q = poly[i], poly[(i + 1) % k]
        dp, dq = n @ p - h, n @ q - h
        if dp <= 0.0:
            out.append(p)
        if (dp < 0.0 < dq) or (dq < 0.0 < dp):
            s = dp / (dp - dq)
            out.append(p + s * (q - p))
    return np.array(out).reshape(-1, 2)


def clip_rect(poly, xmin, xmax, ymin, ymax):
    """The part of a convex polygon inside the rectangle (Sutherland–Hodgman on its 4 sides)."""
    for n, h in (((-1.0, 0.0), -xmin), ((1.0, 0.0), xmax), ((0.0, -1.0), -ymin), ((0.0, 1.0), ymax)):
        if len(poly) == 0:
            break
        poly = clip_halfplane(poly, np.array(n), h)
    return poly


def clip_rect_batch(P, cnt, xmin, xmax, ymin, ymax):
    """clip_rect on many convex polygons at once: P (G, K, 2) padded vertices, cnt (G,) their
    numbers. Returns (P', cnt') of the clipped polygons (Sutherland–Hodgman, vectorised)."""
    for axis, bound, sign in ((0, xmin, -1.0), (0, xmax, 1.0), (1, ymin, -1.0), (1, ymax, 1.0)):
        G, K = cnt.shape[0], P.shape[1]
        if K == 0:
            break
        d = sign * (P[..., axis] - bound)                     # inside where d <= 0
        idx = np.arange(K)[None, :]
        valid = idx < cnt[:, None]
        if not (valid & (d > 0.0)).any():                     # nothing outside this side
            continue
        nxt = np.where(idx + 1 < cnt[:, None], idx + 1, 0)
        rows = np.arange(G)[:, None]
        Q, dq = P[rows, nxt], d[rows, nxt]
        keep = valid & (d <= 0.0)
        cross = valid & (((d < 0.0) & (dq > 0.0)) | ((dq < 0.0) & (d > 0.0)))
        den = np.where(cross, d - dq, 1.0)
        X = P + (d / den)[..., None] * (Q - P)
        cand = np.stack([P, X], axis=2).reshape(G, 2 * K, 2)
        mask = np.stack([keep, cross], axis=2).reshape(G, 2 * K)
        order = np.argsort(~mask, axis=1, kind="stable")
        P = np.take_along_axis(cand, order[..., None], axis=1)
        cnt = mask.sum(axis=1)
        P = P[:, :max(int(cnt.max()) if G else 0, 1)]
    return P, cnt


def area_batch(P, cnt):
    """Shoelace areas of padded polygons (G, K, 2) with cnt (G,) vertices (0 if cnt < 3)."""
    G, K = cnt.shape[0], P.shape[1]
    idx = np.arange(K)[None, :]
    valid = idx < cnt[:, None]
    nxt = np.where(idx + 1 < cnt[:, None], idx + 1, 0)
    Q = P[np.arange(G)[:, None], nxt]
    cr = np.where(valid, P[..., 0] * Q[..., 1] - Q[..., 0] * P[..., 1], 0.0)
    return np.where(cnt >= 3, 0.5 * cr.sum(axis=1), 0.0)


def area(poly):
    """Signed (CCW positive) area of a polygon (k, 2)."""
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float((x * np.roll(y, -1) - np.roll(x, -1) * y).sum())


def centroid(poly):
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    a = 0.5 * cr.sum()
    return np.array([((x + xn) * cr).sum(), ((y + yn) * cr).sum()]) / (6.0 * a)


def shrink(verts, r):
    """The convex polygon moved inward by r: each edge's half-plane offset by r, intersected."""
    poly = np.asarray(verts, float)
    k = len(poly)
    out = poly.copy()
    for i in range(k):
        e = poly[(i + 1) % k] - poly[i]
        n = np.array([e[1], -e[0]]) / math.hypot(*e)      # outward normal of a CCW edge
        out = clip_halfplane(out, n, n @ poly[i] - r)
    return out


def outline_centres(verts, r, spacing):
    """Sphere centres (body frame) on the shrunk outline, at most spacing·r apart."""
    inner = shrink(verts, r)
    if len(inner) < 2 or area(inner) <= 1e-16:
        return inner.reshape(-1, 2)     # a grain thinner than 2r: its shrunk outline is a point
    pts = []
    k = len(inner)
    for i in range(k):
        p, q = inner[i], inner[(i + 1) % k]
        L = math.hypot(*(q - p))
        if L < 1e-12:
            continue
        m = max(1, int(math.ceil(L / (spacing * r) - 1e-9)))
        for j in range(m):
            pts.append(p + (q - p) * (j / m))
    return np.array(pts)


def world(verts, x, y, th):
    c, s = math.cos(th), math.sin(th)
    v = np.asarray(verts, float)
    return np.column_stack([x + c * v[:, 0] - s * v[:, 1], y + s * v[:, 0] + c * v[:, 1]])


def corner_centres(verts, rc):
    """Centres of spheres of radius rc tangent to both edges at each vertex (body frame)."""
    v = np.asarray(verts, float)
    k = len(v)
    out = []
    for i in range(k):
        a, b = v[i - 1] - v[i], v[(i + 1) % k] - v[i]
        a, b = a / math.hypot(*a), b / math.hypot(*b)
        half = 0.5 * math.acos(max(-1.0, min(1.0, float(a @ b))))   # half the interior angle
        bis = (a + b) / math.hypot(*(a + b))
        out.append(v[i] + bis * rc / math.sin(half))
    return np.array(out)


class Polygons:
    """The grains' polygons (padded to K vertices) and the exact area inside a rectangle."""

    def __init__(self, grains):
        self.n = len(grains)
        self.k = max(len(g["vertices"]) for g in grains)
        self.count = np.array([len(g["vertices"]) for g in grains])
        self.body = np.zeros((self.n, self.k, 2))
        for i, g in enumerate(grains):
            v = np.asarray(g["vertices"], float)
            self.body[i, :len(v)] = v
            self.body[i, len(v):] = v[-1]
        self.areas = np.array([area(np.asarray(g["vertices"], float)) for g in grains])

    def world(self, q):
        c, s = np.cos(q[:, 2])[:, None], np.sin(q[:, 2])[:, None]
        bx, by = self.body[..., 0], self.body[..., 1]
        return np.stack([q[:, 0:1] + c * bx - s * by, q[:, 1:2] + s * bx + c * by], axis=-1)

    def area_in(self, q, cv):
        """Σ over grains of the area of polygon ∩ rectangle (Sutherland–Hodgman per grain on the
        grains that cross the rectangle's sides; inside/outside ones by their bounding boxes)."""
        w = self.world(q)
        lo, hi = w.min(axis=1), w.max(axis=1)
        inside = ((lo[:, 0] >= cv["xmin"]) & (hi[:, 0] <= cv["xmax"])
                  & (lo[:, 1] >= cv["ymin"]) & (hi[:, 1] <= cv["ymax"]))
        outside = ((hi[:, 0] <= cv["xmin"]) | (lo[:, 0] >= cv["xmax"])
                   | (hi[:, 1] <= cv["ymin"]) | (lo[:, 1] >= cv["ymax"]))
        total = float(self.areas[inside].sum())
        cut = ~inside & ~outside
        if cut.any():
            P, cnt = clip_rect_batch(w[cut], self.count[cut], cv["xmin"], cv["xmax"],
                                            cv["ymin"], cv["ymax"])
            total += float(area_batch(P, cnt).sum())
        return total


def solid_fraction(sample, q):
    """phi in the sample's control volume for grain states q (N, 3); q None: the sample's."""
    cv = {k: float(v) for k, v in sample["control_volume"].items()}
    if q is None:
        q = np.array([[g["x"], g["y"], g["theta"]] for g in sample["grains"]])
    return Polygons(sample["grains"]).area_in(q, cv) / ((cv["xmax"] - cv["xmin"]) * (cv["ymax"] - cv["ymin"]))
