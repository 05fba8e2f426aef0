"""The paper's model of the wall (figs 9–12) and its three forces f1, f2, f3, as a study's
summary, report section and figures.

summary.json's `model` (summarize_model): at the baseline, every measure of model.fit_period as
the median over the periods of every packing with a 95 % cluster-bootstrap interval (packings
resampled), k, k' likewise, and whether the medians of x, v and f_g meet the target.
summary.json's `forces` (summarize_forces): f1, f2, f3 at the baseline, f2/fmax and f3/(m g),
and the exponents of each force in fmax (the fmax sweep), g (the g sweep) and ν (the ν sweep),
each a power law fitted on the runs with its 95 % interval.
"""
from __future__ import annotations

import math

import numpy as np

from ..analysis import cycle, model, scaling
from .results import in_sweep

TARGET = 0.25     # median rms / scale the model should reach (issue 22)
MEASURES = [      # (periods column, what, figure)
    ("rms_x", "x(t) over t_1 → t_c, k and k' fitted (the paper's model)", "10"),
    ("rms_x_active", "x(t), active branch t_1 → t_b", "10"),
    ("rms_x_passive", "x(t), passive branch t_b → t_c, k' fitted", "10"),
    ("rms_x_paper", "x(t) over t_1 → t_c, passive line of eq. (para) (k' cancels)", "10"),
    ("rms_x_passive_paper", "x(t), passive branch of eq. (para)", "10"),
    ("rms_v", "v(t) / v span, t_1 → t_c", "11, 12"),
    ("rms_fg", "f_g(t) of the model wall / f_g span", "11"),
    ("rms_fg_x", "the law f_g(x) on the data's x / f_g span", "9"),
    ("rms_x_active_lo", "active closed form (e^{ks} to first order) against the ODE", "10"),
    ("rms_x_passive_analytic", "passive closed form against the ODE", "10"),
]
HEADLINE = ("rms_x", "rms_v", "rms_fg")


def baseline_periods(res, base):
    keys = res.select(**base)["key"]
    per = res.periods
    if per.empty:
        return per
    return per[per["key"].isin(keys) & ~per["transient"].astype(bool)]


def summarize_model(res, base) -> dict:
    """summary.json's `model` (see the module's doc)."""
    per = baseline_periods(res, base)
    out = {"target": TARGET, "scale": {"x": "Δx_max of the period", "v": "max v − min v over "
           "t_1 → t_c", "f_g": "max f_g − min f_g over t_1 → t_c"}}
    if per.empty or "rms_x" not in per:
        return out
    for c, _, _ in MEASURES:
        out[c] = cycle.median_interval(per[c], per["key"])
    for c in ("k", "k_u", "k_prime", "k_prime_paper", "transient_time", "transient_share"):
        out[c] = cycle.median_interval(per[c], per["key"])
    out["met"] = {c: bool(out[c]["value"] <= TARGET) if math.isfinite(out[c]["value"]) else False
                  for c in HEADLINE}
    out["fitted_periods"] = int(per["rms_x"].notna().sum())
    out["periods"] = int(len(per))
    out["k_at_bound"] = int(per["k_at_bound"].fillna(False).astype(bool).sum())
    out["kp_at_bound"] = int(per["kp_at_bound"].fillna(False).astype(bool).sum())
    g = per.groupby("key")["k"]           # the paper: k, k' nearly constant over periods
    cv = (g.std() / g.mean().abs()).dropna()
    out["k_cv_over_periods"] = float(cv.mean()) if len(cv) else float("nan")
    g = per.groupby("key")["k_prime"]
    cv = (g.std() / g.mean().abs()).dropna()
    out["k_prime_cv_over_periods"] = float(cv.mean()) if len(cv) else float("nan")
    return out


def paper_rows(m: dict) -> dict:
    """The model's entries of the 'Paper against ours' table: {key: {value, interval, n}}."""
    out = {}
    for key, c in (("model_rms_over_dx", "rms_x"), ("model_rms_v", "rms_v"), ("k", "k"),
                   ("k_prime", "k_prime")):
        e = m.get(c)
        if e:
            out[key] = {"value": e["value"], "interval": [e["lo"], e["hi"]], "n": e["n"]}
    if "k" in out:
        out["k"]["cv_over_periods"] = m.get("k_cv_over_periods")
        out["k_prime"]["cv_over_periods"] = m.get("k_prime_cv_over_periods")
    return out


def _exp(sweep, var, col):
    f = scaling.power_law(sweep[var], sweep[col])
    return {"value": f["exponent"], "interval": list(f["exponent_ci"]), "n": f["n"], "r2": f["r2"]}


def summarize_forces(res, base, nu_range=(0.0, math.inf)) -> dict:
    """summary.json's `forces` (see the module's doc)."""
    r = res.runs
    b = res.select(**base)
    out = {}
    for c in ("f1", "f2", "f3", "f2_over_fmax", "f3_over_mg", "f1_over_mg", "f_a"):
        if c in b:
            mi = cycle.mean_interval(b[c])
            out[c] = {"value": mi["mean"], "interval": [mi["lo"], mi["hi"]], "n": mi["n"]}
    sweeps = {"fmax": in_sweep(r, "fmax"), "g": in_sweep(r, "g")}
    nu = in_sweep(r, "nu")
    sweeps["nu"] = nu[(nu["nu"] >= nu_range[0] - 1e-9) & (nu["nu"] <= nu_range[1] + 1e-9)]
    out["exponents"] = {f: {var: _exp(sw, var, f) for var, sw in sweeps.items() if len(sw)}
                        for f in ("f1", "f2", "f3")}
    # per point of the fmax and g sweeps: f2/fmax, f3/(m g) and where in the drive's rise the
    # wall re-jams (f2 ∝ fmax needs a fixed phase)
    out["by_point"] = {}
    for var in ("fmax", "g"):
        out["by_point"][var] = []
        for val, grp in sweeps[var].groupby(var, sort=True):
            e = {var: float(val)}
            for c in ("f2_over_fmax", "phase_c", "f3_over_mg"):
                if c in grp:
                    mi = cycle.mean_interval(grp[c])
                    e[c] = {"value": mi["mean"], "interval": [mi["lo"], mi["hi"]], "n": mi["n"]}
            out["by_point"][var].append(e)
    out["paper"] = {"f2": {"fmax": 1.0}, "f3": {"fmax": 0.0, "g": 1.0}, "f1": "≈ 0 for fmin = 0"}
    return out


# ----------------------------------------------------------------------------- report
def _ok(x):
    return isinstance(x, (int, float)) and math.isfinite(x)


def _mi(e, spec=".3g", scale=1.0):
    if not e or not _ok(e.get("value")):
        return "–"
    s = format(scale * e["value"], spec)
    lo, hi = e.get("lo"), e.get("hi")
    if lo is None and "interval" in e:
        lo, hi = e["interval"]
    if _ok(lo) and _ok(hi):
        s += f" [{format(scale * lo, spec)}, {format(scale * hi, spec)}]"
    return s


def model_lines(m: dict) -> list:
    """The report's model section (m: summarize_model's dict, NaN as None)."""
    if "rms_x" not in m:
        return ["No baseline period could be fitted.", ""]
    L = ["Each branch is solved from the simulated state at its start: the active one from the "
         "end of the unjamming transient t_1 (f_g's minimum after unjamming) to the largest "
         "extension t_b, the passive one from t_b to re-jamming t_c; k (and k') minimise the rms "
         "of x_model − x over the branch. Median over "
         f"{m['fitted_periods']} fitted periods (of {m['periods']}) of "
         f"{m['rms_x'].get('groups')} packings at the baseline, 95 % interval by resampling the "
         f"packings; target {m['target']:g}.", "",
         "| measure | fig | median [95 %] |", "|---|---|---|"]
    for c, what, fig in MEASURES:
        L.append(f"| {what} | {fig} | {_mi(m.get(c))} |")
    L += ["", f"k Δx_max = {_mi(m.get('k_u'))}, k = {_mi(m.get('k'))} /m, k' = "
          f"{_mi(m.get('k_prime'))} /m (eq. para's line would give k' = "
          f"{_mi(m.get('k_prime_paper'))} /m); spread of k over a packing's periods "
          f"{_pct(m.get('k_cv_over_periods'))}, of k' {_pct(m.get('k_prime_cv_over_periods'))}. "
          f"Unjamming transient: {_mi(m.get('transient_time'), scale=1e3)} ms, "
          f"{_mi(m.get('transient_share'))} of Δx_max. k on its bound in {m.get('k_at_bound')} "
          f"periods, k' in {m.get('kp_at_bound')}.", ""]
    met = [c for c in HEADLINE if m["met"].get(c)]
    miss = [c for c in HEADLINE if not m["met"].get(c)]
    L.append("Target met for " + (", ".join(met) or "none") + ("" if not miss else
             "; missed for " + ", ".join(miss)) + ".")
    L.append("")
    return L


def _pct(x):
    return f"{100 * x:.0f} %" if _ok(x) else "–"


def forces_lines(f: dict) -> list:
    """The report's section on f1, f2, f3 (f: summarize_forces's dict, NaN as None)."""
    L = ["f1 is f_g at the end of the unjamming transient, f2 at re-jamming (c), f3 at the "
         "largest extension (b) (studies/analysis/cycle.py, period_table). Power laws over the "
         "runs of each sweep, 95 % intervals.", "",
         "| force | at the baseline [N] | exponent in fmax | in g | in ν | paper |",
         "|---|---|---|---|---|---|"]
    paper = {"f1": "≈ 0 (fmin = 0); depends on fmin and mg", "f2": "∝ fmax",
             "f3": "independent of fmax, ∝ mg"}
    ex = f.get("exponents", {})
    for c in ("f1", "f2", "f3"):
        e = ex.get(c, {})
        L.append(f"| {c} | {_mi(f.get(c))} | {_mi(e.get('fmax'), '.2f')} | "
                 f"{_mi(e.get('g'), '.2f')} | {_mi(e.get('nu'), '.2f')} | {paper[c]} |")
    L += ["", f"At the baseline f2/fmax = {_mi(f.get('f2_over_fmax'))}, f3/(m g) = "
          f"{_mi(f.get('f3_over_mg'))}, f1/(m g) = {_mi(f.get('f1_over_mg'))}.", ""]
    L += verdicts(ex)
    for var, unit in (("fmax", "N"), ("g", "m/s²")):
        pts = (f.get("by_point") or {}).get(var) or []
        if not pts:
            continue
        L += [f"Per {var} (mean [95 %] over the packings): f2/fmax, the phase of re-jamming (c) "
              "after the force minimum [periods], f3/(m g):", "",
              f"| {var} [{unit}] | f2 / fmax | phase of (c) | f3 / (m g) |", "|---|---|---|---|"]
        L += [f"| {e[var]:g} | {_mi(e.get('f2_over_fmax'))} | {_mi(e.get('phase_c'))} | "
              f"{_mi(e.get('f3_over_mg'))} |" for e in pts]
        L.append("")
    return L


def _verdict(e, want):
    if not e or not _ok(e.get("value")) or not all(_ok(v) for v in e.get("interval", [])):
        return None
    lo, hi = e["interval"]
    return lo <= want <= hi


def verdicts(ex) -> list:
    """One sentence per claim of the paper's about f2 and f3."""
    out = []
    for f, var, want, claim in (("f2", "fmax", 1.0, "f2 ∝ fmax"),
                                ("f3", "fmax", 0.0, "f3 independent of fmax"),
                                ("f3", "g", 1.0, "f3 ∝ mg (in g)")):
        e = ex.get(f, {}).get(var)
        v = _verdict(e, want)
        if v is None:
            continue
        word = "holds" if v else "is not what we see"
        out.append(f"- {claim}: exponent {_mi(e, '.2f')}, the interval "
                   f"{'includes' if v else 'excludes'} {want:g}: the claim {word}.")
    return out + ([""] if out else [])


# ----------------------------------------------------------------------------- figures
def _period(res, base):
    """(run row, period row) of the figures: of every fitted baseline period, the one whose
    rms(x_model − x)/Δx_max is closest to their median (a typical fit; the paper shows one
    period)."""
    per = baseline_periods(res, base).dropna(subset=["k", "k_prime", "rms_x"])
    if per.empty:
        raise LookupError("no baseline period with a fitted model")
    p = per.loc[(per["rms_x"] - per["rms_x"].median()).abs().idxmin()]
    row = res.runs[res.runs["key"] == p["key"]].iloc[0]
    return row, p


def _curves(res, base):
    row, p = _period(res, base)
    c = model.model_curves(res.ts(row["key"]), p, p, row["wall_mass"], row["nu"],
                           row["fmax_applied"], row["fmin_applied"])
    return row, p, c


def plot_model(res, ax, base, kind):
    """Figs 9–12 on one period: data (full line), model (dashed: active, passive with k'
    fitted; dotted: eq. para's passive line; fig 10 also the closed forms).
    kind: 'fg_x' (9), 'x_t' (10), 'fg_v' (11), 'v_x' (12)."""
    row, p, c = _curves(res, base)
    get = {"fg_x": (1, 3, 1e3, 1e-3, "x [mm]", "f_g [kN]"),
           "x_t": (0, 1, 1.0, 1e3, "t [s]", "x [mm]"),
           "fg_v": (2, 3, 1e3, 1e-3, "v [mm/s]", "f_g [kN]"),
           "v_x": (1, 2, 1e3, 1e3, "x [mm]", "v [mm/s]")}[kind]
    i, j, sx, sy = get[:4]
    d = c["data"]
    ax.plot(sx * d[i], sy * d[j], "C0", lw=1, label="simulation")
    if kind == "fg_x":     # the law itself, on the branches' ranges of x
        xs = np.linspace(p["x_j"], p["x_b"], 100)
        ax.plot(1e3 * xs, 1e-3 * model.fg_active(xs, p["x_j"], p["f1"], p["f3"], p["k"],
                                                 p["dx_max"]), "k--", lw=1.2,
                label=f"active, k Δx_max = {p['k_u']:.2f}")
        for K, st, lab in ((p["f3"] * p["k_prime"], "-.", f"passive, k' = {p['k_prime']:.3g} /m"),
                           (p["K_paper"], ":", "passive, eq. (para)")):
            x2 = p["x_b"] - (p["f2"] - p["f3"]) / K
            xs = np.linspace(p["x_b"], x2, 50)
            ax.plot(1e3 * xs, 1e-3 * model.fg_passive(xs, p["x_b"], p["f3"], K), "k" + st,
                    lw=1.0, label=lab)
        for name, xv in (("f1", p["x_1"]), ("f2", p["x_j_next"]), ("f3", p["x_b"])):
            ax.plot(1e3 * xv, 1e-3 * p[name], "ko", ms=3)
            ax.annotate(name, (1e3 * xv, 1e-3 * p[name]), textcoords="offset points",
                        xytext=(4, 4), fontsize=8)
    else:
        for tag, st, lab in (("active", "k--", "model, active"), ("passive", "k-.", "model, passive (k' fitted)"),
                             ("passive_paper", "k:", "model, passive (eq. para)")):
            ax.plot(sx * c[tag][i], sy * c[tag][j], st, lw=1.2, label=lab)
        if kind == "x_t":
            ax.plot(c["active_lo"][0], 1e3 * c["active_lo"][1], color="C3", ls=":", lw=1,
                    label="active, e^{ks} to first order")
            ax.plot(c["passive_analytic"][0], 1e3 * c["passive_analytic"][1], color="C2",
                    ls=(0, (1, 3)), lw=1.5, label="passive, closed form (no jam)")
            ax.axvspan(p["t_a"], p["t_1"], color="0.85", lw=0, label="unjamming transient")
            lo, hi = 1e3 * min(d[1].min(), p["x_j"]), 1e3 * max(d[1].max(), p["x_b"])
            ax.set_ylim(lo - 0.3 * (hi - lo), hi + 0.3 * (hi - lo))
    ax.set_xlabel(get[4])
    ax.set_ylabel(get[5])
    ax.set_title(f"seed {int(row['seed'])}, period {int(p['period'])}: rms x / Δx_max "
                 f"{p['rms_x']:.2f} (eq. para {p['rms_x_paper']:.2f})", fontsize=8)
    ax.legend(fontsize=6)
    return ax


def plot_fit_per_period(res, ax, base):
    """The model's rms(x_model − x)/Δx_max of every fitted baseline period, per branch, one
    column per measure, packings in colours; the target as a line."""
    per = baseline_periods(res, base)
    cols = [("rms_x", "whole"), ("rms_x_active", "active"), ("rms_x_passive", "passive"),
            ("rms_x_paper", "whole, eq. para"), ("rms_x_passive_paper", "passive, eq. para"),
            ("rms_v", "v"), ("rms_fg", "f_g")]
    keys = list(dict.fromkeys(per["key"]))
    for i, (c, _) in enumerate(cols):
        for j, k in enumerate(keys):
            y = per[per["key"] == k][c].dropna()
            ax.plot(i + 0.5 * (j / max(len(keys) - 1, 1) - 0.5) + 0 * y, y, "o", ms=3,
                    color=f"C{j % 10}", alpha=0.8, label=f"seed {k.split('-s')[-1].split('-')[0]}" if i == 0 else None)
        med = per[c].median()
        ax.plot([i - 0.35, i + 0.35], [med, med], "k-", lw=2)
    ax.axhline(TARGET, color="C3", ls="--", lw=1, label=f"target {TARGET:g}")
    ax.set_xticks(range(len(cols)), [n for _, n in cols], rotation=20, fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("rms(model − data) / scale, per period")
    ax.legend(fontsize=6, ncol=2)
    return ax


def plot_forces(res, axs, f, nu_range=(0.0, math.inf)):
    """f2/fmax (top) and f3/(m g) (bottom) per run against fmax, g and ν, per-point means."""
    r = res.runs
    sweeps = [("fmax", "fmax [N]"), ("g", "g [m/s²]"), ("nu", "ν [Hz]")]
    for row_i, (col, lab, fname) in enumerate((("f2_over_fmax", "f2 / fmax", "f2"),
                                               ("f3_over_mg", "f3 / (m g)", "f3"))):
        for j, (sw, xl) in enumerate(sweeps):
            ax = axs[row_i][j]
            s = in_sweep(r, sw)
            if sw == "nu":
                s = s[(s["nu"] >= nu_range[0] - 1e-9) & (s["nu"] <= nu_range[1] + 1e-9)]
            ax.plot(s[sw], s[col], ".", color="0.6", ms=3)
            m = s.groupby(sw)[col].agg(["mean", "sem"])
            ax.errorbar(m.index, m["mean"], yerr=1.96 * m["sem"].fillna(0), fmt="o", color="C0",
                        ms=4, capsize=2)
            e = f.get("exponents", {}).get(fname, {}).get(sw)
            if e and _ok(e.get("value")):
                ax.set_title(f"{fname} ∝ {sw}^{_mi(e, '.2f')}", fontsize=8)
            ax.set_xscale("log")
            ax.set_xlabel(xl)
            ax.set_ylabel(lab)
    return axs


def figure_plan(res, summ, cfg) -> list:
    """[(name, builder, size)] of the model's and the forces' figures."""
    base = cfg.get("baseline", {"nu": 5.0, "fmax": 2.0e4, "g": 9.81})
    fr = tuple(cfg.get("nu_fit_range", [0.0, math.inf]))
    one = lambda fn, *a: (lambda fig: fn(res, fig.add_subplot(111), base, *a))
    return [("fig09_model_fg_x", one(plot_model, "fg_x"), (6, 4)),
            ("fig10_model_x_t", one(plot_model, "x_t"), (6, 4.5)),
            ("fig11_model_fg_v", one(plot_model, "fg_v"), (6, 4)),
            ("fig12_model_phase", one(plot_model, "v_x"), (6, 4)),
            ("fig10b_model_fit_per_period", one(plot_fit_per_period), (7, 4)),
            ("forces_scaling", lambda fig: plot_forces(res, fig.subplots(2, 3), summ.get("forces", {}), fr),
             (11, 6))]
