"""The shared analysis on synthetic signals with known answers (no solver involved)."""
import math

import numpy as np
import pandas as pd
import pytest

from studies.analysis import cycle, scaling

NU = 5.0
T = 1.0 / NU
DT = 2.5e-4


def half_cos(s, width):
    """0 → 1 smoothly over [0, width] (and its derivative)."""
    s = np.clip(s, 0.0, width)
    return 0.5 * (1 - np.cos(np.pi * s / width)), 0.5 * np.pi / width * np.sin(np.pi * s / width)


def waveform(n_periods=5, D=1.0e-3, comp=2.0e-4, ta_frac=0.2, rise=0.04, fall=0.03):
    """A jam/unjam wall motion with known answers: jammed at x_j(k) until t_a = (k + ta_frac)T,
    half-cosine extension by D to t_b = t_a + rise, half-cosine contraction by D + comp to
    t_c = t_b + fall, jammed again. f_g = 1000 + 1e6 t (so its value at any instant is known),
    phi grows by 1e-3 per period in the active phase."""
    t = np.arange(0.0, n_periods * T + 1e-12, DT)
    x = np.zeros_like(t)
    v = np.zeros_like(t)
    phi = 0.75 + np.zeros_like(t)
    truth = []
    for k in range(n_periods):
        ta = (k + ta_frac) * T
        tb, tc = ta + rise, ta + rise + fall
        xj = -k * comp
        up, dup = half_cos(t - ta, rise)
        dn, ddn = half_cos(t - tb, fall)
        b0, b1 = round((k + ta_frac - 0.25) * T, 9), round((k + ta_frac + 0.75) * T, 9)
        inp = (t >= b0 - 1e-12) & (t < b1 - 1e-12)     # consecutive regions tile the grid
        x[inp] = (xj + D * up - (D + comp) * dn)[inp]
        v[inp] = (D * dup - (D + comp) * ddn)[inp]
        phi[inp] += (k * 1e-3 + 1e-3 * up)[inp]
        truth.append({"period": k, "t_a": ta, "t_b": tb, "t_c": tc, "x_j": xj, "dx_max": D,
                      "x_j_next": xj - comp})
    # before the first unjamming the wall sits at 0
    ts = pd.DataFrame({"t": t, "x": x, "v": v, "f_g": 1000 + 1e6 * t, "phi": phi,
                       "p": 3.0e4, "f": cycle.drive_force(t, NU, 2e4)})
    return ts, pd.DataFrame(truth)


def test_windows_are_force_maxima_to_force_maxima():
    w = cycle.windows(1.0, 5.0)
    assert list(w["period"]) == [0, 1, 2, 3, 4]
    assert w["t_start"].iloc[0] == 0.0
    assert np.allclose(w["t_start"].iloc[1:], [0.15, 0.35, 0.55, 0.75])
    assert np.allclose(w["t_end"], [0.15, 0.35, 0.55, 0.75, 0.95])
    f = cycle.drive_force(w["t_end"], 5.0, 2e4)
    assert np.allclose(f, 2e4)   # every window ends on a force maximum


@pytest.mark.parametrize("fall", [0.03, 0.09])
def test_period_table_gives_back_the_waveform(fall):
    """fall 0.09 s: the contraction ends 0.02 s after the window's end (a tall pile's slow
    return), and (c) is still found, in the next window."""
    ts, truth = waveform(fall=fall)
    per = cycle.period_table(ts, NU, t_skip=0.0)
    assert len(per) == len(truth)
    for _, tr in truth.iterrows():
        p = per[per["period"] == tr.period].iloc[0]
        assert p["t_b"] == pytest.approx(tr.t_b, abs=2 * DT)
        assert p["dx_max"] == pytest.approx(tr.dx_max, rel=0.02)
        assert p["x_j"] == pytest.approx(tr.x_j, abs=0.01 * tr.dx_max)
        assert p["x_j_next"] == pytest.approx(tr.x_j_next, abs=0.01 * tr.dx_max)
        assert p["compaction"] == pytest.approx(2e-4, rel=0.06)
        # unjamming is detected where |v| first exceeds 5 % of its peak: a little late
        assert 0 <= p["t_a"] - tr.t_a < 0.05 * 0.04 + 2 * DT
        assert p["dt_r"] == pytest.approx(tr.t_b - tr.t_a, abs=0.003)
        # re-jamming is detected where |v| falls below the threshold: a little early
        assert 0 <= tr.t_c - p["t_c"] < 0.1 * fall + 2 * DT
        assert p["phase_c"] == pytest.approx((p["t_c"] - (tr.period + 0.25) * T) / T)
        assert p["f3"] == pytest.approx(1000 + 1e6 * tr.t_b, rel=1e-3)
        assert p["f_a"] == pytest.approx(1000 + 1e6 * p["t_a"], rel=1e-3)
        # f_g grows all along: its smallest value after (a) is at (a) itself
        assert p["f1"] == pytest.approx(p["f_a"]) and p["t_1"] == pytest.approx(p["t_a"])
        assert p["dphi_active"] == pytest.approx(1e-3, rel=0.02)
        # v_max of the passive state: (D + comp) π / (2 fall)
        assert p["v_max"] == pytest.approx((1.2e-3) * math.pi / (2 * fall), rel=1e-3)
        assert p["v_max_active"] == pytest.approx(1e-3 * math.pi / (2 * 0.04), rel=1e-3)
        assert 0.25 < p["jammed_fraction"] < 1.0


def test_transient_windows_are_flagged_and_left_out():
    ts, _ = waveform()
    per = cycle.period_table(ts, NU)           # t_skip = 0.1 s: window 0 is the transient
    assert list(per["transient"]) == [True, False, False, False, False]
    s = cycle.run_summary(per)
    assert s["n_periods"] == 4 and s["n_jammed_periods"] == 4
    assert s["dx_max"] == pytest.approx(1e-3, rel=0.02)


def test_a_wall_that_never_stops_has_no_jamming_instants():
    t = np.arange(0, 1.0, DT)
    ts = pd.DataFrame({"t": t, "x": 0.01 * t, "v": 0.01 + 0 * t, "f_g": 0 * t, "phi": 0.7 + 0 * t})
    per = cycle.period_table(ts, NU, t_skip=0.0)
    assert per["t_a"].isna().all() and per["dx_max"].isna().all()
    assert (per["jammed_time"] == 0).all()


@pytest.mark.parametrize("fall", [0.03, 0.09])
def test_states_follow_the_instants(fall):
    ts, _ = waveform(fall=fall)
    per = cycle.period_table(ts, NU)
    st = cycle.label_states(ts, per)
    p = per.iloc[2]
    t = ts["t"]
    assert (st[(t > p.t_a + 1e-6) & (t <= p.t_b)] == "active").all()
    assert (st[(t > p.t_b) & (t < p.t_c)] == "passive").all()
    prev = per.iloc[1]          # its contraction may end inside this window
    assert (st[(t >= max(p.t_start, prev.t_c)) & (t < p.t_a)] == "jammed").all()
    assert (st[(t >= p.t_start) & (t < prev.t_c)] == "passive").all()
    assert ((t >= p.t_start) & (t < prev.t_c)).any() == (fall > 0.05)
    assert (st[t < 0.1] == "transient").all()


def test_ensemble_mean_std_sem():
    t = np.linspace(0, 1, 11)
    a = pd.DataFrame({"t": t, "x": t})
    b = pd.DataFrame({"t": t, "x": t + 2.0})
    e = cycle.ensemble_mean([a, b], ["x"])
    assert np.allclose(e["x_mean"], t + 1)
    assert np.allclose(e["x_std"], math.sqrt(2))
    assert np.allclose(e["x_sem"], 1.0)
    assert (e["n"] == 2).all()
    # a finer grid is interpolated
    e2 = cycle.ensemble_mean([a, b], ["x"], t_grid=[0.05, 0.55])
    assert np.allclose(e2["x_mean"], [1.05, 1.55])


def test_mean_interval_student_t():
    mi = cycle.mean_interval([1.0, 2.0, 3.0])
    h = 4.302652729911275 * 1.0 / math.sqrt(3)     # t(0.975, 2) s / √n
    assert mi["mean"] == 2.0 and mi["lo"] == pytest.approx(2 - h) and mi["hi"] == pytest.approx(2 + h)


def test_inertia_number_formula():
    ts = pd.DataFrame({"t": [0, 1], "x": [0.0, 0.1], "v": [0.2, -0.5], "p": [4e4, 1e4]})
    I = cycle.inertia_number(ts, 160.0, 0.4, pressure="instant")
    assert I.iloc[0] == pytest.approx(0.2 / 0.4 * math.sqrt(160 / 4e4))
    assert I.iloc[1] == pytest.approx(0.5 / 0.5 * math.sqrt(160 / 1e4))
    Im = cycle.inertia_number(ts, 160.0, 0.4)     # p = run mean = 2.5e4
    assert Im.iloc[1] == pytest.approx(0.5 / 0.5 * math.sqrt(160 / 2.5e4))
    with pytest.raises(ValueError):
        cycle.inertia_number(ts, 1, 1, pressure="median")


def test_compaction_rate_of_a_linear_phi():
    t = np.arange(0, 2.0 + 1e-12, DT)
    phi = 0.74 + 0.01 * t
    ts = pd.DataFrame({"t": t, "phi": phi})
    c = cycle.compaction(ts, 2.5)               # T = 0.4 s ≥ t_skip: ρ0 at t = 0.4
    assert c["t0"] == pytest.approx(0.4)
    assert c["rho0"] == pytest.approx(0.744)
    assert c["eta"] == pytest.approx(0.01 / 0.744, rel=1e-9)
    assert c["n_cycles"] == 4
    c20 = cycle.compaction(ts, 20.0)            # T = 0.05 s < t_skip: ρ0 at 0.1 s
    assert c20["t0"] == pytest.approx(0.1)


# ----------------------------------------------------------------------------- scaling
def test_power_law_gives_back_exponent_and_interval():
    rng = np.random.default_rng(1)
    x = np.repeat([1, 2, 3, 5, 8, 13, 20.0], 7)
    y = 0.03 * x ** -2.0 * np.exp(0.05 * rng.standard_normal(len(x)))
    f = scaling.power_law(x, y)
    assert f["exponent"] == pytest.approx(-2.0, abs=0.03)
    lo, hi = f["exponent_ci"]
    assert lo < -2.0 < hi and hi - lo < 0.1
    exact = scaling.power_law(x, 0.03 * x ** -2.0)
    assert exact["exponent"] == pytest.approx(-2.0, abs=1e-12)
    assert exact["prefactor"] == pytest.approx(0.03, rel=1e-12)
    assert math.isnan(scaling.power_law([1.0], [1.0])["exponent"])


def test_power_law_over_barely_different_x_answers_unbounded():
    """One frequency on three packings: X = (m g/fmax)(g/ν²) differs only by the packings'
    masses (1e-3 apart), so the free slope is huge and its prefactor past the float range; the
    fit says so (inf) instead of raising, and the collapse's C stays a plain mean."""
    X = 9.5e-4 * np.array([1.0, 1.0 + 1e-3, 1.0 + 2e-3])
    dx = np.array([1.0e-5, 1.3e-5, 0.9e-5])
    f = scaling.power_law(X, dx)
    assert abs(f["exponent"]) > 50 and f["prefactor_ci"][1] == math.inf
    c = scaling.collapse_constant(X, dx)
    assert c["C"] == pytest.approx(np.exp(np.mean(np.log(dx / X))))


def test_collapse_constant():
    rng = np.random.default_rng(2)
    m, g = 177.0, np.array([2.45, 4.9, 9.81, 9.81, 9.81, 9.81])
    fmax = np.array([2e4, 2e4, 2e4, 1e4, 5e3, 2e4])
    nu = np.array([5.0, 5.0, 5.0, 5.0, 5.0, 10.0])
    X = scaling.collapse_variable(m, np.tile(g, 5), np.tile(fmax, 5), np.tile(nu, 5))
    dx = 0.04 * X * np.exp(0.05 * rng.standard_normal(len(X)))
    c = scaling.collapse_constant(X, dx)
    assert c["C"] == pytest.approx(0.04, rel=0.03)
    assert c["C_ci"][0] < 0.04 < c["C_ci"][1]
    assert c["slope"] == pytest.approx(1.0, abs=0.05)
    assert scaling.collapse_variable(177, 9.81, 2e4, 5.0) == pytest.approx(177 * 9.81 ** 2 / (2e4 * 25))


@pytest.mark.parametrize("form", ["form1", "form2"])
def test_eta_forms_give_back_nu_c(form):
    nu = np.array([1, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10, 15, 20, 30, 40, 60.0])
    fn = scaling.eta_form1 if form == "form1" else scaling.eta_form2
    eta = fn(nu, 1.5e-3, 6.0)
    rng = np.random.default_rng(3)
    noisy = eta * (1 + 0.03 * rng.standard_normal(len(nu)))
    f = scaling.fit_eta(nu, noisy, sigma=0.03 * eta)[form]
    assert f["nu_c"] == pytest.approx(6.0, rel=0.06)
    assert f["a"] == pytest.approx(1.5e-3, rel=0.06)
    assert f["nu_c_ci"][0] < 6.0 < f["nu_c_ci"][1]


def test_eta_form1_is_continuous_at_nu_c():
    a, c = 1e-3, 6.0
    assert scaling.eta_form1(c - 1e-9, a, c) == pytest.approx(scaling.eta_form1(c + 1e-9, a, c))
    assert scaling.eta_form2(1e-3, a, c) == pytest.approx(a * 1e-3 * (1 + math.exp(-1)), rel=1e-3)


def test_a_wall_that_sinks_before_it_unjams_keeps_its_extension():
    """Creep inward by 1.5 mm over the jammed part (more than the extension): the largest x of
    the window is then its start, but (b) must still be the top of the extension."""
    ts, truth = waveform()
    t = ts["t"].to_numpy()
    # a slow inward ramp of S over the 0.1 T before every unjamming (|v| = S / 0.02 s)
    ramp = lambda S: -S * sum(np.clip((t - (tr.t_a - 0.1 * T)) / (0.1 * T), 0, 1)
                              for _, tr in truth.iterrows())
    slow = ramp(1.5e-5)            # 0.75 mm/s: below the jammed threshold (1 mm/s)
    ts = ts.assign(x=ts["x"] + slow, v=ts["v"] + np.gradient(slow, t))
    per = cycle.period_table(ts, NU, t_skip=0.0)
    for _, tr in truth.iterrows():
        p = per[per["period"] == tr.period].iloc[0]
        assert p["t_b"] == pytest.approx(tr.t_b, abs=2 * DT)
        assert p["dx_max"] == pytest.approx(1e-3, rel=0.03)
    # and a sink of 3 mm, larger than the extension: the window's largest x is its start
    base, _ = waveform()
    deep = ramp(3e-3)
    big = base.assign(x=base["x"] + deep, v=base["v"] + np.gradient(deep, t))
    per = cycle.period_table(big, NU, t_skip=0.0)
    assert (big.groupby(pd.cut(big["t"], [0.15, 0.35, 0.55, 0.75, 0.95]), observed=True)["x"]
            .idxmax().map(big["t"]).to_numpy() < truth["t_a"].to_numpy()[1:] - 0.1 * T + 1e-9).all()
    assert per["t_b"].to_numpy() == pytest.approx(truth["t_b"].to_numpy(), abs=2 * DT)
    assert (per["t_b"] > per["t_start"] + 0.25 * T).all()


def test_nan_samples_are_not_taken_for_extremes():
    ts, truth = waveform()
    ts.loc[500, "x"] = np.nan
    per = cycle.period_table(ts, NU, t_skip=0.0)
    assert per["x_b"].notna().all()
    assert per["dx_max"].to_numpy() == pytest.approx(np.full(5, 1e-3), rel=0.02)


def test_a_run_shorter_than_the_first_period_has_no_rho0():
    t = np.arange(0, 0.12, DT)
    c = cycle.compaction(pd.DataFrame({"t": t, "phi": 0.7 + t}), 5.0)
    assert math.isnan(c["rho0"]) and math.isnan(c["eta"]) and c["n_cycles"] == 0


def test_elastic_give_of_the_jammed_wall():
    """A jammed wall that yields x = −c f (a spring of stiffness 1/c) while the drive falls:
    the elastic part is c (fmax − fmin); a rigid one (the waveform) gives 0."""
    ts, truth = waveform()
    per = cycle.period_table(ts, NU, t_skip=0.0)
    assert per["elastic"].notna().sum() >= 4
    assert np.allclose(per["elastic"].dropna(), 0.0, atol=1e-12)
    c = 2e-9     # m/N: 40 µm over 2e4 N
    soft = ts.assign(x=ts["x"] - c * ts["f"], v=ts["v"] - c * np.gradient(ts["f"], ts["t"]))
    per = cycle.period_table(soft, NU, t_skip=0.0)
    assert per["elastic"].iloc[1:].to_numpy() == pytest.approx(np.full(4, c * 2e4), rel=0.02)


def test_floor_ratio_is_per_packing():
    """Δx_max(60)/Δx_max(20) per seed, then the mean: a packing that extends more at both ν
    weighs no more than another; a seed run at one frequency only is left out."""
    from studies.outputs.results import floor_ratio
    runs = pd.DataFrame({"seed": [0, 0, 1, 1, 2], "nu": [20.0, 60.0, 20.0, 60.0, 20.0],
                         "dx_max": [1e-4, 1e-5, 2e-4, 4e-5, 3e-4]})
    q = floor_ratio(runs, 20.0, 60.0)["dx_max_ratio_hi_lo"]
    assert q["value"] == pytest.approx(0.15) and q["n"] == 2
    assert q["interval"][0] < 0.15 < q["interval"][1]
    assert q["nu_minus2"] == pytest.approx(1 / 9) and q["nu"] == [60.0, 20.0]
    assert floor_ratio(runs, 20.0, 40.0) == {}
