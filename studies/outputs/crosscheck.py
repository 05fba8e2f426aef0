"""Two engines on the same packings: the comparison of a multi-engine study (issue: YADE
cross-check). Pure functions of the results tables, plus the figures of the comparison."""
from __future__ import annotations

import numpy as np
import pandas as pd

from ..analysis import cycle, scaling
from . import results
from .results import in_sweep
from .section import Kind, Section, clean


def ratios(res, ref: str, other: str, column: str = "dx_max") -> pd.DataFrame:
    """Per parameter point (every resolved parameter but the seed alike): the per-packing ratio
    other/ref of `column` (same seed, same prepared sample), its mean and 95 % interval."""
    r = res.runs
    a = r[r["engine"] == ref].set_index(["point", "seed"])[column]
    b = r[r["engine"] == other].set_index(["point", "seed"])[column]
    q = (b / a.reindex(b.index)).dropna()
    where = r.drop_duplicates("point").set_index("point")
    rows = []
    for point, grp in q.groupby(level=0):
        mi = cycle.mean_interval(grp.to_numpy())
        w = where.loc[point]
        rows.append({"nu": w["nu"], "fmax": w["fmax"], "g": w["g"], "point": point,
                     "ratio": mi["mean"], "lo": mi["lo"], "hi": mi["hi"], "n": mi["n"]})
    out = pd.DataFrame(rows, columns=["nu", "fmax", "g", "point", "ratio", "lo", "hi", "n"])
    return out.sort_values(["nu", "fmax", "g"]).reset_index(drop=True)


def nu_sweep(runs: pd.DataFrame) -> pd.DataFrame:
    return in_sweep(runs, "nu")


def engine_costs(res) -> dict:
    """Wall time per engine: total, and median seconds of wall time per simulated second."""
    out = {}
    for e, grp in res.runs.groupby("engine"):
        out[e] = {"wall_time_s": float(grp["wall_time_s"].sum()),
                  "wall_s_per_sim_s": float((grp["wall_time_s"] / grp["duration"]).median()),
                  "runs": int(len(grp))}
    return out


def rigidity(res, engine) -> list:
    """Per ν: the elastic part of the jammed wall's motion (analysis: `elastic`) against Δx_max,
    median over the engine's steady periods."""
    keys = nu_sweep(res.runs[res.runs["engine"] == engine])[["key", "nu"]]
    per = res.periods.merge(keys, on="key")
    per = per[~per["transient"].astype(bool)]
    out = []
    for nu, grp in per.groupby("nu"):
        el, dx = grp["elastic"].median(), grp["dx_max"].median()
        out.append({"nu": float(nu), "elastic": float(el), "dx_max": float(dx),
                    "elastic_over_dx": float(el / dx) if dx and np.isfinite(el) else float("nan")})
    return out


def compare(res, engines, fit_range=(0.0, np.inf), variants=None) -> dict:
    """summary.json's `comparison`: Δx_max exponents in ν per engine, the ratio per frequency,
    the compaction and jamming of each engine, the elastic part against Δx_max, each variant
    against its base engine (e.g. YADE at half its time step), the cost of each."""
    ref = engines[0]
    variants = variants or {}
    lo, hi = fit_range
    out = {"reference": ref, "engines": list(engines), "costs": engine_costs(res)}
    for e in engines:
        r = nu_sweep(res.runs[res.runs["engine"] == e])
        r = r[(r["nu"] >= lo - 1e-9) & (r["nu"] <= hi + 1e-9)]
        f = scaling.power_law(r["nu"], r["dx_max"])
        out[f"dx_max_exponent_nu_{e}"] = {"value": f["exponent"], "interval": list(f["exponent_ci"]),
                                          "n": f["n"]}
        rr = res.runs[res.runs["engine"] == e]
        out[f"net_compaction_{e}"] = {"compaction_positive_fraction": float((rr["compaction"] > 0).mean()),
                                      "phi_up_fraction": float((rr["phi_end"] > rr["rho0"]).mean()),
                                      "jammed_periods_fraction": float((rr["n_jammed_periods"] / rr["n_periods"]).mean())}
        out[f"rigidity_{e}"] = rigidity(res, e)
    for e in engines[1:]:
        q = ratios(res, ref, e)
        out[f"dx_max_ratio_{e}_over_{ref}"] = q.to_dict(orient="records")
    out["variant_checks"] = []
    for v, var in variants.items():
        base = var["engine"]
        if v in engines and base in engines and base != ref:
            out["variant_checks"].append({"variant": v, "base": base, "options": var.get("options", {}),
                                          "ratios": ratios(res, base, v).to_dict(orient="records")})
    return out


def plot_x_overlay(res, ax, engines, nu, seed, column="x", scale=1e3, label="x [mm]"):
    """x(t) (or another column) of the same packing and frequency by each engine."""
    for i, e in enumerate(engines):
        sel = res.runs[(res.runs["engine"] == e) & np.isclose(res.runs["nu"], nu) & (res.runs["seed"] == seed)]
        if sel.empty:
            continue
        ts = res.ts(sel.iloc[0]["key"])
        ax.plot(ts["t"], scale * ts[column], color=f"C{i}", lw=1, label=f"{e}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(label)
    ax.set_title(f"ν = {nu:g} Hz, seed {seed}", fontsize=9)
    ax.legend(fontsize=8)
    return ax


def plot_dx_engines(res, ax, engines, fit_range=(0.0, np.inf)):
    """Δx_max vs ν per engine: runs, means, power-law fits."""
    lo, hi = fit_range
    for i, e in enumerate(engines):
        r = nu_sweep(res.runs[res.runs["engine"] == e])
        ax.plot(r["nu"], r["dx_max"], ".", color=f"C{i}", alpha=0.5, ms=4)
        m = r.groupby("nu")["dx_max"].mean()
        fr = r[(r["nu"] >= lo - 1e-9) & (r["nu"] <= hi + 1e-9)]
        f = scaling.power_law(fr["nu"], fr["dx_max"])
        ax.plot(m.index, m.to_numpy(), "o-", color=f"C{i}",
                label=f"{e}: ν^{f['exponent']:.2f} [{f['exponent_ci'][0]:.2f}, {f['exponent_ci'][1]:.2f}]")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("ν [Hz]")
    ax.set_ylabel("Δx_max [m]")
    ax.legend(fontsize=7)
    return ax


def figure_plan(res, engines, cfg):
    fr = cfg.get("nu_fit_range", [0.0, np.inf])
    nus = sorted(res.runs["nu"].unique())
    seed = int(res.runs["seed"].min())

    def overlay(column, scale, label):
        def build(fig):
            axs = np.atleast_1d(fig.subplots(1, len(nus), squeeze=False)[0])
            for ax, nu in zip(axs, nus):
                plot_x_overlay(res, ax, engines, nu, seed, column, scale, label)
        return build

    w = 4 * max(len(nus), 1)
    return [("cross_x_t", overlay("x", 1e3, "x [mm]"), (w, 3.5)),
            ("cross_phi_t", overlay("phi", 1.0, "φ (control volume)"), (w, 3.5)),
            ("cross_dx_nu", lambda fig: plot_dx_engines(res, fig.add_subplot(111), engines, fr), (6, 4))]


def _f(x, spec=".2f"):
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, spec)


def report_lines(comp) -> list:
    ref = comp["reference"]
    L = ["| engine | Δx_max exponent in ν | periods with a jammed phase | runs with x_j going down | runs with φ going up | wall time [s] | wall s per simulated s |",
         "|---|---|---|---|---|---|---|"]
    for e in comp["engines"]:
        ex = comp[f"dx_max_exponent_nu_{e}"]
        nc = comp[f"net_compaction_{e}"]
        c = comp["costs"].get(e, {})
        iv = ex["interval"]
        pct = lambda x: _f(None if x is None else 100 * x, ".0f")
        L.append(f"| {e} | {_f(ex['value'])} [{_f(iv[0])}, {_f(iv[1])}] | {pct(nc['jammed_periods_fraction'])} % "
                 f"| {pct(nc['compaction_positive_fraction'])} % | {pct(nc['phi_up_fraction'])} % "
                 f"| {_f(c.get('wall_time_s'), '.0f')} | {_f(c.get('wall_s_per_sim_s'), '.1f')} |")
    for e in comp["engines"][1:]:
        L += ["", f"Δx_max({e}) / Δx_max({ref}), same packing, mean over seeds [95 %]:", "",
              "| ν [Hz] | ratio | seeds |", "|---|---|---|"]
        for r in comp[f"dx_max_ratio_{e}_over_{ref}"]:
            iv = "" if r["lo"] is None or not np.isfinite(r["lo"]) else f" [{r['lo']:.2f}, {r['hi']:.2f}]"
            L.append(f"| {r['nu']:g} | {_f(r['ratio'])}{iv} | {r['n']} |")
    nus = sorted({r["nu"] for e in comp["engines"] for r in comp[f"rigidity_{e}"]})
    L += ["", "Rigidity: the elastic part of the jammed wall's motion ((fmax − fmin)·|dx/df| while "
          "the drive unloads it) against Δx_max, medians over the steady periods:", "",
          "| engine | " + " | ".join(f"{nu:g} Hz" for nu in nus) + " |",
          "|---|" + "---|" * len(nus)]

    def cell(r):
        if r is None:
            return "–"
        el, rel = r["elastic"], r["elastic_over_dx"]
        return (f"{_f(None if el is None else 1e6 * el, '.1f')} µm = "
                f"{_f(None if rel is None else 100 * rel, '.1f')} %")
    for e in comp["engines"]:
        by_nu = {r["nu"]: r for r in comp[f"rigidity_{e}"]}
        L.append(f"| {e} | " + " | ".join(cell(by_nu.get(nu)) for nu in nus) + " |")
    for chk in comp.get("variant_checks", []):
        L += ["", f"Convergence check: Δx_max({chk['variant']}) / Δx_max({chk['base']}), "
              f"{chk['variant']} = {chk['base']} with {chk['options']}, same packings:", "",
              "| ν [Hz] | ratio | seeds |", "|---|---|---|"]
        for r in chk["ratios"]:
            iv = "" if r["lo"] is None or not np.isfinite(r["lo"]) else f" [{r['lo']:.2f}, {r['hi']:.2f}]"
            L.append(f"| {r['nu']:g} | {_f(r['ratio'])}{iv} | {r['n']} |")
    L += ["", "![x(t)](figures/cross_x_t.png)", "![phi(t)](figures/cross_phi_t.png)",
          "![dx_max(nu)](figures/cross_dx_nu.png)", ""]
    return L


def section(res_all, res, study, summ) -> Section:
    """Several engines on the same packings: summary.json's `comparison` and `by_engine` (the
    generic summary of every other engine), the figures, the report's section."""
    engines = study.all_engines()
    fr = study.analysis.get("nu_fit_range", [0.0, float("inf")])
    comp = compare(res_all, engines, fr, study.variants)
    parts = {e: results.for_engine(res_all, e) for e in engines[1:]}
    by = {e: (results.summary(r, study.analysis) if not r.runs.empty else {"missing_runs": r.missing})
          for e, r in parts.items()}
    return Section("comparison", "Engines compared", comp, report_lines(clean(comp)),
                   figure_plan(res_all, engines, study.analysis), extra={"by_engine": by})


KIND = Kind("comparison", "Engines compared", section,
            applies=lambda study: len(study.all_engines()) > 1)
