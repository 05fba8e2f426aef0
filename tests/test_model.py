"""The paper's model of the wall and its three forces on synthetic signals with known answers
(studies/analysis/model.py, cycle.period_table's f1, f2, f3): no solver involved."""
import functools
import math

import numpy as np
import pandas as pd
import pytest

from studies.analysis import cycle, model

NU, FMAX, M = 5.0, 2.0e4, 15.0
DT = 2.5e-4


# ----------------------------------------------------------------------------- the branches
def test_active_branch_meets_f1_and_f3():
    for k in (-3000.0, 1e-9, 500.0, 5e4):
        assert model.fg_active(0.002, 0.002, 300.0, 900.0, k, 1e-3) == pytest.approx(300.0)
        assert model.fg_active(0.003, 0.002, 300.0, 900.0, k, 1e-3) == pytest.approx(900.0)
    a, b = model.active_coefficients(300.0, 900.0, 2000.0, 1e-3)
    assert a + b == pytest.approx(300.0)
    assert a + b * math.exp(2.0) == pytest.approx(900.0)
    # eq. (model) with eq. (para)'s α, β at an inner point
    x = 0.0023
    assert model.fg_active(x, 0.002, 300.0, 900.0, 2000.0, 1e-3) == pytest.approx(
        a + b * math.exp(2000.0 * (x - 0.002)))


@pytest.mark.parametrize("kp", [10.0, 3.0e3, 1.0e5])
def test_the_papers_passive_line_does_not_depend_on_k_prime(kp):
    """α' + β'{1 + k'(x − x_j)} with eq. (para)'s α', β' is the line through (x_j, f2) and
    (x_j + Δ, f3) for every k': model.paper_stiffness's."""
    f2, f3, dx, xj = 9000.0, 1200.0, 6e-4, -0.043
    a = (f2 * (1 + kp * dx) - f3) / (kp * dx)
    b = (f3 - f2) / (kp * dx)
    x = np.linspace(xj, xj + dx, 7)
    paper = a + b * (1 + kp * (x - xj))
    line = model.fg_passive(x, xj + dx, f3, model.paper_stiffness(f2, f3, dx))
    assert np.allclose(paper, line, rtol=1e-12, atol=1e-9)


# ----------------------------------------------------------------------------- integration
def test_rk4_gives_the_harmonic_oscillator():
    w = 800.0          # rad/s, a 15-kg wall on 9.6e6 N/m: the passive branch's stiffness
    t = np.arange(0.0, 0.03 + DT / 2, DT)
    x, v = model.integrate(t, 1e-3, 0.0, lambda tt, x: -w * w * x)
    assert np.allclose(x, 1e-3 * np.cos(w * t), atol=1e-3 * 1e-5)
    assert np.allclose(v, -1e-3 * w * np.sin(w * t), atol=1e-3 * w * 1e-5)
    # candidates integrated together give each one's own solution
    x2, _ = model.integrate(t, 1e-3, 0.0, lambda tt, x: -np.array([w, 2 * w]) ** 2 * x)
    assert x2.shape == (len(t), 2)
    assert np.allclose(x2[:, 1], 1e-3 * np.cos(2 * w * t), atol=1e-3 * 1e-4)


def test_passive_closed_form_is_the_ode():
    tb, xb, vb, f3, K = 0.266, -0.0426, -2e-3, 1100.0, 9.0e6
    t = np.arange(tb, tb + 0.025, DT)
    force = model.drive(NU, FMAX)
    x, _ = model.integrate(t, xb, vb, lambda tt, x: (model.fg_passive(x, xb, f3, K) - force(tt)) / M)
    an = model.passive_analytic(t, tb, xb, vb, M, NU, FMAX, 0.0, f3, K)
    assert np.max(np.abs(an - x)) < 1e-9


def test_active_leading_order_is_the_ode_of_a_straight_branch():
    """k Δ → 0: the branch is the straight line f1 → f3 and its first-order expansion exact."""
    xj, dx, f1, f3 = -0.0435, 6e-4, 70.0, 1100.0
    t1, x1, v1 = 0.45, xj + 0.1 * dx, 0.02
    t = np.arange(t1, t1 + 0.010, DT)
    force = model.drive(NU, FMAX)
    k = 1e-6 / dx
    x, _ = model.run_active(t, x1, v1, M, force, xj, f1, f3, k, dx)
    n = int(np.argmax(x >= xj + dx)) or len(t)   # inside the branch's range (held beyond)
    assert n >= 15
    lo = model.active_leading_order(t, t1, x1, v1, M, NU, FMAX, 0.0, xj, f1, f3, k, dx)
    assert np.max(np.abs(lo - x)[:n]) < 1e-6 * dx
    # and the exponential's curvature is what the expansion misses: kΔ = 5 parts from it
    k5 = 5.0 / dx
    x5, _ = model.run_active(t, x1, v1, M, force, xj, f1, f3, k5, dx)
    lo5 = model.active_leading_order(t, t1, x1, v1, M, NU, FMAX, 0.0, xj, f1, f3, k5, dx)
    n5 = int(np.argmax(x5 >= xj + dx)) or len(t)
    assert np.max(np.abs(lo5 - x5)[:n5]) > 0.05 * dx


def test_the_passive_model_jams_where_f_g_reaches_f2():
    """Started at rest where f = f3 (no ringing), the wall follows f quasi-statically."""
    xb, f3, f2, K = 0.0, 1000.0, 6000.0, 1e7
    force = model.drive(NU, FMAX)
    t = np.arange(0.25, 0.35, DT)
    t = t[np.argmax(force(t) >= f3):]
    x, v, jam = model.run_passive(t, xb, 0.0, M, force, xb, f3, K, f2)
    x2 = xb - (f2 - f3) / K
    i = int(np.argmax(jam))
    assert jam[i:].all() and not jam[:i].any() and i > 0
    assert x[i - 1] > x2 >= x[i] - 1e-12          # the first sample past f_g = f2
    assert np.all(x[i:] == x[i]) and np.all(v[i:] == 0.0)


# ----------------------------------------------------------------------------- fits
def self_consistent_branch(t, x1, v1, force, xj, f1, f3, k_u):
    """Δ such that the active model of kΔ = k_u started at (x1, v1) turns (v = 0) at x_j + Δ
    (bisection: the branch is unstable, so a fixed-point iteration does not converge).
    Returns (Δ, index of the last sample with v > 0, x, v)."""
    def turn(dx):
        xa, va = model.run_active(t, x1, v1, M, force, xj, f1, f3, k_u / dx, dx)
        i = int(np.argmax(va < 0)) - 1
        return xa[i] - xj - dx, i, xa, va
    lo, hi = 2e-4, 6.26e-4
    assert turn(lo)[0] > 0 > turn(hi)[0]
    for _ in range(36):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if turn(mid)[0] > 0 else (lo, mid)
    dx = 0.5 * (lo + hi)
    return (dx,) + turn(dx)[1:]


@functools.lru_cache(maxsize=None)
def synthetic_period(k_u=4.5, K=8.0e6, junk=True):
    """One period made by the model itself: jammed at x_j until t_a, an unjamming transient
    (any motion: here a junk excursion of 5 Δ) to t_1, the active branch of kΔ = k_u from
    (x_1, v_1) to its turning point t_b (Δ chosen so that it turns at x_j + Δ), the passive
    branch of stiffness K from t_b to its jam at f2 (t_c). Returns (ts, p, Δ)."""
    force = model.drive(NU, FMAX)
    xj, f1, f3, f2 = -0.0435, 66.0, 1110.0, 6190.0
    t = np.round(np.arange(0.40, 0.52, DT), 10)
    ta, t1 = 0.443, 0.4500
    x = np.full(len(t), xj)
    v = np.zeros(len(t))
    i1 = int(np.searchsorted(t, t1))
    x1, v1 = xj + 5e-5, 0.0245
    dx, n, xa, va = self_consistent_branch(t[i1: i1 + 120], x1, v1, force, xj, f1, f3, k_u)
    ib = i1 + n
    x[i1: ib + 1], v[i1: ib + 1] = xa[: n + 1], va[: n + 1]
    xb = xj + dx
    xp, vp, jam = model.run_passive(t[ib:], x[ib], v[ib], M, force, xb, f3, K, f2)
    x[ib:], v[ib:] = xp, vp
    ic = ib + int(np.argmax(jam))
    ia = int(np.searchsorted(t, ta))
    if junk:
        x[ia + 1: i1] = xj + 5 * dx * np.sin(np.linspace(0, np.pi, i1 - ia - 1))
    fg = force(t) + M * np.gradient(v, t)
    ts = pd.DataFrame({"t": t, "x": x, "v": v, "f_g": fg, "f": force(t)})
    p = pd.Series({"period": 2, "transient": False, "t_a": ta, "t_1": t1, "x_1": x1, "t_b": t[ib],
                   "t_c": t[ic], "x_j": xj, "x_b": xb, "dx_max": dx, "f1": f1, "f2": f2,
                   "f3": f3})
    return ts, p, dx


def test_fit_period_gives_back_k_and_k_prime_past_the_transient():
    ts, p, dx = synthetic_period()
    f = model.fit_period(ts, p, M, NU, FMAX)
    assert f["k_u"] == pytest.approx(4.5, abs=1e-3) and f["k"] == pytest.approx(4.5 / dx, rel=1e-3)
    assert f["k_prime"] * p["f3"] == pytest.approx(8.0e6, rel=1e-3)
    assert f["rms_x_active"] < 1e-4 and f["rms_x_passive"] < 1e-4 and f["rms_x"] < 1e-4
    assert f["rms_v"] < 1e-3 and f["rms_fg"] < 0.05    # the data's f_g: f + m dv/dt, differenced
    assert not f["k_at_bound"] and not f["kp_at_bound"]
    # the paper's passive line (through f2 at x_j) is another stiffness: it misses the data
    assert f["K_paper"] == pytest.approx((p["f2"] - p["f3"]) / dx)
    assert f["rms_x_passive_paper"] > 100 * f["rms_x_passive"]
    assert f["rms_x_passive_analytic"] < 1e-6


def test_the_unjamming_transient_stays_out_of_the_fit():
    clean = model.fit_period(*synthetic_period(junk=False)[:2], M, NU, FMAX)
    junk = model.fit_period(*synthetic_period(junk=True)[:2], M, NU, FMAX)
    for c in ("k", "k_prime", "rms_x", "rms_v"):
        assert junk[c] == pytest.approx(clean[c], rel=1e-9, abs=1e-12), c


def test_fit_k_recovers_the_branch_it_was_made_with():
    force = model.drive(NU, FMAX)
    xj, dx, f1, f3 = -0.0435, 6e-4, 66.0, 1100.0
    t = np.arange(0.45, 0.466, DT)
    for u in (-2.0, 0.5, 4.5, 8.0):
        x, v = model.run_active(t, xj + 0.1 * dx, 0.02, M, force, xj, f1, f3, u / dx, dx)
        k, rms, edge = model.fit_k(t, x, 0.02, M, force, xj, f1, f3, dx)
        assert k * dx == pytest.approx(u, abs=2e-3) and rms < 1e-3 * dx and not edge


def test_a_branch_the_data_cannot_bound_says_so():
    """A wall that does not move: no stiffness explains it better than the stiffest."""
    t = np.arange(0.466, 0.49, DT)
    x = np.zeros(len(t))
    kp, rms, edge = model.fit_kp(t, x, 0.0, M, model.drive(NU, FMAX), 0.0, 1000.0, 6000.0)
    assert edge


def test_short_branches_are_not_fitted():
    ts, p, _ = synthetic_period()
    p = p.copy()
    p["t_b"] = p["t_1"] + 2 * DT
    f = model.fit_period(ts, p, M, NU, FMAX)
    assert math.isnan(f["k"]) and math.isnan(f["rms_x"])


# ----------------------------------------------------------------------------- f1, f2, f3
def wall_signal(n_periods=4):
    """x(t) of a jam/unjam wall (half-cosine extension and contraction) and an f_g that falls
    after unjamming to a known minimum F1 at t_1 = t_a + 0.4 (t_b − t_a), then rises, each
    period: f_g = F1 + 4e6 (t − t_1)² inside (a, c), f_g = f(t) outside."""
    T = 1 / NU
    t = np.arange(0.0, n_periods * T + 1e-12, DT)
    x = np.zeros_like(t)
    v = np.zeros_like(t)
    f = cycle.drive_force(t, NU, FMAX)
    fg = f.copy()
    truth = []
    for k in range(n_periods):
        ta, rise, fall = (k + 0.2) * T, 0.03, 0.025
        tb, tc, t1 = ta + rise, ta + rise + fall, ta + 0.4 * rise
        F1 = 50.0 + 10.0 * k
        w = (t > ta) & (t < tc + 0.01)
        s_up = np.clip((t - ta) / rise, 0, 1)
        s_dn = np.clip((t - tb) / fall, 0, 1)
        x[w] = (1e-3 * 0.5 * (1 - np.cos(np.pi * s_up)) - 1e-3 * 0.5 * (1 - np.cos(np.pi * s_dn)))[w]
        v[w] = (1e-3 * 0.5 * np.pi / rise * np.sin(np.pi * s_up)
                - 1e-3 * 0.5 * np.pi / fall * np.sin(np.pi * s_dn))[w]
        inside = (t > ta) & (t < tc)
        fg[inside] = F1 + 4e6 * (t[inside] - t1) ** 2
        truth.append({"period": k, "t_1": t1, "f1": F1, "t_b": tb})
    ts = pd.DataFrame({"t": t, "x": x, "v": v, "f_g": fg, "f": f, "phi": 0.75 + 0 * t})
    return ts, pd.DataFrame(truth)


def test_f1_f2_f3_are_read_where_the_paper_defines_them():
    """f1: f_g's minimum after unjamming (the unjamming transient's end), f3: f_g at the largest
    extension (b), f2: f_g at re-jamming (c), each through the ±T/100 running mean."""
    ts, truth = wall_signal()
    per = cycle.period_table(ts, NU, t_skip=0.0)
    h = 1 / NU / 100
    smooth_q = 4e6 * h * h / 3        # the running mean of c (t − t_1)² at its minimum
    for _, tr in truth.iterrows():
        p = per[per["period"] == tr.period].iloc[0]
        assert p["t_1"] == pytest.approx(tr.t_1, abs=DT)
        assert p["f1"] == pytest.approx(tr.f1 + smooth_q, rel=0.02)
        assert p["t_1"] > p["t_a"] and p["f1"] < p["f_a"]
        for name, tc in (("f3", p["t_b"]), ("f2", p["t_c"])):
            # f_g at the detected instant, through the same running mean, from the formula
            tt = np.arange(tc - h, tc + h + DT / 2, DT)
            expect = np.mean(np.where((tt > p["t_a"]) & (tt < tr.t_b + 0.025),
                                      tr.f1 + 4e6 * (tt - tr.t_1) ** 2,
                                      cycle.drive_force(tt, NU, FMAX)))
            assert p[name] == pytest.approx(expect, rel=0.02), name
        assert p["t_b"] == pytest.approx(tr.t_b, abs=2 * DT)


def test_median_interval_resamples_the_packings():
    vals = np.r_[np.full(5, 0.1), np.full(5, 0.2), np.full(5, 0.3)]
    groups = np.repeat(["a", "b", "c"], 5)
    mi = cycle.median_interval(vals, groups)
    assert mi["value"] == pytest.approx(0.2) and mi["groups"] == 3 and mi["n"] == 15
    assert mi["lo"] == pytest.approx(0.1) and mi["hi"] == pytest.approx(0.3)
    one = cycle.median_interval([0.1, 0.3, np.nan], ["a", "a", "a"])
    assert one["value"] == pytest.approx(0.2) and math.isnan(one["lo"]) and one["n"] == 2


def test_the_compiled_branches_are_the_numpy_integration():
    """run_active / run_passive take a compiled RK4 (model._rk4_branches) for a Drive and a
    scalar start; it must be `integrate` on the numpy laws to round-off (here: to the bit; numpy's
    sin and expm1 may differ from libm's by an ulp elsewhere), for one k and for a grid of
    candidates (catches a compiled law or RK4 step that drifts from the reference)."""
    t = np.linspace(0.0, 0.05, 120)
    force = model.drive(NU, FMAX)
    for k in (3.0e3, np.linspace(-2e4, 2e4, 41), 0.0):
        x, v = model.run_active(t, 1e-4, 0.01, M, force, 0.0, 100.0, 5000.0, k, 1e-3)
        xr, vr = model.integrate(t, 1e-4, 0.01, lambda tt, y: (
            model.fg_active(y, 0.0, 100.0, 5000.0, k, 1e-3) - force(tt)) / M)
        assert np.shape(x) == np.shape(xr)
        np.testing.assert_allclose(x, xr, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(v, vr, rtol=1e-12, atol=1e-15)
    K = np.exp(np.linspace(np.log(1e4), np.log(1e9), 21))
    x, v, _ = model.run_passive(t, 1e-3, -0.01, M, force, 1e-3, 3000.0, K, 8000.0)
    xr, vr = model.integrate(t, 1e-3, -0.01,
                             lambda tt, y: (model.fg_passive(y, 1e-3, 3000.0, K) - force(tt)) / M)
    xr, vr, _ = model.jam_passive(t, xr, vr, 1e-3, 1e-3 - 5000.0 / K)
    np.testing.assert_allclose(x, xr, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(v, vr, rtol=1e-12, atol=1e-15)
