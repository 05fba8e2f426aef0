"""The long-time compaction study (issue #13): the laws' fits recover known parameters from
synthetic φ(n) with noise, AIC picks the law that made the data, η over a short and a long
window and ν_c from them on series with a known answer, and the quick study end to end."""
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from studies.analysis import compaction_laws as cl
from studies.running import study as study_mod

ROOT = Path(__file__).resolve().parents[1]
N = np.arange(1, 1001)      # periods
LOG_TRUE = {"rho_f": 0.800, "drho": 0.030, "B": 0.5, "tau": 20.0}
KWW_TRUE = {"rho_inf": 0.790, "rho_0": 0.770, "tau": 60.0, "beta": 0.6}
NOISE = 2.0e-5              # φ's scatter from period to period in the runs is ~1e-5..1e-4


def _noisy(law, true, seed, noise=NOISE):
    rng = np.random.default_rng(seed)
    return law(N, *true.values()) + rng.normal(0.0, noise, len(N))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_log_fit_recovers_its_parameters_and_is_preferred(seed):
    y = _noisy(cl.log_law, LOG_TRUE, seed)
    f, k = cl.fit_log(N, y), cl.fit_kww(N, y)
    assert f["ok"] and f["n"] == len(N)
    assert f["rho_f"] == pytest.approx(LOG_TRUE["rho_f"], abs=5e-4)
    assert f["drho"] == pytest.approx(LOG_TRUE["drho"], rel=0.05)
    assert f["B"] == pytest.approx(LOG_TRUE["B"], rel=0.15)
    assert f["tau"] == pytest.approx(LOG_TRUE["tau"], rel=0.2)
    assert f["drho_B"] == pytest.approx(LOG_TRUE["drho"] * LOG_TRUE["B"], rel=0.15)
    assert f["rss"] / len(N) == pytest.approx(NOISE ** 2, rel=0.2)   # residual = the noise
    assert f["aic"] < k["aic"] - 10                                   # decisively preferred
    assert not f["at_bound"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kww_fit_recovers_its_parameters_and_is_preferred(seed):
    y = _noisy(cl.kww_law, KWW_TRUE, seed)
    k, f = cl.fit_kww(N, y), cl.fit_log(N, y)
    assert k["ok"]
    assert k["rho_inf"] == pytest.approx(KWW_TRUE["rho_inf"], abs=2e-4)
    assert k["rho_0"] == pytest.approx(KWW_TRUE["rho_0"], abs=5e-4)
    assert k["tau"] == pytest.approx(KWW_TRUE["tau"], rel=0.1)
    assert k["beta"] == pytest.approx(KWW_TRUE["beta"], rel=0.1)
    assert k["rss"] / len(N) == pytest.approx(NOISE ** 2, rel=0.2)
    assert k["aic"] < f["aic"] - 10
    assert not k["at_bound"]


def test_fits_refuse_too_little_or_flat_data():
    assert not cl.fit_log(N[:4], cl.log_law(N[:4], *LOG_TRUE.values()))["ok"]
    assert not cl.fit_kww(N, np.full(len(N), 0.78))["ok"]
    # a straight line: the log law's B and τ run to their bounds (ρ_f unresolved)
    assert cl.fit_log(N, 0.77 + 1e-6 * N)["at_bound"]
    # a pure logarithm (no saturation): B runs towards its bound, ρ_f out of reach (> 1),
    # and Δρ_∞ B is the logarithm's slope
    f = cl.fit_log(N, 0.77 + 2e-3 * np.log1p(N / 5.0))
    assert f["B"] < 1e-2 and f["rho_f"] > 1.0
    assert f["drho_B"] == pytest.approx(2e-3, rel=0.02) and f["tau"] == pytest.approx(5.0, rel=0.1)


def test_aic_counts_parameters_and_residuals():
    assert cl.aic(1e-6, 100, 4) == pytest.approx(100 * np.log(1e-8) + 8)
    assert cl.aic(1e-6, 100, 5) - cl.aic(1e-6, 100, 4) == pytest.approx(2.0)
    assert np.isnan(cl.aic(0.0, 100, 4))


def _ts(nu, duration, phi_of_t, dt=2.5e-3):
    t = np.arange(0.0, duration + 1e-9, dt)
    return pd.DataFrame({"t": t, "phi": phi_of_t(t)})


def test_phi_per_period_samples_whole_periods():
    ts = _ts(5.0, 2.05, lambda t: 0.77 + 1e-3 * t)
    p = cl.phi_per_period(ts, 5.0)
    assert list(p["n"]) == list(range(1, 11))          # 2.05 s: ten whole periods of 0.2 s
    assert np.allclose(p["t"], 0.2 * p["n"])
    assert np.allclose(p["phi"], 0.77 + 1e-3 * p["t"])
    assert cl.first_period(5.0) == 1 and cl.first_period(20.0) == 2   # after the 0.1-s contraction


def test_fit_run_eta_short_and_long_on_a_decelerating_series():
    """φ = φ0 + a ln(1 + t/t1): the rate falls with time, so η over the first second exceeds η
    over the whole run, each matching the least-squares slope of the same curve."""
    nu, a, t1 = 5.0, 2e-3, 0.5
    ts = _ts(nu, 30.0, lambda t: 0.77 + a * np.log1p(t / t1))
    f = cl.fit_run(ts, nu, short=1.0)
    assert f["eta_short"] > 3 * f["eta_long"] > 0
    m = (ts["t"] >= 0.2 - 1e-9) & (ts["t"] <= 1.0 + 1e-9)
    slope = np.polyfit(ts["t"][m], ts["phi"][m], 1)[0]
    assert f["eta_short"] == pytest.approx(slope / np.interp(0.2, ts["t"], ts["phi"]), rel=1e-6)
    assert f["log"]["ok"] and f["kww"]["ok"] and f["preferred"] in ("log", "kww")
    assert f["n_periods"] == 150 and f["phi_rise"] > 0


def test_interval_is_student_t_and_geometric_for_scales():
    e = cl.interval([1.0, 2.0, 3.0])
    assert e["value"] == pytest.approx(2.0) and e["n"] == 3
    assert e["hi"] - e["value"] == pytest.approx(4.302653 * 1.0 / np.sqrt(3), rel=1e-5)
    g = cl.interval([10.0, 1000.0], log=True)
    assert g["value"] == pytest.approx(100.0) and g["lo"] < 100.0 < g["hi"]
    assert np.isnan(cl.interval([5.0])["lo"])


def test_laws_for_nu_and_nu_c_on_known_answers():
    fits = [{"log": cl.fit_log(N, _noisy(cl.log_law, LOG_TRUE, s)),
             "kww": cl.fit_kww(N, _noisy(cl.log_law, LOG_TRUE, s))} for s in range(3)]
    for f in fits:
        f["preferred"] = "log" if f["log"]["aic"] < f["kww"]["aic"] else "kww"
    e = cl.laws_for_nu(5.0, fits)
    assert e["preferred"] == "log" and e["runs_preferring"] == {"log": 3, "kww": 0}
    assert e["log"]["B"]["lo"] < LOG_TRUE["B"] < e["log"]["B"]["hi"]
    assert e["log"]["tau"]["lo"] < LOG_TRUE["tau"] < e["log"]["tau"]["hi"]
    assert set(e["log"]) >= {"rho_f", "drho", "B", "tau"} and set(e["kww"]) >= {"rho_inf", "tau", "beta"}
    # η(ν) from form 1 with ν_c = 6 Hz, three packings per ν with a small scatter
    from studies.analysis.scaling import eta_form1
    rng = np.random.default_rng(3)
    nus = [2.0, 3.5, 5.0, 7.5, 10.0, 15.0, 20.0]
    rows = [{"nu": nu, "eta_short": eta_form1(nu, 2e-3, 6.0) * (1 + 0.02 * rng.normal()),
             "eta_long": eta_form1(nu, 1e-3, 6.0) * (1 + 0.02 * rng.normal())}
            for nu in nus for _ in range(3)]
    table = cl.eta_table(pd.DataFrame(rows))
    assert len(table) == 7 and (table["n"] == 3).all()
    for c in ("eta_short", "eta_long"):
        nc = cl.nu_c_from(table, c)["form1"]
        assert nc["value"] == pytest.approx(6.0, rel=0.05)
        assert nc["lo"] <= nc["value"] <= nc["hi"] and nc["hi"] - nc["lo"] < 2.0   # ±1 Hz


def test_longtime_study_has_the_issue_shape():
    st = study_mod.load("longtime")
    assert "longtime" in study_mod.BUILTIN and len(st.seeds) >= 5
    assert st.sweeps[0][2] == (2.0, 3.5, 5.0, 7.5, 10.0, 15.0, 20.0)
    d = {s.params["nu"]: s.params["duration"] for s in st.runs()}
    assert all(d[nu] == pytest.approx(max(25.0, 250.0 / nu)) for nu in d)
    assert all(s.params["fmax"] == 2.0e4 for s in st.runs())
    # every snapshot at one phase of the drive at every ν: a whole number of periods apart
    p = st.runs()[0].params
    assert all(abs(p["snapshot_every"] * nu - round(p["snapshot_every"] * nu)) < 1e-9 for nu in d)
    assert 20 * p["stride"] * p["dt"] <= 1.0 / 20.0 + 1e-12   # ≥ 20 samples per period at 20 Hz
    q = study_mod.load("longtime", quick=True)
    assert len(q.seeds) == 2 and len({s.params["nu"] for s in q.runs()}) == 3


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("longtime") / "q"
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "studies.cli", "study", "longtime", "--quick",
                          "--jobs", "2", "--out", str(out), "--quiet"], capture_output=True,
                         text=True, cwd=ROOT, timeout=2400)
    assert res.returncode == 0, res.stderr[-3000:]
    return out, json.loads((out / "summary.json").read_text()), time.perf_counter() - t0


@pytest.mark.slow
def test_quick_longtime_study_writes_its_outputs(quick):
    out, s, wall = quick
    st = study_mod.load("longtime", quick=True)
    runs = pd.read_csv(out / "tables" / "longtime_runs.csv")
    assert len(runs) == len(st.runs()) == 6
    lt = s["longtime"]
    for k in ("nu_c_long", "nu_c_short"):
        assert set(lt[k]) >= {"value", "lo", "hi"}
    assert [e["nu"] for e in lt["laws"]] == [5.0, 10.0, 20.0]
    for e in lt["laws"]:
        assert e["preferred"] in ("log", "kww")
        assert set(e["log"]) >= {"rho_f", "drho", "B", "tau"}
        assert set(e["kww"]) >= {"rho_inf", "tau", "beta"}
        for law in ("log", "kww"):
            assert e[law]["n_fitted"] == 2
            for v in e[law].values():
                if isinstance(v, dict):
                    assert set(v) >= {"value", "lo", "hi"} and v["value"] is not None
    # the packings compact: φ(n) ends above where the fit starts in most runs
    assert (runs["phi_rise"] > 0).mean() >= 0.6, runs[["key", "phi_rise"]]
    assert lt["phi_rising"]["runs"] == 6
    per = pd.read_csv(out / "tables" / "longtime_periods.csv")
    assert per.groupby("key")["n"].max().min() >= 40 and per["x_j"].notna().mean() > 0.8
    jf = per["jammed_fraction"].dropna()
    assert len(jf) > 0.8 * len(per) and jf.between(0, 1).all() and jf.mean() > 0.3
    an = pd.read_csv(out / "tables" / "longtime_anisotropy.csv")
    assert len(an) == 2 * 5 + 4 * 4        # snapshots every 2 s from t = 0: 8-s and 6-s runs
    an = an.dropna(subset=["anisotropy"])  # t = 0: before the drive, no forces recorded
    assert len(an) >= 2 * 4 + 4 * 3 and (an["anisotropy"] > 0).all() and (an["t"] > 0).all()
    for name in ("lt_phi_n", "lt_eta_nu", "lt_law_params", "lt_history"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 5000, s["figures"].get(name)
    text = (out / "report.md").read_text()
    assert "## Long-time compaction" in text and "ν_c (form 1) from the long runs" in text
    print(f"quick longtime study: {wall:.0f} s")
