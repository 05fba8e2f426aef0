"""The long-time compaction study's outputs (issue 13): per run φ(n), x_j(n), the jammed
fraction per period and the force-chain anisotropy over time; per ν the ensemble intervals of
both compaction laws (studies/analysis/compaction_laws.py), which one AIC prefers, and ν_c from
η over the first second (the paper's measure) against η over the whole run.

summary.json's `longtime` key (outputs):
    nu_c_long, nu_c_short              form 1's ν_c [Hz] from η_long / η_short, {value, lo, hi}
    nu_c_long_form2, nu_c_short_form2  the same with form 2
    laws       per ν: {nu, log: {rho_f, drho, B, tau}, kww: {rho_inf, rho_0, tau, beta},
               preferred, delta_aic_log_minus_kww, runs_preferring, ensemble_mean_fit}, each
               parameter {value, lo, hi, n}: Student t over the packings' fits (τ, B on their
               logarithm); τ in periods; ensemble_mean_fit: both laws on the mean φ(n)
    eta        per ν: η_short and η_long [1/s], mean [95 %] over the packings
    target     the long runs' ν_c half-width against the study's target
    phi_rising runs whose φ(n) ends above where the fit starts, of all
Tables: tables/longtime_runs.csv (one row per run: every fitted parameter, AIC, η),
longtime_periods.csv (per run and period: φ(n), x_j, Δx_max, jammed fraction),
longtime_anisotropy.csv (per run and snapshot: Σfn nx²/Σfn ny², contacts).
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..analysis import compaction_laws as cl
from ..views.snapshots import SnapshotError, load_frames
from .figures import force_anisotropy
from .section import Kind, Section, clean


def _short(nu, cfg):
    return max(float(cfg.get("short_duration", 1.0)), float(cfg.get("short_periods", 4)) / nu)


def _flat(prefix, d, names):
    return {f"{prefix}_{k}": d[k] for k in names} | {
        f"{prefix}_aic": d["aic"], f"{prefix}_rss": d["rss"], f"{prefix}_at_bound": d["at_bound"]}


def histories(res, cfg: dict):
    """(runs, periods, anisotropy, fits): one row per run with its fits, φ(n) with the
    period table's x_j / Δx_max / jammed fraction, the anisotropy per snapshot, and the fit
    dicts by key."""
    rows, pers, anis, fits = [], [], [], {}
    for _, r in res.runs.sort_values(["nu", "seed"]).iterrows():
        key, nu, d = r["key"], float(r["nu"]), res.run_dirs[r["key"]]
        ts = pd.read_csv(d / "timeseries.csv", usecols=["t", "phi"])
        f = cl.fit_run(ts, nu, _short(nu, cfg))
        fits[key] = f
        rows.append({"key": key, "nu": nu, "seed": int(r["seed"]), "duration": r["duration"],
                     "n_periods": f["n_periods"], "phi_rise": f["phi_rise"],
                     "eta_short": f["eta_short"], "eta_long": f["eta_long"],
                     "preferred": f["preferred"], **_flat("log", f["log"], cl.LOG_PARAMS + ("drho_B",)),
                     **_flat("kww", f["kww"], cl.KWW_PARAMS)})
        ph = cl.phi_per_period(ts, nu)
        p = res.periods[res.periods["key"] == key][["period", "x_j", "dx_max", "jammed_fraction"]]
        ph = ph.merge(p.rename(columns={"period": "n"}), on="n", how="left")
        ph.insert(0, "seed", int(r["seed"]))
        ph.insert(0, "nu", nu)
        ph.insert(0, "key", key)
        pers.append(ph)
        try:
            fr = load_frames(d)
        except SnapshotError:
            continue
        for i in range(len(fr)):
            c = fr.contacts(i)
            on = np.asarray(c["fn"]) > 0
            anis.append({"key": key, "nu": nu, "seed": int(r["seed"]), "t": float(fr.t[i]),
                         "anisotropy": force_anisotropy(c) if on.any() else float("nan"),
                         "contacts": int(on.sum())})
    return (pd.DataFrame(rows), pd.concat(pers, ignore_index=True) if pers else pd.DataFrame(),
            pd.DataFrame(anis, columns=["key", "nu", "seed", "t", "anisotropy", "contacts"]), fits)


def ensemble_fit(periods: pd.DataFrame, nu: float) -> dict:
    """Both laws fitted to the mean φ(n) over the packings of one ν (up to the shortest run):
    a smoother curve than any one packing's, without an ensemble interval."""
    g = periods[np.isclose(periods["nu"], nu) & (periods["n"] >= cl.first_period(nu))]
    m = _mean_curve(g, "phi")
    out = {"log": cl.fit_log(m["n"], m["phi"]), "kww": cl.fit_kww(m["n"], m["phi"])}
    a, b = out["log"]["aic"], out["kww"]["aic"]
    out["preferred"] = ("log" if a < b else "kww") if math.isfinite(a) and math.isfinite(b) else None
    return out


def summarize(runs: pd.DataFrame, fits: dict, cfg: dict, periods=None) -> dict:
    """The `longtime` entry of summary.json from the per-run table and fit dicts (and, with
    the periods table, the fits of each ν's ensemble-mean φ(n))."""
    laws = [cl.laws_for_nu(nu, [fits[k] for k in g["key"]])
            for nu, g in runs.groupby("nu", sort=True)]
    if periods is not None and len(periods):
        for e in laws:
            e["ensemble_mean_fit"] = ensemble_fit(periods, e["nu"])
    eta = cl.eta_table(runs)
    out = {"laws": laws, "eta": eta.to_dict("records"),
           "intervals": "95 %, Student t over the packings of the per-run fits; tau and B on "
                        "their logarithm (geometric mean); tau in periods",
           "short_window_s": {f"{nu:g}": _short(nu, cfg) for nu in eta["nu"]}}
    for which in ("long", "short"):
        nc = cl.nu_c_from(eta, f"eta_{which}")
        out[f"nu_c_{which}"] = nc["form1"]
        out[f"nu_c_{which}_form2"] = nc["form2"]
    half = float(cfg.get("nu_c_halfwidth_target", 1.0))
    e = out["nu_c_long"]
    hw = 0.5 * (e["hi"] - e["lo"]) if all(map(math.isfinite, (e["lo"], e["hi"]))) else float("nan")
    out["target"] = {"nu_c_long_halfwidth": hw, "target_halfwidth": half,
                     "met": bool(hw <= half) if math.isfinite(hw) else False}
    ok = runs["phi_rise"].notna()
    out["phi_rising"] = {"rising": int((runs["phi_rise"][ok] > 0).sum()), "runs": int(ok.sum())}
    return out


def section(res_all, res, study, summ) -> Section:
    """The long-time kind's outputs: summary.json's `longtime`, tables/longtime_*.csv, the
    figures, the report's section (on the reference engine's runs)."""
    runs, periods, anis, fits = histories(res, study.analysis["longtime"])
    lt = summarize(runs, fits, study.analysis["longtime"], periods)
    return Section("longtime", "Long-time compaction", lt, report_lines(clean(lt)),
                   figure_plan(periods, anis, lt),
                   {"longtime_runs": runs, "longtime_periods": periods,
                    "longtime_anisotropy": anis})


KIND = Kind("longtime", "Long-time compaction", section)


# ----------------------------------------------------------------------------- figures
def _mean_curve(g: pd.DataFrame, col: str) -> pd.DataFrame:
    """Mean of `col` over the runs at each n, up to the shortest run."""
    last = g.groupby("key")["n"].max().min()
    g = g[g["n"] <= last]
    return g.groupby("n", as_index=False)[col].mean()


def plot_phi_n(periods, axs, summ):
    """φ(n) per ν on a log axis: every packing (thin), their mean (black), both laws fitted to
    the mean (dashed: logarithmic, dotted: stretched exponential)."""
    nus = sorted(periods["nu"].unique())
    for ax, nu in zip(axs, nus):
        g = periods[np.isclose(periods["nu"], nu) & (periods["n"] >= cl.first_period(nu))]
        for _, r in g.groupby("key"):
            ax.plot(r["n"], r["phi"], lw=0.6, alpha=0.5)
        m = _mean_curve(g, "phi")
        ax.plot(m["n"], m["phi"], "k-", lw=1.2, label="mean")
        e = next((e for e in summ["laws"] if e["nu"] == nu), {})
        ef = e.get("ensemble_mean_fit") or ensemble_fit(periods, nu)
        lf, kf = ef["log"], ef["kww"]
        if lf["ok"]:
            ax.plot(m["n"], cl.log_law(m["n"], *(lf[k] for k in cl.LOG_PARAMS)), "C3--",
                    label=f"log: B={lf['B']:.2g}, τ={lf['tau']:.2g}")
        if kf["ok"]:
            ax.plot(m["n"], cl.kww_law(m["n"], *(kf[k] for k in cl.KWW_PARAMS)), "C0:",
                    label=f"kww: τ={kf['tau']:.2g}, β={kf['beta']:.2g}")
        ax.set_xscale("log")
        ax.set_title(f"ν = {nu:g} Hz (AIC prefers {e.get('preferred')} over the packings, "
                     f"{ef['preferred']} on the mean)", fontsize=7)
        ax.set_xlabel("periods n")
        ax.set_ylabel("φ(n)")
        ax.legend(fontsize=6)
    for ax in list(axs)[len(nus):]:
        ax.set_axis_off()


def plot_eta_nu(summ, ax):
    """η(ν) over the first second (the paper's measure) and over the whole run, 95 %."""
    e = pd.DataFrame(summ["eta"])
    grid = np.geomspace(e["nu"].min(), e["nu"].max(), 200)
    from ..analysis.scaling import eta_form1
    for which, c, dx in (("short", "C1", 0.97), ("long", "C0", 1.03)):
        y = e[f"eta_{which}"]
        err = np.vstack([y - e[f"eta_{which}_lo"], e[f"eta_{which}_hi"] - y])
        nc = summ[f"nu_c_{which}"]
        ax.errorbar(e["nu"] * dx, y, yerr=err, fmt="o", color=c, capsize=2,
                    label=f"η_{which}: ν_c = {nc['value']:.3g} [{nc['lo']:.3g}, {nc['hi']:.3g}] Hz")
        if math.isfinite(nc["value"]):
            ax.plot(grid, eta_form1(grid, nc["a"], nc["value"]), "-", color=c, lw=0.8)
    ax.axhline(0, color="0.7", lw=0.5)
    ax.set_xscale("log")
    ax.set_xlabel("ν [Hz]")
    ax.set_ylabel("η [1/s]")
    ax.legend(fontsize=7)


def plot_law_params(summ, axs):
    """τ of both laws, B of the logarithmic law and β of the stretched exponential against ν."""
    L = summ["laws"]
    nu = np.array([e["nu"] for e in L])

    def bars(ax, law, k, c, label):
        v = np.array([e[law][k]["value"] for e in L], float)
        lo = np.array([e[law][k]["lo"] for e in L], float)
        hi = np.array([e[law][k]["hi"] for e in L], float)
        err = np.vstack([np.nan_to_num(v - lo), np.nan_to_num(hi - v)])
        ax.errorbar(nu, v, yerr=err, fmt="o-", color=c, capsize=2, label=label)
    bars(axs[0], "log", "tau", "C3", "log law")
    bars(axs[0], "kww", "tau", "C0", "stretched exp.")
    axs[0].set_ylabel("τ [periods]")
    axs[0].set_yscale("log")
    axs[0].legend(fontsize=7)
    bars(axs[1], "log", "B", "C3", "B")
    axs[1].set_ylabel("B (log law)")
    axs[1].set_yscale("log")
    bars(axs[2], "kww", "beta", "C0", "β")
    axs[2].set_ylabel("β (stretched exp.)")
    for ax in axs:
        ax.set_xscale("log")
        ax.set_xlabel("ν [Hz]")


def plot_history(periods, anis, axs):
    """Per ν, means over the packings: x_j(n) − x_j(first), the jammed fraction per period,
    and the force-chain anisotropy Σfn nx²/Σfn ny² of the snapshots against t."""
    for i, nu in enumerate(sorted(periods["nu"].unique())):
        g = periods[np.isclose(periods["nu"], nu) & (periods["n"] >= cl.first_period(nu))]
        c = f"C{i % 10}"
        xj = _mean_curve(g.dropna(subset=["x_j"]), "x_j")
        if len(xj):
            axs[0].plot(xj["n"], 1e3 * (xj["x_j"] - xj["x_j"].iloc[0]), color=c, lw=0.8,
                        label=f"{nu:g} Hz")
        jf = _mean_curve(g.dropna(subset=["jammed_fraction"]), "jammed_fraction")
        axs[1].plot(jf["n"], jf["jammed_fraction"], color=c, lw=0.8)
        a = anis[np.isclose(anis["nu"], nu)].groupby("t", as_index=False)["anisotropy"].mean()
        axs[2].plot(a["t"], a["anisotropy"], "o-", color=c, ms=2, lw=0.8)
    for ax, lab in zip(axs[:2], ("x_j − x_j(first) [mm]", "jammed fraction of the period")):
        ax.set_xscale("log")
        ax.set_xlabel("periods n")
        ax.set_ylabel(lab)
    axs[0].legend(fontsize=6)
    axs[2].set_xlabel("t [s]")
    axs[2].set_ylabel("Σfn·nx² / Σfn·ny²")


def figure_plan(periods, anis, summ) -> list:
    n = len(periods["nu"].unique()) if len(periods) else 0
    cols = min(4, max(n, 1))
    rows = max(1, math.ceil(n / cols))
    return [
        ("lt_phi_n", lambda fig: plot_phi_n(periods, np.ravel(fig.subplots(rows, cols, squeeze=False)),
                                            summ), (3.2 * cols, 2.8 * rows)),
        ("lt_eta_nu", lambda fig: plot_eta_nu(summ, fig.add_subplot(111)), (6, 4)),
        ("lt_law_params", lambda fig: plot_law_params(summ, fig.subplots(1, 3)), (12, 3.6)),
        ("lt_history", lambda fig: plot_history(periods, anis, fig.subplots(1, 3)), (13, 3.8)),
    ]


# ----------------------------------------------------------------------------- report
def _iv(e, spec=".3g"):
    if not e or e.get("value") is None:
        return "–"
    s = f"{e['value']:{spec}}"
    if e.get("lo") is not None and e.get("hi") is not None:
        s += f" [{e['lo']:{spec}}, {e['hi']:{spec}}]"
    return s


def report_lines(s: dict) -> list:
    """The report's section on long-time compaction (s: the cleaned `longtime` entry)."""
    L = [f"Intervals: {s['intervals']}. η_short is the slope over the first "
         + ", ".join(f"{v:.2g} s at {k} Hz" for k, v in s["short_window_s"].items())
         + " (the paper's runs); η_long over the whole run.", "",
         "| ν [Hz] | η_short [1/s] | η_long [1/s] | log: B | log: τ | kww: τ | kww: β "
         "| AIC prefers (runs log/kww; on the mean φ(n)) | ΔAIC log − kww | fits at a bound (log/kww) |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    eta = {e["nu"]: e for e in s["eta"]}
    for e in s["laws"]:
        h = eta.get(e["nu"], {})
        sh = {"value": h.get("eta_short"), "lo": h.get("eta_short_lo"), "hi": h.get("eta_short_hi")}
        lg = {"value": h.get("eta_long"), "lo": h.get("eta_long_lo"), "hi": h.get("eta_long_hi")}
        rp = e["runs_preferring"]
        d = e.get("delta_aic_log_minus_kww")
        L.append(f"| {e['nu']:g} | {_iv(sh)} | {_iv(lg)} | {_iv(e['log']['B'])} | "
                 f"{_iv(e['log']['tau'])} | {_iv(e['kww']['tau'])} | {_iv(e['kww']['beta'])} | "
                 f"{e['preferred']} ({rp['log']}/{rp['kww']}; mean φ(n): "
                 f"{(e.get('ensemble_mean_fit') or {}).get('preferred')}) | {'–' if d is None else f'{d:.1f}'} | "
                 f"{e['log']['n_at_bound']}/{e['kww']['n_at_bound']} of {e['n_runs']} |")
    t = s["target"]
    hw = t["nu_c_long_halfwidth"]
    L += ["", f"- ν_c (form 1) from the long runs: {_iv(s['nu_c_long'])} Hz; from the first "
          f"second: {_iv(s['nu_c_short'])} Hz. Form 2: {_iv(s['nu_c_long_form2'])} Hz (long), "
          f"{_iv(s['nu_c_short_form2'])} Hz (short).",
          f"- Target: the long runs' ν_c within ±{t['target_halfwidth']:g} Hz; its half-width is "
          f"{'–' if hw is None else f'{hw:.2g}'} Hz: {'met' if t['met'] else 'not met'}.",
          f"- φ rises over the run in {s['phi_rising']['rising']} of {s['phi_rising']['runs']} runs.",
          "", "Figures: `lt_phi_n` (φ(n) per ν with both laws fitted to the ensemble mean), "
          "`lt_eta_nu`, `lt_law_params`, `lt_history` (x_j(n), jammed fraction, anisotropy). "
          "Tables: `tables/longtime_runs.csv`, `longtime_periods.csv`, `longtime_anisotropy.csv`.", ""]
    return L
