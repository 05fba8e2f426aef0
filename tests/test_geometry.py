"""Polygon geometry against closed forms and an independent triangulation."""
import numpy as np
import pytest

from incore.mechanics.geometry import (PAPER_FRACTIONS, clipped_area, irregular_polygon, make_grains,
                             mass_properties, polygon_area_centroid, polygon_polar_moment,
                             regular_polygon, size_mix_counts)


@pytest.mark.parametrize("n", [3, 4, 5, 6, 7, 8])
@pytest.mark.parametrize("d", [0.025, 0.05])
def test_regular_polygon_area_and_inertia_closed_form(n, d):
    R = d / 2
    area = 0.5 * n * R**2 * np.sin(2 * np.pi / n)
    j = area * R**2 * (2 + np.cos(2 * np.pi / n)) / 6      # polar moment about the centre
    v = regular_polygon(n, d, phase=0.3)
    a, c = polygon_area_centroid(v)
    assert a == pytest.approx(area, rel=1e-12)
    assert np.allclose(c, 0, atol=1e-15)
    assert polygon_polar_moment(v) == pytest.approx(j, rel=1e-12)
    m, inertia = mass_properties(v, density=2000.0)
    assert m == pytest.approx(2000 * area, rel=1e-12) and inertia == pytest.approx(2000 * j, rel=1e-12)


def triangulated(verts):
    """Area, centroid, polar moment by fan triangles, each with J = A (a²+b²+c²)/36 about its
    own centroid, combined by the parallel-axis theorem (independent of the shoelace sums)."""
    p0 = verts[0]
    area, first, tri = 0.0, np.zeros(2), []
    for p1, p2 in zip(verts[1:-1], verts[2:]):
        ta = 0.5 * abs((p1 - p0)[0] * (p2 - p0)[1] - (p1 - p0)[1] * (p2 - p0)[0])
        tc = (p0 + p1 + p2) / 3
        sides = sum(np.sum((u - w) ** 2) for u, w in ((p0, p1), (p1, p2), (p2, p0)))
        tri.append((ta, tc, ta * sides / 36))
        area += ta
        first += ta * tc
    c = first / area
    j = sum(tj + ta * np.sum((tc - c) ** 2) for ta, tc, tj in tri)
    return area, c, j


def test_irregular_polygons_match_triangulation():
    rng = np.random.default_rng(7)
    for _ in range(50):
        n = int(rng.integers(5, 8))
        v = irregular_polygon(rng, n, 0.05)
        a, c = polygon_area_centroid(v)
        a2, c2, j2 = triangulated(v)
        assert a == pytest.approx(a2, rel=1e-12)
        assert np.allclose(c, c2, atol=1e-15)
        assert polygon_polar_moment(v) == pytest.approx(j2, rel=1e-10)


def test_irregular_polygon_lies_on_its_circle_ccw_convex_spaced():
    rng = np.random.default_rng(3)
    for n in (5, 6, 7):
        for _ in range(20):
            v = irregular_polygon(rng, n, 0.0375, min_spacing=0.5)
            assert np.allclose(np.hypot(v[:, 0], v[:, 1]), 0.0375 / 2)
            ang = np.sort(np.mod(np.arctan2(v[:, 1], v[:, 0]), 2 * np.pi))
            gaps = np.diff(np.concatenate([ang, [ang[0] + 2 * np.pi]]))
            assert gaps.min() >= 0.5 * 2 * np.pi / n - 1e-12 and gaps.max() < np.pi
            e = np.roll(v, -1, axis=0) - v
            cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
            assert (cross > 0).all()          # CCW and strictly convex
            # not regular: gaps vary
            assert gaps.std() > 1e-3


@pytest.mark.parametrize("n", [1, 7, 10, 95, 96, 1000])
def test_size_mix(n):
    counts = size_mix_counts(n)
    assert counts.sum() == n
    assert np.all(np.abs(counts - n * np.array(PAPER_FRACTIONS)) < 1)
    assert size_mix_counts(95).tolist() == [48, 32, 15]


def test_make_grains_seeded_and_centred():
    p1, d1, o1 = make_grains(95, np.random.default_rng(5))
    p2, d2, o2 = make_grains(95, np.random.default_rng(5))
    assert all(np.array_equal(a, b) for a, b in zip(p1, p2)) and np.array_equal(d1, d2)
    assert sorted(set(len(p) for p in p1)) == [5, 6, 7]
    for p, o in zip(p1, o1):
        assert np.allclose(polygon_area_centroid(p)[1], 0, atol=1e-15)
    p3, _, _ = make_grains(95, np.random.default_rng(6))
    assert not np.array_equal(p1[0], p3[0])


def test_clipped_area_exact():
    sq = regular_polygon(4, np.sqrt(2), phase=np.pi / 4) + 0.5   # unit square [0,1]²
    px, py = np.ascontiguousarray(sq[:, 0]), np.ascontiguousarray(sq[:, 1])
    assert clipped_area(px, py, -1, 2, -1, 2) == pytest.approx(1.0)
    assert clipped_area(px, py, 0.25, 2, -1, 0.5) == pytest.approx(0.75 * 0.5)
    assert clipped_area(px, py, 3, 4, 3, 4) == 0.0
    hexa = regular_polygon(6, 1.0)
    hx, hy = np.ascontiguousarray(hexa[:, 0]), np.ascontiguousarray(hexa[:, 1])
    total = polygon_area_centroid(hexa)[0]
    assert clipped_area(hx, hy, 0, 1, -1, 1) == pytest.approx(total / 2)
    assert clipped_area(hx, hy, 0, 1, 0, 1) == pytest.approx(total / 4)
