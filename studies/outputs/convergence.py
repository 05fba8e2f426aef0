"""incore against its own numerics (issue #11): the variants of a convergence study compared at
each ν. Pure functions of the runs table (one row per run; `engine` is the variant's name),
plus the figures and the report section built on them.

Every comparison pairs runs of the same packing (seed) at the same (ν, fmax, g): the dynamics
is chaotic, so a per-packing ratio has a much smaller scatter than the ratio of two ensemble
means. The reference ("finest") is the first variant of the study's `finest` list that ran.

summary.json's `convergence` key (summarize):
    per_nu    per ν: the numerical part of the default's Δx_max, |default − finest| / finest
              (mean over packings of the signed per-packing difference, with its 95 % interval),
              the default's Δx_max, creep, max overlap, error median / max, and each variant's
              cost relative to the default (wall time and NLGS sweeps, same packing)
    variants  per variant and ν: ensemble means [95 %] of every quantity, Δx_max / finest
    targets   Δx_max(60 Hz) / Δx_max(20 Hz) and the creep at 5 Hz of each variant against the
              study's targets
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from ..analysis import cycle
from .figures import log_axes
from .section import Kind, Section, clean

QUANTITIES = {   # column: (label, unit, scale to the unit)
    "dx_max": ("Δx_max", "µm", 1e6), "v_max": ("v_max", "mm/s", 1e3), "eta": ("η", "1/s", 1.0),
    "creep": ("creep of the jammed wall", "mm/s", 1e3),
    "max_overlap": ("largest overlap", "µm", 1e6),
    "error_median": ("natural-map error, median", "", 1.0),
    "error_max": ("natural-map error, max", "", 1.0),
    "nlgs_sweeps": ("NLGS sweeps per step", "", 1.0),
    "wall_s_per_sim_s": ("wall s per simulated s", "s", 1.0),
}
PAIR = ["nu", "fmax", "g", "seed"]


def with_costs(runs: pd.DataFrame) -> pd.DataFrame:
    """The runs table with wall_s_per_sim_s and sweeps_per_sim_s (nlgs_sweeps_total / duration)."""
    r = runs.copy()
    r["wall_s_per_sim_s"] = r["wall_time_s"] / r["duration"]
    r["sweeps_per_sim_s"] = (r["nlgs_sweeps_total"] / r["duration"]) if "nlgs_sweeps_total" in r else np.nan
    return r


def ensemble(runs: pd.DataFrame, columns=None) -> pd.DataFrame:
    """Per (variant, ν): n and, for every quantity, its mean over the packings and 95 % interval
    (columns q, q_lo, q_hi)."""
    r = with_costs(runs)
    cols = [c for c in (columns or list(QUANTITIES) + ["sweeps_per_sim_s"]) if c in r]
    rows = []
    for (v, nu), grp in r.groupby(["engine", "nu"], sort=True):
        row = {"variant": v, "nu": float(nu), "n": int(len(grp))}
        for c in cols:
            mi = cycle.mean_interval(grp[c])
            row[c], row[c + "_lo"], row[c + "_hi"] = mi["mean"], mi["lo"], mi["hi"]
        rows.append(row)
    return pd.DataFrame(rows)


def paired(runs: pd.DataFrame, ref: str, other: str, column: str) -> pd.DataFrame:
    """One row per packing and point run by both: ref's and other's `column` side by side."""
    r = with_costs(runs)
    a = r[r["engine"] == ref].set_index(PAIR)[column].rename("ref")
    b = r[r["engine"] == other].set_index(PAIR)[column].rename("other")
    return pd.concat([a, b], axis=1, join="inner").dropna().reset_index()


def relative(runs: pd.DataFrame, ref: str, other: str, column: str = "dx_max") -> pd.DataFrame:
    """Per ν: other/ref of `column` per packing, mean and 95 % interval (crosscheck.ratios'
    pairing by packing, here across variants whose parameters differ)."""
    p = paired(runs, ref, other, column)
    rows = []
    for nu, grp in p.groupby("nu", sort=True):
        mi = cycle.mean_interval((grp["other"] / grp["ref"]).to_numpy())
        rows.append({"nu": float(nu), "ratio": mi["mean"], "lo": mi["lo"], "hi": mi["hi"],
                     "n": mi["n"]})
    return pd.DataFrame(rows, columns=["nu", "ratio", "lo", "hi", "n"])


def numerical_part(runs: pd.DataFrame, variant: str, ref: str, column: str = "dx_max") -> pd.DataFrame:
    """Per ν: the part of `variant`'s `column` that the refinement `ref` removes: the per-packing
    signed difference (variant − ref)/ref, its mean `signed` with the 95 % interval [lo, hi], and
    `value` = |signed|."""
    q = relative(runs, ref, variant, column)
    out = pd.DataFrame({"nu": q["nu"], "signed": q["ratio"] - 1.0, "lo": q["lo"] - 1.0,
                        "hi": q["hi"] - 1.0, "n": q["n"]})
    out.insert(1, "value", out["signed"].abs())
    return out


def nu_ratio(runs: pd.DataFrame, variant: str, nu_hi: float, nu_lo: float,
             column: str = "dx_max") -> dict:
    """column(nu_hi) / column(nu_lo) of one variant, per packing, mean and 95 % interval."""
    r = runs[runs["engine"] == variant]
    hi = r[np.isclose(r["nu"], nu_hi)].set_index(["fmax", "g", "seed"])[column]
    lo = r[np.isclose(r["nu"], nu_lo)].set_index(["fmax", "g", "seed"])[column]
    q = (hi / lo.reindex(hi.index)).dropna()
    mi = cycle.mean_interval(q.to_numpy())
    return {"value": mi["mean"], "interval": [mi["lo"], mi["hi"]], "n": mi["n"]}


def reference(runs: pd.DataFrame, cfg: dict):
    """The finest variant that ran (the first of cfg['finest'] present), or None."""
    have = set(runs["engine"])
    return next((v for v in cfg.get("finest", []) if v in have and v != cfg.get("default")), None)


def _iv(ens_row, c):
    if ens_row is None:
        return {"value": float("nan"), "interval": [float("nan")] * 2, "n": 0}
    return {"value": ens_row[c], "interval": [ens_row[c + "_lo"], ens_row[c + "_hi"]],
            "n": int(ens_row["n"])}


def _ratio_entry(q: pd.DataFrame, nu) -> dict:
    m = q[np.isclose(q["nu"], nu)]
    if m.empty:
        return {"value": float("nan"), "interval": [float("nan")] * 2, "n": 0}
    r = m.iloc[0]
    return {"value": r["ratio"], "interval": [r["lo"], r["hi"]], "n": int(r["n"])}


def summarize(runs: pd.DataFrame, cfg: dict, variants: dict | None = None) -> dict:
    """summary.json's `convergence` (see the module's docstring)."""
    variants = variants or {}
    default = cfg.get("default", "default")
    fin = reference(runs, cfg)
    ens = ensemble(runs)
    row = lambda v, nu: next((r for _, r in ens[(ens["variant"] == v) & np.isclose(ens["nu"], nu)]
                              .iterrows()), None)
    names = [v for v in dict.fromkeys(runs["engine"])]
    nus = sorted(float(x) for x in runs["nu"].unique())
    out = {"default": default, "finest": fin, "nus": nus,
           "params": {v: variants.get(v, {}).get("params", {}) for v in names}}
    num = numerical_part(runs, default, fin) if fin else None
    costs = {v: {"wall": relative(runs, default, v, "wall_time_s"),
                 "sweeps": relative(runs, default, v, "nlgs_sweeps_total")} for v in names}
    per_nu = []
    for nu in nus:
        e = {"nu": nu}
        if num is not None and np.isclose(num["nu"], nu).any():
            n = num[np.isclose(num["nu"], nu)].iloc[0]
            e["numerical_part"] = {"value": n["value"], "signed": n["signed"],
                                   "interval": [n["lo"], n["hi"]], "n": int(n["n"]),
                                   "reference": fin}
        else:
            e["numerical_part"] = {"value": float("nan"), "signed": float("nan"),
                                   "interval": [float("nan")] * 2, "n": 0, "reference": fin}
        d = row(default, nu)
        for c in ("dx_max", "creep", "max_overlap", "error_median", "error_max", "nlgs_sweeps"):
            e[c] = _iv(d, c)
        e["cost"] = {v: {"wall": _ratio_entry(costs[v]["wall"], nu)["value"],
                         "sweeps": _ratio_entry(costs[v]["sweeps"], nu)["value"]} for v in names}
        per_nu.append(e)
    out["per_nu"] = per_nu
    vs = {}
    for v in names:
        rel = relative(runs, fin, v) if fin else pd.DataFrame(columns=["nu", "ratio", "lo", "hi", "n"])
        vs[v] = [{"nu": nu, **{c: _iv(row(v, nu), c) for c in QUANTITIES if c in ens},
                  "dx_max_over_finest": _ratio_entry(rel, nu),
                  "cost_wall": _ratio_entry(costs[v]["wall"], nu)["value"],
                  "cost_sweeps": _ratio_entry(costs[v]["sweeps"], nu)["value"]}
                 for nu in nus if row(v, nu) is not None]
    out["variants"] = vs
    t = cfg.get("targets", {})
    hi_lo = t.get("ratio_nu", [60.0, 20.0])
    cnu = t.get("creep_nu", 5.0)
    out["targets"] = {"ratio_nu": hi_lo, "ratio_max": t.get("ratio_max", 0.15),
                      "creep_nu": cnu, "creep_max": t.get("creep_max", 5e-5),
                      "nu_law": (hi_lo[1] / hi_lo[0]) ** 2,
                      "ratio": {v: nu_ratio(runs, v, *hi_lo) for v in names},
                      "creep": {v: _iv(row(v, cnu), "creep") for v in names}}
    return out


def tables(runs: pd.DataFrame, conv: dict) -> dict:
    """CSV tables of the study: the ensemble per (variant, ν) and Δx_max / finest per packing."""
    ens = ensemble(runs)
    fin = conv.get("finest")
    rel = pd.concat([relative(runs, fin, v).assign(variant=v) for v in ens["variant"].unique()],
                    ignore_index=True) if fin else pd.DataFrame()
    return {"convergence": ens, "convergence_ratios": rel}


# ----------------------------------------------------------------------------- figures
def _marker(i):
    return "os^D"[(i // 10) % 4]     # colours repeat after ten variants, markers tell them apart


def plot_dx_nu(runs, ax, conv):
    """Δx_max vs ν per variant (mean and 95 % interval), log axes, with the ν⁻² line through
    the reference at the lowest ν."""
    ens = ensemble(runs, ["dx_max"])
    for i, (v, g) in enumerate(ens.groupby("variant", sort=False)):
        err = np.vstack([g["dx_max"] - g["dx_max_lo"], g["dx_max_hi"] - g["dx_max"]])
        err = np.where(np.isfinite(err), err, 0.0)
        ls = "-" if v in (conv["default"], conv["finest"]) else ":"
        ax.errorbar(g["nu"], 1e6 * g["dx_max"], yerr=1e6 * err, fmt=_marker(i) + ls, ms=3, lw=1,
                    capsize=2, color=f"C{i % 10}", label=v)
    ref = ens[ens["variant"] == (conv["finest"] or conv["default"])].sort_values("nu")
    if len(ref):
        nu = np.geomspace(ens["nu"].min(), ens["nu"].max(), 20)
        ax.plot(nu, 1e6 * ref["dx_max"].iloc[0] * (nu / ref["nu"].iloc[0]) ** -2, "k--", lw=0.8,
                label="ν⁻²")
    return log_axes(ax, "ν [Hz]", "Δx_max [µm]")


def plot_ratio_nu(runs, ax, conv):
    """Δx_max of each variant over the reference's, same packing, vs ν."""
    fin = conv["finest"]
    if not fin:
        raise LookupError("no reference variant ran")
    for i, v in enumerate(dict.fromkeys(runs["engine"])):
        q = relative(runs, fin, v)
        err = np.vstack([q["ratio"] - q["lo"], q["hi"] - q["ratio"]])
        ax.errorbar(q["nu"] * (1 + 0.02 * (i - 5)), q["ratio"], yerr=np.where(np.isfinite(err), err, 0),
                    fmt=_marker(i) + "-", ms=3, lw=1, capsize=2, color=f"C{i % 10}", label=v)
    ax.axhline(1.0, color="k", lw=0.8)
    return log_axes(ax, "ν [Hz]", f"Δx_max / Δx_max({fin}), same packing")


def plot_creep(runs, ax, conv):
    """The jammed wall's creep of every variant at each ν, with the target."""
    ens = ensemble(runs, ["creep"])
    names = list(dict.fromkeys(runs["engine"]))
    nus = sorted(ens["nu"].unique())
    w = 0.8 / max(len(nus), 1)
    for j, nu in enumerate(nus):
        g = ens[np.isclose(ens["nu"], nu)].set_index("variant").reindex(names)
        ax.bar(np.arange(len(names)) + (j - (len(nus) - 1) / 2) * w, 1e3 * g["creep"], w,
               label=f"{nu:g} Hz", color=f"C{j}")
    ax.axhline(1e3 * conv["targets"]["creep_max"], color="k", ls="--", lw=0.8, label="target")
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, rotation=45, ha="right", fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("median |v| while jammed, t > 0.3 s [mm/s]")
    ax.legend(fontsize=7)
    return ax


def plot_error_cost(runs, ax, conv):
    """Per run: the median natural-map error against the NLGS sweeps per simulated second."""
    r = with_costs(runs)
    for i, (v, g) in enumerate(r.groupby("engine", sort=False)):
        ax.scatter(g["sweeps_per_sim_s"], g["error_median"], s=12, color=f"C{i % 10}",
                   marker=_marker(i), label=v)
    return log_axes(ax, "NLGS sweeps per simulated second", "natural-map error, median over the run")


def figure_plan(runs, conv):
    one = lambda fn: (lambda fig: fn(runs, fig.add_subplot(111), conv))
    return [("conv_dx_nu", one(plot_dx_nu), (7, 5)), ("conv_ratio_nu", one(plot_ratio_nu), (7, 5)),
            ("conv_creep", one(plot_creep), (8, 4.5)), ("conv_error_cost", one(plot_error_cost), (7, 5))]


# ----------------------------------------------------------------------------- report
def _ok(x):
    return x is not None and isinstance(x, (int, float)) and np.isfinite(x)


def _n(x, scale=1.0, spec=".3g"):
    return format(scale * x, spec) if _ok(x) else "–"


def _e(entry, scale=1.0, spec=".3g"):
    """value [lo, hi] of an {value, interval} entry."""
    if not entry or not _ok(entry.get("value")):
        return "–"
    lo, hi = entry.get("interval") or (None, None)
    s = _n(entry["value"], scale, spec)
    return s + (f" [{_n(lo, scale, spec)}, {_n(hi, scale, spec)}]" if _ok(lo) and _ok(hi) else "")


def _pct(x):
    return f"{100 * x:+.0f} %" if _ok(x) else "–"


def _params(p):
    return ", ".join(f"{k} = {v:g}" for k, v in p.items()) or "the defaults"


def numerical_words(e, conv) -> str:
    """One sentence: which part of the default's Δx_max is numerical at this ν."""
    fin, nu, n = conv["finest"], e["nu"], e["numerical_part"]
    if not fin or not _ok(n.get("signed")):
        return f"- {nu:g} Hz: no reference run to compare with."
    lo, hi = n["interval"]
    s = (f"- {nu:g} Hz: the default's Δx_max ({_n(e['dx_max']['value'], 1e6, '.3g')} µm) is "
         f"{_pct(n['signed'])} from `{fin}`'s, per packing, [{_pct(lo)}, {_pct(hi)}], "
         f"{n['n']} packings: ")
    if _ok(lo) and _ok(hi) and lo <= 0 <= hi:
        s += (f"no numerical part is resolved above the packings' scatter (at most "
              f"{100 * max(abs(lo), abs(hi)):.0f} %).")
    elif _ok(lo) and _ok(hi):
        s += (f"{100 * n['value']:.0f} % of it is numerical (what "
              f"{_params(conv['params'].get(fin, {}))} removes).")
    else:
        s += f"{100 * n['value']:.0f} % (one packing: no interval)."
    moves = []
    for v, rows in conv["variants"].items():
        r = next((x["dx_max_over_finest"] for x in rows if x["nu"] == nu), None)
        if v in (fin, conv["default"]) or not r or not _ok(r.get("value")):
            continue
        lo_, hi_ = r["interval"]
        if _ok(lo_) and _ok(hi_) and lo_ <= 1 <= hi_:
            continue
        moves.append((abs(np.log(r["value"])), v, r["value"]))
    if moves:
        s += " Variants that move it: " + ", ".join(f"`{v}` ×{q:.2f}" for _, v, q in sorted(moves)[::-1][:3]) + "."
    return s


def target_words(conv) -> list:
    t, d, fin = conv["targets"], conv["default"], conv["finest"]
    hi, lo = t["ratio_nu"]
    L = []
    rat = {v: e for v, e in t["ratio"].items() if _ok(e.get("value"))}
    if rat:
        met = [v for v, e in rat.items() if e["value"] <= t["ratio_max"]]
        L.append(f"- Δx_max({hi:g} Hz) / Δx_max({lo:g} Hz), target ≤ {t['ratio_max']:g} (ν⁻² alone: "
                 f"{t['nu_law']:.3f}): the default {_e(rat.get(d))}, `{fin}` {_e(rat.get(fin))}; met by "
                 + (", ".join(f"`{v}`" for v in met) or "none") + ".")
        dv, fv = (rat.get(d) or {}).get("value"), (rat.get(fin) or {}).get("value")
        if _ok(dv) and _ok(fv):
            if dv <= t["ratio_max"]:
                L.append("  The default " + _verdict(rat[d], t["ratio_max"]) + ".")
            elif fv <= t["ratio_max"]:
                L.append(f"  The default misses it and `{fin}` meets it: the default's floor at "
                         f"{hi:g} Hz is numerical.")
            else:
                L.append(f"  `{fin}` misses it too: the finer time step does not remove the rest "
                         f"({fv:.3f} against {t['nu_law']:.3f}); what limits it is not the step.")
    else:
        L.append(f"- Δx_max({hi:g} Hz) / Δx_max({lo:g} Hz): not measured (a frequency missing).")
    cr = {v: e for v, e in t["creep"].items() if _ok(e.get("value"))}
    if cr:
        met = [v for v, e in cr.items() if e["value"] <= t["creep_max"]]
        L.append(f"- Creep of the jammed wall at {t['creep_nu']:g} Hz, target ≤ "
                 f"{1e3 * t['creep_max']:g} mm/s: the default {_e(cr.get(d), 1e3)} mm/s, `{fin}` "
                 f"{_e(cr.get(fin), 1e3)} mm/s; met by " + (", ".join(f"`{v}`" for v in met) or "none")
                 + "; the largest: " + ", ".join(f"`{v}` {1e3 * e['value']:.3g}" for v, e in
                                                 sorted(cr.items(), key=lambda x: -x[1]["value"])[:3])
                 + " mm/s.")
        if d in cr:
            L.append("  The default " + _verdict(cr[d], t["creep_max"]) + ".")
    return L


def _verdict(entry, target) -> str:
    """'meets it' / 'meets it on the mean only' / 'misses it', by the mean and its interval."""
    v, (lo, hi) = entry["value"], entry.get("interval") or (None, None)
    if v > target:
        return ("misses it" + (f" (its interval reaches down to {lo:.3g})" if _ok(lo) and lo <= target
                               else ""))
    if _ok(hi) and hi > target:
        return f"meets it on the mean, not within the 95 % interval (up to {hi:.3g})"
    return "meets it" + ("" if _ok(hi) else " (one packing: no interval)")


def report_lines(conv) -> list:
    """The report's `Numerical convergence` section (conv: summarize's dict, NaN as None)."""
    d, fin = conv["default"], conv["finest"]
    L = [f"Every variant is incore on the same packings; `{d}` has the defaults and the reference "
         f"(\"finest\") is `{fin}` ({_params(conv['params'].get(fin, {})) if fin else '–'}). "
         "Differences and ratios are per packing (same seed, same ν), mean [95 % interval].", "",
         "Which part of Δx_max is numerical:", ""]
    L += [numerical_words(e, conv) for e in conv["per_nu"]]
    L += ["", "What limits the targets:", ""] + target_words(conv)
    L += ["", f"The default per ν (numerical part = (default − {fin}) / {fin}):", "",
          "| ν [Hz] | numerical part of Δx_max | Δx_max [µm] | creep [mm/s] | largest overlap [µm] "
          "| error median | error max | sweeps per step |", "|---|---|---|---|---|---|---|---|"]
    for e in conv["per_nu"]:
        n = e["numerical_part"]
        iv = n.get("interval") or [None, None]
        L.append(f"| {e['nu']:g} | {_pct(n.get('signed'))} [{_pct(iv[0])}, {_pct(iv[1])}] "
                 f"| {_e(e['dx_max'], 1e6)} | {_e(e['creep'], 1e3)} | {_e(e['max_overlap'], 1e6)} "
                 f"| {_e(e['error_median'])} | {_e(e['error_max'])} | {_e(e['nlgs_sweeps'])} |")
    nus = conv["nus"]
    for title, key, scale in (("Δx_max / Δx_max(" + str(fin) + "), same packing", "dx_max_over_finest", 1.0),
                              ("Creep of the jammed wall [mm/s]", "creep", 1e3),
                              ("Largest overlap [µm]", "max_overlap", 1e6),
                              ("Natural-map error, median", "error_median", 1.0)):
        L += ["", title + ":", "", "| variant | settings | " + " | ".join(f"{nu:g} Hz" for nu in nus)
              + " |", "|---|---|" + "---|" * len(nus)]
        for v, rows in conv["variants"].items():
            by = {r["nu"]: r for r in rows}
            L.append(f"| `{v}` | {_params(conv['params'].get(v, {}))} | "
                     + " | ".join(_e(by[nu].get(key), scale) if nu in by else "–" for nu in nus) + " |")
    L += ["", "Cost relative to the default (same packing and ν; wall time / NLGS sweeps). The wall "
          "time follows the machine's load while each run ran; the sweeps (the NLGS work, one "
          "sweep costing about the same at every setting) do not:", "",
          "| variant | " + " | ".join(f"{nu:g} Hz" for nu in nus) + " |", "|---|" + "---|" * len(nus)]
    for v in conv["variants"]:
        L.append(f"| `{v}` | " + " | ".join(
            f"{_n(e['cost'][v]['wall'], 1, '.2f')} / {_n(e['cost'][v]['sweeps'], 1, '.2f')}"
            for e in conv["per_nu"]) + " |")
    L += ["", "![dx_max(nu)](figures/conv_dx_nu.png)", "![ratio(nu)](figures/conv_ratio_nu.png)",
          "![creep](figures/conv_creep.png)", "![error vs cost](figures/conv_error_cost.png)", "",
          "Tables: `tables/convergence.csv` (per variant and ν), `tables/convergence_ratios.csv` "
          "(Δx_max over the reference's).", ""]
    return L


def section(res_all, res, study, summ) -> Section:
    """The convergence kind's outputs: summary.json's `convergence`, tables/convergence*.csv,
    the figures, the report's section."""
    conv = summarize(res_all.runs, study.analysis["convergence"], study.variants)
    return Section("convergence", "Numerical convergence", conv, report_lines(clean(conv)),
                   figure_plan(res_all.runs, conv), tables(res_all.runs, conv))


def headline(conv) -> list:
    if not conv or not conv.get("finest"):
        return []
    parts = ", ".join(f"{e['nu']:g} Hz {100 * e['numerical_part']['signed']:+.0f} %"
                      for e in conv["per_nu"] if e["numerical_part"]["n"])
    return [f"numerical part of the default's Δx_max (against {conv['finest']}): {parts}"]


KIND = Kind("convergence", "Numerical convergence", section, headline=headline)
