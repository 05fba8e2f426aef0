"""Scaling laws of the study (figs 16–21): power laws, the collapse, compaction-rate forms.

Every fit returns a plain dict with its estimate and a confidence interval ((lo, hi) at `conf`,
Student-t on the fitted parameters' standard errors).
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import optimize, stats


def _t(conf, dof):
    return float(stats.t.ppf(0.5 + conf / 2.0, max(dof, 1)))


def _exp(v: float) -> float:
    """e^v, inf past the float range: the interval of a prefactor fitted over x values that
    barely differ (one frequency of a study, a spread only from packing masses) is unbounded,
    which is an answer, not an error."""
    return math.exp(v) if v < 709.0 else float("inf")


def power_law(x, y, conf: float = 0.95) -> dict:
    """y = A x^b by least squares on (ln x, ln y); points with x ≤ 0, y ≤ 0 or NaN are dropped.

    Returns exponent, exponent_ci, prefactor A, prefactor_ci, r2, n."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    lx, ly = np.log(x[ok]), np.log(y[ok])
    n = int(ok.sum())
    nan2 = (float("nan"), float("nan"))
    if n < 2 or np.ptp(lx) == 0:
        return {"exponent": float("nan"), "exponent_ci": nan2, "prefactor": float("nan"),
                "prefactor_ci": nan2, "r2": float("nan"), "n": n}
    r = stats.linregress(lx, ly)
    h = _t(conf, n - 2) * r.stderr if n > 2 else float("nan")
    hi = _t(conf, n - 2) * r.intercept_stderr if n > 2 else float("nan")
    return {"exponent": float(r.slope), "exponent_ci": (r.slope - h, r.slope + h),
            "prefactor": _exp(float(r.intercept)),
            "prefactor_ci": (_exp(r.intercept - hi), _exp(r.intercept + hi)) if n > 2 else nan2,
            "r2": float(r.rvalue ** 2), "n": n}


def collapse_variable(total_mass, g, fmax, nu):
    """X = (m g / fmax)(g / ν²) [m]: the paper's eq. (dx) is Δx_max = C X."""
    return (np.asarray(total_mass) * np.asarray(g) / np.asarray(fmax)) * (np.asarray(g) / np.asarray(nu) ** 2)


def collapse_constant(X, dx, conf: float = 0.95) -> dict:
    """C of Δx_max = C X: the geometric mean of Δx_max / X with its Student-t interval (the
    points span decades, so the ratio is averaged in log). Also the exponent of a free power
    law Δx_max ∝ X^b, which is 1 if the collapse holds."""
    X = np.asarray(X, float)
    dx = np.asarray(dx, float)
    ok = np.isfinite(X) & np.isfinite(dx) & (X > 0) & (dx > 0)
    lr = np.log(dx[ok] / X[ok])
    n = int(ok.sum())
    if n == 0:
        return {"C": float("nan"), "C_ci": (float("nan"), float("nan")), "n": 0,
                "slope": float("nan")}
    m = float(lr.mean())
    h = _t(conf, n - 1) * float(lr.std(ddof=1)) / math.sqrt(n) if n > 1 else float("nan")
    free = power_law(X[ok], dx[ok], conf)
    return {"C": math.exp(m), "C_ci": (math.exp(m - h), math.exp(m + h)), "n": n,
            "slope": free["exponent"], "slope_ci": free["exponent_ci"]}


def eta_form1(nu, a, nu_c):
    """Form 1 (eq. eta1-2): η = a ν for ν < ν_c, a ν_c² / ν above; a = Δρ_max / ρ0."""
    nu = np.asarray(nu, float)
    return np.where(nu < nu_c, a * nu, a * nu_c ** 2 / nu)


def eta_form2(nu, a, nu_c):
    """Form 2 (eq. eta1-3): η = a ν [1 + exp(−(ν/ν_c − 1)²)] / [1 + (ν/ν_c)²]."""
    nu = np.asarray(nu, float)
    r = nu / nu_c
    return a * nu * (1.0 + np.exp(-(r - 1.0) ** 2)) / (1.0 + r ** 2)


def fit_eta(nu, eta, sigma=None, conf: float = 0.95) -> dict:
    """Fit both compaction-rate forms to η(ν) (one value per frequency, optional standard
    errors `sigma`). Returns {'form1': {...}, 'form2': {...}} with a, a_ci, nu_c, nu_c_ci,
    rms. Form 1 is fitted by a scan of ν_c (its kink makes the gradient discontinuous) with
    a solved linearly; the interval of ν_c is where the profile of the residual stays below
    its F-test threshold, and that of a spans the best a over that interval."""
    nu = np.asarray(nu, float)
    eta = np.asarray(eta, float)
    ok = np.isfinite(nu) & np.isfinite(eta) & (nu > 0)
    sig = None if sigma is None else np.asarray(sigma, float)
    if sig is not None:
        ok &= np.isfinite(sig) & (sig > 0)
    nu, eta = nu[ok], eta[ok]
    w = np.ones_like(nu) if sig is None else 1.0 / sig[ok] ** 2
    out = {}
    nan2 = (float("nan"), float("nan"))
    if len(nu) < 3:
        empty = {"a": float("nan"), "a_ci": nan2, "nu_c": float("nan"), "nu_c_ci": nan2,
                 "rms": float("nan"), "n": int(len(nu))}
        return {"form1": dict(empty), "form2": dict(empty)}
    dof = len(nu) - 2

    def best_a(nu_c, form):
        g = form(nu, 1.0, nu_c)
        a = float(np.sum(w * g * eta) / np.sum(w * g * g))
        return a, float(np.sum(w * (eta - a * g) ** 2))

    grid = np.exp(np.linspace(np.log(nu.min() * 0.5), np.log(nu.max() * 2.0), 2000))
    for name, form in (("form1", eta_form1), ("form2", eta_form2)):
        chi = np.array([best_a(c, form)[1] for c in grid])
        i = int(np.argmin(chi))
        nu_c = float(grid[i])
        if name == "form2":   # smooth: polish with curve_fit, interval from its covariance
            try:
                a0 = best_a(nu_c, form)[0]
                p, cov = optimize.curve_fit(form, nu, eta, p0=[a0, nu_c],
                                            sigma=None if sig is None else sig[ok])
                tq = _t(conf, dof)
                se = np.sqrt(np.diag(cov))
                out[name] = {"a": float(p[0]), "a_ci": (p[0] - tq * se[0], p[0] + tq * se[0]),
                             "nu_c": float(p[1]),
                             "nu_c_ci": (p[1] - tq * se[1], p[1] + tq * se[1])}
            except (RuntimeError, ValueError):
                out[name] = {"a": best_a(nu_c, form)[0], "a_ci": nan2, "nu_c": nu_c,
                             "nu_c_ci": nan2}
        else:   # profile interval: Δχ² ≤ F-quantile × χ²_min/dof
            a = best_a(nu_c, form)[0]
            thr = chi[i] * (1.0 + stats.f.ppf(conf, 1, max(dof, 1)) / max(dof, 1))
            ok_c = chi <= thr
            inside = grid[ok_c]
            a_in = [best_a(c, form)[0] for c in inside]    # a along the profile of ν_c
            out[name] = {"a": a, "a_ci": (float(min(a_in)), float(max(a_in))), "nu_c": nu_c,
                         "nu_c_ci": (float(inside.min()), float(inside.max()))}
        model = form(nu, out[name]["a"], out[name]["nu_c"])
        out[name]["rms"] = float(np.sqrt(np.mean((eta - model) ** 2)))
        out[name]["n"] = int(len(nu))
    return out


# ----------------------------------------------------------------------------- per packing
def per_packing(runs: pd.DataFrame, by=("engine", "seed"), fit_range=(0.0, np.inf),
                baseline_nu: float = 5.0, baseline_columns=()) -> pd.DataFrame:
    """The laws measured on each packing (a group of the runs table by `by`, e.g. a variant's
    seed): C of Δx_max = C X over the packing's frequencies in the fit range
    (collapse_constant), the exponents of Δx_max and v_max in ν (power_law), the number of
    frequencies, and the mean of each baseline column over its runs at baseline_nu."""
    lo, hi = fit_range
    rows = []
    for keys, grp in runs.groupby(list(by), sort=True):
        keys = keys if isinstance(keys, tuple) else (keys,)
        fit = grp[(grp["nu"] >= lo - 1e-9) & (grp["nu"] <= hi + 1e-9)]
        row = dict(zip(by, keys))
        row.update(n_nu=int(len(fit)), C=collapse_constant(fit["X"], fit["dx_max"])["C"],
                   dx_exponent_nu=power_law(fit["nu"], fit["dx_max"])["exponent"],
                   v_exponent_nu=power_law(fit["nu"], fit["v_max"])["exponent"])
        b = grp[np.isclose(grp["nu"], baseline_nu)]
        for q in baseline_columns:
            row[q] = float(b[q].mean()) if len(b) and q in b else float("nan")
        rows.append(row)
    return pd.DataFrame(rows)


def interval(values, geometric=False, conf: float = 0.95) -> dict:
    """{value, lo, hi, n}: mean and Student-t interval (geometric: of the logs, back)."""
    a = np.asarray(values, float)
    a = a[np.isfinite(a) & ((a > 0) if geometric else True)]
    n = len(a)
    nan = float("nan")
    if n == 0:
        return {"value": nan, "lo": nan, "hi": nan, "n": 0}
    b = np.log(a) if geometric else a
    m = float(b.mean())
    h = _t(conf, n - 1) * float(b.std(ddof=1)) / math.sqrt(n) if n > 1 else nan
    f = math.exp if geometric else float
    g = lambda x: f(x) if math.isfinite(x) else nan
    return {"value": g(m), "lo": g(m - h), "hi": g(m + h), "n": n}


def welch(a, b, log=False, conf: float = 0.95):
    """Mean(a) − mean(b) (log: of the logs) with its Welch interval: (d, lo, hi); NaN interval
    unless both have two values or more."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if log:
        a, b = np.log(a[np.isfinite(a) & (a > 0)]), np.log(b[np.isfinite(b) & (b > 0)])
    else:
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if not len(a) or not len(b):
        return float("nan"), float("nan"), float("nan")
    d = float(a.mean() - b.mean())
    if len(a) < 2 or len(b) < 2:
        return d, float("nan"), float("nan")
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    se = math.sqrt(va + vb)
    if se == 0:
        return d, d, d
    dof = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    h = float(stats.t.ppf(0.5 + conf / 2, dof)) * se
    return d, d - h, d + h
