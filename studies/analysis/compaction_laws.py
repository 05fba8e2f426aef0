"""Long-time compaction (issue 13): φ per drive period, the logarithmic and the stretched-
exponential laws fitted to it, which one the data prefer, and η over a short and a long window.

    φ(n)  the solid fraction at t = nT (the phase at which f = (fmax+fmin)/2 falls towards its
          minimum, the wall jammed), n = 1, 2, ... whole periods since the drive started
    log   ρ(n) = ρ_f − Δρ_∞ / (1 + B ln(1 + n/τ))            (Knight et al. 1995)
    kww   ρ(n) = ρ_∞ − (ρ_∞ − ρ_0) exp(−(n/τ)^β)             (stretched exponential)

Both laws are linear in two of their parameters once the other two (B, τ or τ, β) are fixed:
the fit scans those two on a logarithmic grid, solves the linear pair by least squares at each
node (variable projection), and polishes the best node with scipy's least_squares inside the
grid's bounds (`at_bound`: a fit that ends on a bound of τ, B or β, which the data do not fix). AIC = n ln(RSS/n) + 2k (k = 4 for both laws, Gaussian residuals); over the
independent runs of one ν the AICs add. Intervals over an ensemble of packings: Student t on
the per-run values, on their logarithm for the scale parameters (τ, B), which span decades.
Pure: numpy, scipy, pandas and the shared `cycle`/`scaling` functions; no files, no solver.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import optimize

from . import cycle, scaling

LOG_PARAMS = ("rho_f", "drho", "B", "tau")
KWW_PARAMS = ("rho_inf", "rho_0", "tau", "beta")
LOG_SCALE = {"B", "tau"}           # intervals on the logarithm (geometric mean)
TAU_RANGE = (1e-2, 1e6)            # periods
B_RANGE = (1e-3, 1e3)
BETA_RANGE = (0.05, 2.0)


def log_law(n, rho_f, drho, B, tau):
    """ρ(n) = ρ_f − Δρ_∞ / (1 + B ln(1 + n/τ))."""
    n = np.asarray(n, float)
    return rho_f - drho / (1.0 + B * np.log1p(n / tau))


def kww_law(n, rho_inf, rho_0, tau, beta):
    """ρ(n) = ρ_∞ − (ρ_∞ − ρ_0) exp(−(n/τ)^β)."""
    n = np.asarray(n, float)
    return rho_inf - (rho_inf - rho_0) * np.exp(-(n / tau) ** beta)


def aic(rss: float, n: int, k: int) -> float:
    """Akaike's criterion of a least-squares fit with Gaussian residuals."""
    if not (n > 0 and rss > 0 and math.isfinite(rss)):
        return float("nan")
    return float(n * math.log(rss / n) + 2 * k)


def _linear_pair(g, y):
    """(c0, c1, rss) of y ≈ c0 + c1 g by least squares; NaN when g is constant."""
    gm, ym = g.mean(), y.mean()
    sgg = float(np.sum((g - gm) ** 2))
    if not sgg > 1e-300:
        return float("nan"), float("nan"), float("inf")
    c1 = float(np.sum((g - gm) * (y - ym)) / sgg)
    c0 = float(ym - c1 * gm)
    return c0, c1, float(np.sum((y - c0 - c1 * g) ** 2))


def _fit(n, y, shape, p_range, q_range, to_params, model, names, grid=41):
    """Variable projection over the two nonlinear parameters (p, q) of `shape(n, p, q)`;
    y ≈ c0 + c1 shape. Returns the named parameters, rss, aic, n, ok."""
    n = np.asarray(n, float)
    y = np.asarray(y, float)
    m = np.isfinite(n) & np.isfinite(y)
    n, y = n[m], y[m]
    nan = {k: float("nan") for k in names}
    if len(n) < 6 or np.ptp(y) == 0:
        return {**nan, "rss": float("nan"), "aic": float("nan"), "n": int(len(n)), "ok": False,
                "at_bound": False}
    lp = np.linspace(*np.log(p_range), grid)
    lq = np.linspace(*np.log(q_range), grid)
    best = (float("inf"), None)
    for a in lp:
        for b in lq:
            c0, c1, rss = _linear_pair(shape(n, math.exp(a), math.exp(b)), y)
            if rss < best[0]:
                best = (rss, (a, b))
    a, b = best[1]

    def resid(z):
        return y - model(n, *to_params(z))

    c0, c1, _ = _linear_pair(shape(n, math.exp(a), math.exp(b)), y)
    z0 = np.array([c0, c1, a, b])
    lo = [-np.inf, -np.inf, lp[0], lq[0]]
    hi = [np.inf, np.inf, lp[-1], lq[-1]]
    scale = max(float(np.std(y)), 1e-12)
    try:
        r = optimize.least_squares(resid, z0, bounds=(lo, hi), x_scale=[scale, scale, 1.0, 1.0])
        z = r.x if np.sum(r.fun ** 2) <= best[0] else z0
    except (ValueError, RuntimeError):
        z = z0
    rss = float(np.sum(resid(z) ** 2))
    out = dict(zip(names, (float(v) for v in to_params(z))))
    edge = 1e-3 * (lp[-1] - lp[0])     # a nonlinear parameter at its range's end: unresolved
    at_bound = bool(min(z[2] - lp[0], lp[-1] - z[2], z[3] - lq[0], lq[-1] - z[3]) < edge)
    out.update(rss=rss, aic=aic(rss, len(n), 4), n=int(len(n)), ok=True, at_bound=at_bound)
    return out


def fit_log(n, rho, grid: int = 41) -> dict:
    """The logarithmic law fitted to ρ(n): rho_f, drho, B, tau (periods), rss, aic, n, ok."""
    def shape(n, B, tau):
        return 1.0 / (1.0 + B * np.log1p(n / tau))

    def to_params(z):      # ρ = c0 + c1 shape: ρ_f = c0, Δρ = −c1
        return z[0], -z[1], math.exp(z[2]), math.exp(z[3])
    out = _fit(n, rho, shape, B_RANGE, TAU_RANGE, to_params, log_law, LOG_PARAMS, grid)
    # Δρ_∞ B: dρ/d ln(1 + n/τ) at the start, the one combination fixed when B → 0 (no
    # saturation in sight: ρ ≈ ρ_f − Δρ_∞ + Δρ_∞ B ln(1 + n/τ), ρ_f alone unresolved)
    out["drho_B"] = out["drho"] * out["B"]
    return out


def fit_kww(n, rho, grid: int = 41) -> dict:
    """The stretched exponential fitted to ρ(n): rho_inf, rho_0, tau (periods), beta, rss, aic."""
    def shape(n, tau, beta):
        return np.exp(-(n / tau) ** beta)

    def to_params(z):      # ρ = c0 + c1 shape: ρ_∞ = c0, ρ_0 = c0 + c1
        return z[0], z[0] + z[1], math.exp(z[2]), math.exp(z[3])
    return _fit(n, rho, shape, TAU_RANGE, BETA_RANGE, to_params, kww_law, KWW_PARAMS, grid)


def phi_per_period(ts: pd.DataFrame, nu: float) -> pd.DataFrame:
    """φ(n) = φ at t = nT (linear interpolation of the recorded samples), n = 1 .. the last
    whole period of the run. Columns n, t, phi."""
    t = ts["t"].to_numpy(float)
    phi = ts["phi"].to_numpy(float)
    T = 1.0 / nu
    N = int(math.floor(t[-1] / T + 1e-9)) if len(t) else 0
    n = np.arange(1, N + 1)
    return pd.DataFrame({"n": n, "t": n * T, "phi": np.interp(n * T, t, phi)})


def first_period(nu: float, t_skip: float = cycle.T_SKIP) -> int:
    """The first n whose φ(n) is fitted: the reference period of ρ0 (after the initial
    contraction that fills the top gap, cycle.compaction_start)."""
    return int(round(cycle.compaction_start(nu, t_skip) * nu))


def fit_run(ts: pd.DataFrame, nu: float, short: float) -> dict:
    """Both laws fitted to one run's φ(n) from first_period on, and η over the run's first
    `short` seconds (the paper's measure) and over the whole run (cycle.compaction)."""
    per = phi_per_period(ts, nu)
    per = per[per["n"] >= first_period(nu)]
    out = {"log": fit_log(per["n"], per["phi"]), "kww": fit_kww(per["n"], per["phi"])}
    a, b = out["log"]["aic"], out["kww"]["aic"]
    out["preferred"] = ("log" if a < b else "kww") if math.isfinite(a) and math.isfinite(b) else None
    head = ts[ts["t"] <= short + 1e-9]
    out["eta_short"] = cycle.compaction(head, nu)["eta"] if len(head) > 2 else float("nan")
    out["eta_long"] = cycle.compaction(ts, nu)["eta"]
    out["n_periods"] = int(per["n"].max()) if len(per) else 0
    out["phi_rise"] = float(per["phi"].iloc[-1] - per["phi"].iloc[0]) if len(per) else float("nan")
    return out


def interval(values, log: bool = False, conf: float = 0.95) -> dict:
    """{value, lo, hi, n}: the mean and Student-t interval over the ensemble; with log=True on
    log(values) (positive values only) and returned as the geometric mean and its interval."""
    a = np.asarray(values, float)
    a = a[np.isfinite(a) & ((a > 0) if log else True)]
    mi = cycle.mean_interval(np.log(a) if log else a, conf)
    f = (lambda x: float(math.exp(x)) if math.isfinite(x) else float("nan")) if log else float
    return {"value": f(mi["mean"]), "lo": f(mi["lo"]), "hi": f(mi["hi"]), "n": int(mi["n"])}


def laws_for_nu(nu: float, fits: list) -> dict:
    """The `laws` entry of one ν from the per-run fits (fit_run dicts): every parameter's
    ensemble interval, the AIC summed over the runs and the preferred law."""
    e = {"nu": float(nu), "n_runs": len(fits)}
    for law, names in (("log", LOG_PARAMS), ("kww", KWW_PARAMS)):
        ok = [f[law] for f in fits if f[law]["ok"]]
        keys = names + (("drho_B",) if law == "log" else ())
        e[law] = {k: interval([f[k] for f in ok], log=k in LOG_SCALE) for k in keys}
        e[law]["aic"] = float(sum(f["aic"] for f in ok)) if ok else float("nan")
        e[law]["n_fitted"] = len(ok)
        e[law]["n_at_bound"] = sum(bool(f.get("at_bound")) for f in ok)
    a, b = e["log"]["aic"], e["kww"]["aic"]
    e["preferred"] = ("log" if a < b else "kww") if math.isfinite(a) and math.isfinite(b) else None
    e["delta_aic_log_minus_kww"] = a - b
    e["runs_preferring"] = {w: sum(f["preferred"] == w for f in fits) for w in ("log", "kww")}
    return e


def nu_c_from(per_nu: pd.DataFrame, column: str) -> dict:
    """ν_c of forms 1 and 2 fitted to the ensemble η(ν) of `column` (eta_short or eta_long;
    per_nu has nu, <column>, <column>_sem): {form1: {value, lo, hi, a}, form2: {...}}."""
    sem = per_nu[column + "_sem"]
    fit = scaling.fit_eta(per_nu["nu"], per_nu[column],
                          sigma=sem if sem.notna().all() and (sem > 0).all() else None)
    return {f: {"value": fit[f]["nu_c"], "lo": fit[f]["nu_c_ci"][0], "hi": fit[f]["nu_c_ci"][1],
                "a": fit[f]["a"], "rms": fit[f]["rms"], "n": fit[f]["n"]}
            for f in ("form1", "form2")}


def eta_table(fits: pd.DataFrame) -> pd.DataFrame:
    """Per ν: mean, 95 % interval and standard error of eta_short and eta_long over the runs
    (fits: one row per run with nu, eta_short, eta_long)."""
    rows = []
    for nu, g in fits.groupby("nu", sort=True):
        r = {"nu": float(nu), "n": int(len(g))}
        for c in ("eta_short", "eta_long"):
            mi = cycle.mean_interval(g[c])
            v = g[c].dropna()
            r.update({c: mi["mean"], c + "_lo": mi["lo"], c + "_hi": mi["hi"],
                      c + "_sem": float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else float("nan")})
        rows.append(r)
    return pd.DataFrame(rows)
