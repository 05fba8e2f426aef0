"""The shared analysis: pure functions on the run tables, whichever engine made them.

Every function takes tables (pandas DataFrames with the columns of `timeseries.csv`, SI units,
see ../shared/DESIGN.md) and plain numbers, and returns a new table or a dict; nothing here
reads files, imports the solver or plots.

Conventions (the paper's symbols, x outward as in the run directory):
    T = 1/ν                      drive period [s]
    f(t) = (fmax+fmin)/2 − (fmax−fmin)/2 · sin(2πνt)    applied compressive force [N]
    window k = [(k − 1/4) T, (k + 3/4) T) ∩ [0, duration]
                                 one period between two force maxima: the wall is jammed at
                                 both ends, unjams near the force minimum (k + 1/4) T, extends
                                 (active state, v > 0) to Δx_max, contracts (passive, v < 0)
                                 and jams again at x'_j.
    jammed                       |v| ≤ v_jam, v_jam = max(jam_floor, jam_frac · max|v| in the
                                 window): NSCD walls under a driving force creep at the solver's
                                 tolerance (≈ 1 mm/s), so "at rest" needs a threshold.
    transient                    windows that start before `t_skip` (0.1 s: the initial
                                 contraction that fills the top gap) are flagged and left out
                                 of every per-period statistic.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd

JAM_FLOOR = 1.0e-3     # m/s, smallest velocity threshold of the jammed state
JAM_FRAC = 0.05        # fraction of the window's largest |v| taken as the jammed threshold
T_SKIP = 0.1           # s, the initial contraction (gap filling): windows starting earlier are transient
C_OVERRUN = 0.25       # periods: (c) is searched on this far past the window's end (a force maximum)

PERIOD_COLUMNS = {
    "period": "k, index of the window [(k − 1/4)T, (k + 3/4)T)",
    "t_start": "s, start of the window (a force maximum, or 0)",
    "t_end": "s, end of the window",
    "transient": "True if the window starts before t_skip (initial contraction)",
    "v_jam": "m/s, velocity threshold of the jammed state in this window",
    "t_a": "s, unjamming instant (a): last jammed sample before the fastest extension",
    "t_b": "s, instant of the largest extension (b), after the fastest extension",
    "t_c": "s, re-jamming instant (c): first jammed sample after the fastest contraction",
    "x_j": "m, jamming position: x at (a)",
    "x_b": "m, x at (b)",
    "x_j_next": "m, re-jamming position x'_j: x at (c)",
    "dx_max": "m, Δx_max = x_b − x_j, largest extension from the jamming position",
    "dt_r": "s, δt_r = t_b − t_a, delay from unjamming to the largest extension",
    "lag_fmin": "s, t_b − (k + 1/4)T, delay of (b) after the force minimum",
    "phase_c": "periods, (t_c − (k + 1/4)T)/T: where in the drive's rise the wall re-jams "
               "(f2 ∝ fmax needs it fixed)",
    "compaction": "m, x_j − x'_j, net contraction over the period (> 0: compaction)",
    "v_max": "m/s, largest contraction speed max(−v) in the passive state (b→c)",
    "v_max_active": "m/s, largest extension speed max(v) in the active state (a→b)",
    "t_1": "s, end of the unjamming transient: the smallest f_g between (a) and (b), where the "
           "active branch starts",
    "x_1": "m, x at t_1",
    "f1": "N, f_g at the end of the unjamming transient (t_1): the active branch's start, the "
          "paper's f1 (≈ 0 for fmin = 0)",
    "f2": "N, f_g at jamming (c): where the passive branch meets the jammed state, the paper's f2",
    "f3": "N, f_g at the active→passive transition (b), the paper's f3",
    "f_a": "N, f_g at unjamming (a) (= f(t_a): the jammed wall's balance)",
    "phi_a": "solid fraction at (a)", "phi_b": "solid fraction at (b)", "phi_c": "at (c)",
    "dphi_active": "phi_b − phi_a, change of solid fraction during extension",
    "dphi_passive": "phi_c − phi_b, change during contraction",
    "elastic": "m, (fmax − fmin)·|dx/df| fitted on the jammed wall while f falls from its "
               "maximum to 30 % of its range: the contacts' elastic give (≈ 0 for rigid ones)",
    "jammed_time": "s, time spent jammed in the window",
    "jammed_fraction": "jammed_time / window length",
}


def drive_force(t, nu, fmax, fmin=0.0):
    """f(t) = (fmax+fmin)/2 − (fmax−fmin)/2 sin(2πνt) [N]."""
    return 0.5 * (fmax + fmin) - 0.5 * (fmax - fmin) * np.sin(2.0 * np.pi * nu * np.asarray(t))


def windows(duration, nu):
    """The complete windows [(k − 1/4)T, (k + 3/4)T) ∩ [0, ∞) that end by `duration`.

    Returns a DataFrame: period, t_start, t_end."""
    T = 1.0 / nu
    rows = []
    k = 0
    while (k + 0.75) * T <= duration * (1 + 1e-12) + 1e-12:
        rows.append((k, max(0.0, (k - 0.25) * T), (k + 0.75) * T))
        k += 1
    return pd.DataFrame(rows, columns=["period", "t_start", "t_end"])


def _smooth_at(t, y, i, half):
    """Mean of y over samples within ±half seconds of t[i] (f_g is an impulse mean per step and
    jumps at every collision; the point values f1, f2, f3 are read through this window)."""
    lo = np.searchsorted(t, t[i] - half, "left")
    hi = np.searchsorted(t, t[i] + half, "right")
    seg = y[lo:hi]
    seg = seg[np.isfinite(seg)]
    return float(seg.mean()) if len(seg) else float("nan")


def _smooth_argmin(t, y, lo, hi, half):
    """Offset from lo of the smallest _smooth_at(t, y, i, half) for i in [lo, hi] (ties: the
    first); 0 when every value is NaN."""
    vals = np.array([_smooth_at(t, y, i, half) for i in range(lo, hi + 1)])
    return int(np.nanargmin(vals)) if np.isfinite(vals).any() else 0


def period_table(ts: pd.DataFrame, nu: float, t_skip: float = T_SKIP,
                 jam_floor: float = JAM_FLOOR, jam_frac: float = JAM_FRAC) -> pd.DataFrame:
    """Per-period results of one run (columns: PERIOD_COLUMNS).

    ts: a run's timeseries (t, x, v, f_g, phi at least). In each window:
      the fastest extension v_max_active is searched in [kT, (k + 0.6)T] (the force minimum is
      at (k + 1/4)T); (b) is the largest x from there to the start of the contraction (v < −v_jam);
      (a) the last jammed sample before the fastest extension; (c) the first jammed sample
      after the fastest contraction that follows (b), searched on C_OVERRUN periods past the
      window's end (half-way to the next force minimum), as a tall pile's wall may still be coming back when
      the next period starts (its |v| ≤ this window's v_jam). A window whose fastest extension stays
      below v_jam has no (a), (b), (c); one without a jammed sample before the extension or
      after the contraction has t_a or t_c = NaN and the quantities that need it NaN.

    The paper's three forces (its fig 9: "the values of f_g at the unjamming transient, the
    jamming transient and the point of transition from active to passive states"), each read
    through a ±T/100 running mean of f_g (an impulse mean per step that jumps at collisions):
      f1  the smallest f_g between (a) and (b), at t_1. After (a) the wall moves while f_g keeps
          falling with f: that is the unjamming transient; the active branch (f_g growing with
          x) starts where it ends, at f_g's minimum. f1 > fmin by the packing's own weight on
          the wall (the paper: f1 ≈ 0 when fmin = 0, and depends on fmin and mg).
      f2  f_g at (c), where the passive branch (f_g growing as x decreases) ends on the jammed
          state's vertical line; f2 < fmax because the wall jams before f reaches fmax.
      f3  f_g at (b), the largest extension, where the active branch hands over to the passive.
    f_a, f_g at (a), is f(t_a) (the jammed wall's balance): an earlier reading of f1."""
    t = ts["t"].to_numpy(float)
    x = ts["x"].to_numpy(float)
    v = ts["v"].to_numpy(float)
    fg = ts["f_g"].to_numpy(float)
    phi = ts["phi"].to_numpy(float)
    f = ts["f"].to_numpy(float) if "f" in ts else None
    fspan = float(np.nanmax(f) - np.nanmin(f)) if f is not None and len(f) else 0.0
    T = 1.0 / nu
    half = max(T / 100.0, 0.5 * float(np.median(np.diff(t))) if len(t) > 1 else 0.0)
    out = []
    for _, w in windows(t[-1] if len(t) else 0.0, nu).iterrows():
        lo = np.searchsorted(t, w.t_start, "left")
        hi = np.searchsorted(t, w.t_end, "left")
        r = {"period": int(w.period), "t_start": w.t_start, "t_end": w.t_end,
             "transient": bool(w.t_start < t_skip - 1e-12)}
        nan = float("nan")
        r.update({k: nan for k in PERIOD_COLUMNS if k not in r})
        if hi - lo < 3:
            out.append(r)
            continue
        tw, xw, vw = t[lo:hi], x[lo:hi], v[lo:hi]
        if not (np.isfinite(xw) & np.isfinite(vw)).any():
            out.append(r)
            continue
        vj = max(jam_floor, jam_frac * float(np.nanmax(np.abs(vw))))
        with np.errstate(invalid="ignore"):
            jam = np.abs(vw) <= vj                    # NaN counts as not jammed
        dtw = np.diff(np.append(tw, w.t_end))
        r["v_jam"] = vj
        r["jammed_time"] = float(dtw[jam].sum())
        r["jammed_fraction"] = r["jammed_time"] / (w.t_end - w.t_start)
        # the extension: the fastest outward motion in [kT, (k + 0.6)T], around the force
        # minimum at (k + 1/4)T (not the largest x of the window: a wall that creeps inward
        # before it unjams has its largest x at the window's start)
        s_lo = np.searchsorted(tw, w.period * T, "left")
        s_hi = np.searchsorted(tw, (w.period + 0.6) * T, "right")
        seg = vw[s_lo:s_hi]
        if not np.isfinite(seg).any() or np.nanmax(seg) <= vj:   # no extension above the creep
            out.append(r)
            continue
        ivmax = s_lo + int(np.nanargmax(seg))
        # (b): the largest x between the fastest extension and the start of the contraction
        neg = np.nonzero(vw[ivmax:] < -vj)[0]
        i_end = ivmax + int(neg[0]) if len(neg) else len(vw) - 1
        ib = ivmax + int(np.nanargmax(xw[ivmax: i_end + 1]))
        before = np.nonzero(jam[: ivmax + 1])[0]
        ia = int(before[-1]) if len(before) else None
        # (c): the contraction may run past the window's end (a tall pile's wall comes back
        # slowly), so it is followed on for C_OVERRUN periods, half-way to the next minimum
        ic = None
        ext = min(len(t), int(np.searchsorted(t, w.t_end + C_OVERRUN * T, "right"))) - lo
        if ib < ext - 1:
            vc = v[lo + ib: lo + ext]
            ivmin = ib + int(np.nanargmin(vc))
            with np.errstate(invalid="ignore"):
                after = np.nonzero(np.abs(v[lo + ivmin: lo + ext]) <= vj)[0]
            ic = ivmin + int(after[0]) if len(after) else None
        g = lo   # offset into the run arrays
        r.update(t_b=tw[ib], x_b=xw[ib], f3=_smooth_at(t, fg, g + ib, half), phi_b=phi[g + ib],
                 lag_fmin=tw[ib] - (w.period + 0.25) * T)
        if ia is not None:
            i1 = ia + _smooth_argmin(t, fg, g + ia, g + ib, half)
            r.update(t_1=tw[i1], x_1=xw[i1], f1=_smooth_at(t, fg, g + i1, half))
            r.update(t_a=tw[ia], x_j=xw[ia], f_a=_smooth_at(t, fg, g + ia, half), phi_a=phi[g + ia],
                     dx_max=xw[ib] - xw[ia], dt_r=tw[ib] - tw[ia],
                     v_max_active=float(vw[ia: ib + 1].max()),
                     dphi_active=phi[g + ib] - phi[g + ia])
        if ic is not None:
            r.update(t_c=t[g + ic], x_j_next=x[g + ic], f2=_smooth_at(t, fg, g + ic, half),
                     phase_c=(t[g + ic] - (w.period + 0.25) * T) / T,
                     phi_c=phi[g + ic], v_max=float(-v[g + ib: g + ic + 1].min()),
                     dphi_passive=phi[g + ic] - phi[g + ib])
        if ia is not None and ic is not None:
            r["compaction"] = xw[ia] - x[g + ic]
        if ia is not None and f is not None:
            fa = f[lo: lo + ia + 1]      # the unloading while f > fmin + 0.3 (fmax − fmin),
            with np.errstate(invalid="ignore"):   # clear of the unjamming's onset
                m = jam[: ia + 1] & (fa >= np.nanmin(f) + 0.3 * fspan)
            if m.sum() >= 3 and np.ptp(fa[m]) > 0.1 * fspan:
                slope = np.polyfit(fa[m], xw[: ia + 1][m], 1)[0]
                r["elastic"] = abs(float(slope)) * fspan
        out.append(r)
    return pd.DataFrame(out, columns=list(PERIOD_COLUMNS))


def label_states(ts: pd.DataFrame, periods: pd.DataFrame) -> pd.Series:
    """Per sample: 'jammed', 'active' (a→b), 'passive' (b→c) or 'transient'/'unknown'.

    The jammed state is everything outside (a, c) in a window; the transient windows and
    samples outside every window are 'transient' / 'unknown'."""
    t = ts["t"].to_numpy(float)
    lab = np.full(len(t), "unknown", dtype=object)
    for _, p in periods.iterrows():
        lab[(t >= p.t_start) & (t < p.t_end)] = "transient" if p.transient else "jammed"
    for _, p in periods[~periods["transient"].astype(bool)].iterrows():
        if np.isfinite(p.t_a) and np.isfinite(p.t_b):
            lab[(t > p.t_a) & (t <= p.t_b)] = "active"
        if np.isfinite(p.t_b) and np.isfinite(p.t_c):     # (c) may lie in the next window
            lab[(t > p.t_b) & (t < p.t_c)] = "passive"
    return pd.Series(lab, index=ts.index, name="state")


def run_summary(periods: pd.DataFrame) -> dict:
    """Means over the non-transient periods of one run (NaNs skipped), plus counts."""
    p = periods[~periods["transient"].astype(bool)]
    cols = ["dx_max", "dt_r", "lag_fmin", "phase_c", "compaction", "v_max", "v_max_active", "f1", "f2", "f3", "f_a",
            "dphi_active", "dphi_passive", "jammed_fraction", "elastic"]
    res = {c: float(p[c].mean()) if p[c].notna().any() else float("nan") for c in cols}
    res["n_periods"] = int(len(p))
    res["n_jammed_periods"] = int((p["jammed_time"] > 0).sum())
    return res


CREEP_T_MIN = 0.3     # s, the jammed wall's creep is measured after this time


def solver_quality(ts: pd.DataFrame, periods: pd.DataFrame, t_min: float = CREEP_T_MIN) -> dict:
    """What the numerics leave in a run: `creep`, the median |v| of D while jammed
    (label_states) after t_min; `max_overlap`, the largest overlap of the run; `error_median`,
    `error_max`, the natural-map error of the steps (NaN without an `error` column); `nlgs_sweeps`,
    the mean NLGS sweeps per step and `nlgs_sweeps_total` their sum (an engine's work, load-free)."""
    st = label_states(ts, periods).to_numpy()
    jam = (st == "jammed") & (ts["t"].to_numpy(float) > t_min)
    v = np.abs(ts["v"].to_numpy(float))[jam]
    nan = float("nan")
    out = {"creep": float(np.median(v)) if len(v) else nan}

    def col(c, fn):
        if c not in ts or not ts[c].notna().any():
            return nan
        return float(fn(ts[c].to_numpy(float)[1:] if len(ts) > 1 else ts[c].to_numpy(float)))
    out["max_overlap"] = col("max_overlap", np.nanmax)
    out["error_median"] = col("error", np.nanmedian)
    out["error_max"] = col("error", np.nanmax)
    out["nlgs_sweeps"] = col("iterations", np.nanmean)
    out["nlgs_sweeps_total"] = col("iterations", np.nansum)
    return out


# ----------------------------------------------------------------------------- ensembles
def ensemble_mean(tables, columns, t_grid=None) -> pd.DataFrame:
    """Mean, standard deviation, standard error and count over runs on a common time grid.

    tables: timeseries of runs of the same parameters (different seeds); t_grid defaults to
    the first table's t clipped to the shortest run. Each run is linearly interpolated onto
    the grid. Columns: t, then <c>_mean, <c>_std, <c>_sem for c in columns, and n."""
    tables = list(tables)
    if not tables:
        raise ValueError("ensemble_mean needs at least one table")
    if t_grid is None:
        t_end = min(float(tb["t"].iloc[-1]) for tb in tables)
        t0 = tables[0]["t"].to_numpy(float)
        t_grid = t0[t0 <= t_end + 1e-12]
    t_grid = np.asarray(t_grid, float)
    out = {"t": t_grid}
    n = len(tables)
    for c in columns:   # NaN (e.g. the forces at t = 0) stay NaN, without warnings
        stack = np.vstack([np.interp(t_grid, tb["t"].to_numpy(float), tb[c].to_numpy(float))
                           for tb in tables])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            out[f"{c}_mean"] = np.nanmean(stack, axis=0)
            sd = np.nanstd(stack, axis=0, ddof=1) if n > 1 else np.zeros(len(t_grid))
        out[f"{c}_std"] = sd
        out[f"{c}_sem"] = sd / math.sqrt(n)
    out["n"] = np.full(len(t_grid), n)
    return pd.DataFrame(out)


def mean_interval(values, conf: float = 0.95) -> dict:
    """Mean of independent values with its Student-t confidence interval."""
    from scipy import stats
    a = np.asarray(values, float)
    a = a[np.isfinite(a)]
    n = len(a)
    if n == 0:
        return {"mean": float("nan"), "lo": float("nan"), "hi": float("nan"), "n": 0}
    m = float(a.mean())
    if n == 1:
        return {"mean": m, "lo": float("nan"), "hi": float("nan"), "n": 1}
    h = float(stats.t.ppf(0.5 + conf / 2, n - 1) * a.std(ddof=1) / math.sqrt(n))
    return {"mean": m, "lo": m - h, "hi": m + h, "n": n}


def median_interval(values, groups, conf: float = 0.95, n_boot: int = 2000, seed: int = 0) -> dict:
    """Median of values that come in correlated groups (periods of one packing), with a cluster
    bootstrap interval: the groups are resampled with replacement, the median taken over all
    the values of the resample; the interval is the (1 ± conf)/2 quantiles of those medians.
    NaN values are dropped. {'value', 'lo', 'hi', 'n' values, 'groups'}."""
    a = np.asarray(values, float)
    g = np.asarray(groups)
    ok = np.isfinite(a)
    a, g = a[ok], g[ok]
    names = list(dict.fromkeys(g.tolist()))
    nan = float("nan")
    if not len(a):
        return {"value": nan, "lo": nan, "hi": nan, "n": 0, "groups": 0}
    out = {"value": float(np.median(a)), "lo": nan, "hi": nan, "n": int(len(a)),
           "groups": len(names)}
    if len(names) < 2:
        return out
    parts = [a[g == k] for k in names]
    rng = np.random.default_rng(seed)
    meds = np.array([np.median(np.concatenate([parts[i] for i in
                                               rng.integers(0, len(parts), len(parts))]))
                     for _ in range(n_boot)])
    out["lo"], out["hi"] = (float(np.quantile(meds, q)) for q in ((1 - conf) / 2, (1 + conf) / 2))
    return out


# ----------------------------------------------------------------------------- inertia, compaction
def inertia_number(ts: pd.DataFrame, total_mass: float, box_width: float,
                   pressure: str = "mean") -> pd.Series:
    """I = |ε̇| √(m/p) (the paper's eq. 3): ε̇ = ẋ / L with L = box_width + x the current box
    width [1/s], m the grains' total mass [kg per metre of thickness], p the mean pressure [Pa].

    pressure="mean" (default) takes p as the time average of the run's `p` column, the
    paper's "average pressure"; pressure="instant" uses p(t), which falls to the hydrostatic
    level (≈ 1e3 Pa) in the active state and makes I several times larger there. Samples
    with p ≤ 0 give NaN."""
    L = box_width + ts["x"].to_numpy(float)
    p = ts["p"].to_numpy(float)
    p = np.where(p > 0, p, np.nan)
    if pressure == "mean":
        p = np.full(len(p), np.nanmean(p))
    elif pressure != "instant":
        raise ValueError(f"pressure must be 'mean' or 'instant', got {pressure!r}")
    with np.errstate(invalid="ignore", divide="ignore"):
        I = np.abs(ts["v"].to_numpy(float)) / L * np.sqrt(total_mass / p)
    return pd.Series(I, index=ts.index, name="I")


def compaction_start(nu: float, t_skip: float = T_SKIP) -> float:
    """t0 = the first whole period end at or after max(T, t_skip): the reference instant of ρ0
    (the paper's "end of the first period"; later at high ν, where the initial contraction
    outlasts a period)."""
    T = 1.0 / nu
    return math.ceil(max(T, t_skip) / T - 1e-9) * T


def compaction(ts: pd.DataFrame, nu: float, t_skip: float = T_SKIP) -> dict:
    """Solid-fraction history of one run.

    phi0: φ at t = 0; rho0: φ at t0 = compaction_start(ν); eta: the compaction rate
    (1/ρ0) dφ/dt, the least-squares slope of φ(t) over the whole periods in [t0, end] [1/s];
    dphi_initial = ρ0 − φ(0); n_cycles in the window. eta is NaN with fewer than one period."""
    t = ts["t"].to_numpy(float)
    phi = ts["phi"].to_numpy(float)
    T = 1.0 / nu
    t0 = compaction_start(nu, t_skip)
    n_cyc = max(0, int(math.floor((t[-1] - t0) / T + 1e-9)))
    rho0 = float(np.interp(t0, t, phi)) if t0 <= t[-1] + 1e-12 else float("nan")
    eta = float("nan")
    if n_cyc >= 1:
        m = (t >= t0 - 1e-12) & (t <= t0 + n_cyc * T + 1e-12)
        slope = np.polyfit(t[m], phi[m], 1)[0]
        eta = float(slope / rho0)
    return {"phi0": float(phi[0]), "rho0": rho0, "t0": t0, "eta": eta,
            "dphi_initial": rho0 - float(phi[0]), "n_cycles": n_cyc,
            "phi_end": float(phi[-1])}
