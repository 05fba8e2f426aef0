"""Polygon geometry: irregular grains, exact mass properties, the paper's size mix, clipping.

Every grain is a convex polygon stored by its vertices in the *body frame*: counter-clockwise,
centred on the polygon's centroid, so that the body's position is its centre of mass.

Mass properties per unit thickness (the layer is 2D; forces are in N per unit thickness as in
the paper):

    A   = 1/2 Σ (x_i y_{i+1} − x_{i+1} y_i)                                   [m²]
    c   = 1/(6A) Σ (x_i + x_{i+1})(x_i y_{i+1} − x_{i+1} y_i), same for y       [m]
    J_o = 1/12 Σ (x_i y_{i+1} − x_{i+1} y_i)(x_i² + x_i x_{i+1} + x_{i+1}²
                                            + y_i² + y_i y_{i+1} + y_{i+1}²)   [m⁴]
    J_c = J_o − A |c|²      (polar second moment about the centroid)
    m = ρ A,  I = ρ J_c     (ρ the grain density, kg/m³; per metre of thickness)
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# The paper's grains: diameters (circumscribed circle) and their fractions by number.
PAPER_DIAMETERS = (0.025, 0.0375, 0.05)      # m: d_min, d_mid, d_max
PAPER_FRACTIONS = (0.50, 0.34, 0.16)         # by number
PAPER_VERTEX_COUNTS = (5, 6, 7)              # pentagons, hexagons, heptagons
DEFAULT_DENSITY = 2700.0                     # kg/m³ (granite / ballast); not given in the paper
DEFAULT_MIN_SPACING = 0.5                    # min angular gap between vertices, × 2π/n


def polygon_area_centroid(verts: np.ndarray) -> tuple[float, np.ndarray]:
    """Signed area (positive for CCW) and centroid of a simple polygon, verts shape (n, 2)."""
    x, y = verts[:, 0], verts[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    cx = ((x + xn) * cross).sum() / (6.0 * area)
    cy = ((y + yn) * cross).sum() / (6.0 * area)
    return float(area), np.array([cx, cy])


def polygon_polar_moment(verts: np.ndarray) -> float:
    """Polar second moment of area J_c about the centroid (m⁴), verts CCW shape (n, 2)."""
    area, c = polygon_area_centroid(verts)
    x, y = verts[:, 0], verts[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    j_o = (cross * (x * x + x * xn + xn * xn + y * y + y * yn + yn * yn)).sum() / 12.0
    return float(j_o - area * (c[0] * c[0] + c[1] * c[1]))   # no BLAS: same bits on every CPU


def on_circle(angles, d: float) -> np.ndarray:
    """Points at these angles on a circle of diameter d centred on the origin, shape (n, 2).

    libm's cos and sin per angle, not numpy's: numpy's SIMD variants (AVX-512 and others) may
    differ in the last bit between CPUs, and a prepared packing must be the same everywhere."""
    return np.array([[0.5 * d * math.cos(a), 0.5 * d * math.sin(a)] for a in np.asarray(angles, float)])


def regular_polygon(n: int, d: float, phase: float = 0.0) -> np.ndarray:
    """n vertices evenly spaced on a circle of diameter d, CCW, centred on the origin."""
    return on_circle(phase + 2.0 * np.pi * np.arange(n) / n, d)


def irregular_polygon(rng: np.random.Generator, n: int, d: float,
                      min_spacing: float = DEFAULT_MIN_SPACING) -> np.ndarray:
    """n vertices on a circle of diameter d at random angles, CCW.

    Angular gaps are min_spacing·2π/n plus a uniform (Dirichlet) share of the rest, redrawn until
    every gap is below π so that the circle of diameter d is the polygon's circumscribed circle.
    """
    if not 0.0 < min_spacing < 1.0:
        raise ValueError("min_spacing must lie in (0, 1)")
    g_min = min_spacing * 2.0 * np.pi / n
    while True:
        gaps = g_min + (2.0 * np.pi - n * g_min) * rng.dirichlet(np.ones(n))
        if gaps.max() < np.pi:
            break
    a = rng.uniform(0.0, 2.0 * np.pi) + np.concatenate([[0.0], np.cumsum(gaps[:-1])])
    return on_circle(a, d)


def centred(verts: np.ndarray) -> np.ndarray:
    """The same polygon translated so that its centroid is the origin."""
    _, c = polygon_area_centroid(verts)
    return verts - c


def size_mix_counts(n: int, fractions=PAPER_FRACTIONS) -> np.ndarray:
    """Counts per size class for n grains, by largest remainder (sums to n exactly)."""
    raw = n * np.asarray(fractions, dtype=float)
    counts = np.floor(raw).astype(int)
    rest = n - counts.sum()
    order = np.argsort(-(raw - counts), kind="stable")
    counts[order[:rest]] += 1
    return counts


def make_grains(n: int, rng: np.random.Generator, diameters=PAPER_DIAMETERS,
                fractions=PAPER_FRACTIONS, vertex_counts=PAPER_VERTEX_COUNTS,
                min_spacing: float = DEFAULT_MIN_SPACING):
    """n irregular grains of the paper's mix, in random order.

    Returns (polys, d, offset): polys a list of body-frame vertex arrays (CCW, centroid at the
    origin), d the circumscribed diameter of each grain (m), offset (n, 2) the centroid's position
    relative to the centre of the circumscribed circle, in the body frame (m).
    """
    counts = size_mix_counts(n, fractions)
    d = np.repeat(np.asarray(diameters, dtype=float), counts)
    rng.shuffle(d)
    nv = rng.choice(np.asarray(vertex_counts), size=n)
    raw = [irregular_polygon(rng, int(k), float(di), min_spacing) for k, di in zip(nv, d)]
    offset = np.array([polygon_area_centroid(p)[1] for p in raw])
    polys = [p - c for p, c in zip(raw, offset)]
    return polys, d, offset


def mass_properties(verts: np.ndarray, density: float = DEFAULT_DENSITY) -> tuple[float, float]:
    """Mass (kg per metre of thickness) and moment of inertia about the centroid (kg·m)."""
    area, _ = polygon_area_centroid(verts)
    return density * area, density * polygon_polar_moment(verts)


@njit(cache=True)
def clipped_area(px, py, xmin, xmax, ymin, ymax):
    """Area of the convex polygon (px, py) inside the rectangle [xmin,xmax]×[ymin,ymax].

    Sutherland–Hodgman against the four sides, then the shoelace formula: exact for polygons.
    """
    n = px.shape[0]
    cap = n + 8
    ax = np.empty(cap)
    ay = np.empty(cap)
    bx = np.empty(cap)
    by = np.empty(cap)
    for i in range(n):
        ax[i] = px[i]
        ay[i] = py[i]
    m = n
    for side in range(4):
        k = 0
        for i in range(m):
            j = (i + 1) % m
            # signed distance inside the half-plane of this side (>= 0 inside)
            if side == 0:
                si = ax[i] - xmin
                sj = ax[j] - xmin
            elif side == 1:
                si = xmax - ax[i]
                sj = xmax - ax[j]
            elif side == 2:
                si = ay[i] - ymin
                sj = ay[j] - ymin
            else:
                si = ymax - ay[i]
                sj = ymax - ay[j]
            if si >= 0.0:
                bx[k] = ax[i]
                by[k] = ay[i]
                k += 1
            if (si >= 0.0) != (sj >= 0.0):
                s = si / (si - sj)
                bx[k] = ax[i] + s * (ax[j] - ax[i])
                by[k] = ay[i] + s * (ay[j] - ay[i])
                k += 1
        m = k
        for i in range(m):
            ax[i] = bx[i]
            ay[i] = by[i]
        if m == 0:
            return 0.0
    area = 0.0
    for i in range(m):
        j = (i + 1) % m
        area += ax[i] * ay[j] - ax[j] * ay[i]
    return 0.5 * area


@njit(cache=True)
def solid_fraction(q, voff, vbody, n_grains, xmin, xmax, ymin, ymax):
    """Area fraction of the rectangle [xmin,xmax]×[ymin,ymax] covered by grains 0..n_grains−1
    (exact: each grain clipped to the rectangle). A grain wholly inside keeps its vertices
    through the clipping, so its area is the same shoelace sum without it (the same bits)."""
    nmax = 0
    for i in range(n_grains):
        nmax = max(nmax, voff[i + 1] - voff[i])
    px = np.empty(nmax)
    py = np.empty(nmax)
    total = 0.0
    for i in range(n_grains):
        c = np.cos(q[i, 2])
        s = np.sin(q[i, 2])
        n = voff[i + 1] - voff[i]
        inside = True
        for k in range(n):
            bx = vbody[voff[i] + k, 0]
            by = vbody[voff[i] + k, 1]
            px[k] = q[i, 0] + c * bx - s * by
            py[k] = q[i, 1] + s * bx + c * by
            if not (px[k] - xmin >= 0.0 and xmax - px[k] >= 0.0 and py[k] - ymin >= 0.0
                    and ymax - py[k] >= 0.0):        # clipped_area's test of each side
                inside = False
        if inside:
            area = 0.0
            for k in range(n):
                j = (k + 1) % n
                area += px[k] * py[j] - px[j] * py[k]
            total += 0.5 * area
        else:
            total += clipped_area(px[:n], py[:n], xmin, xmax, ymin, ymax)
    return total / ((xmax - xmin) * (ymax - ymin))
