"""A study's outputs: tables (CSV), summary.json, figures, report.md — all written atomically.

    OUT/tables/runs.csv, periods.csv, points.csv     (columns: results.py, analysis.PERIOD_COLUMNS)
    OUT/figures/figNN_*.png|pdf
    OUT/summary.json
    OUT/report.md
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from incore.rundir import atomic_write, write_json

from . import crosscheck, figures, results


def _clean(o):
    """JSON-safe: NaN/inf → None, numpy scalars → Python."""
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


def _fmt(v, digits=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{digits}g}"


def _ours(entry):
    if not isinstance(entry, dict):
        return _fmt(entry)
    lo, hi = (entry.get("interval") or [None, None])
    s = _fmt(entry.get("value"))
    if lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi):
        s += f" [{_fmt(lo)}, {_fmt(hi)}]"
    return s


ROWS = [   # (summary key, quantity, paper value, what it is measured on)
    ("dx_max_exponent_nu", "exponent of Δx_max in ν", "−2", "ν sweep, fmax 2e4 N, g 9.81"),
    ("v_max_exponent_nu", "exponent of v_max in ν", "−1", "ν sweep"),
    ("dx_max_exponent_fmax", "exponent of Δx_max in fmax", "−1", "fmax sweep, ν 5 Hz"),
    ("dx_max_exponent_g", "exponent of Δx_max in g", "+2", "g sweep, ν 5 Hz"),
    ("C", "C in Δx_max = C (mg/fmax)(g/ν²)", "≈ 0.04", "all sweeps (ν in the fit range)"),
    ("nu_c", "ν_c, form 1 [Hz]", "≈ 6", "η(ν) of the ν sweep"),
    ("nu_c_form2", "ν_c, form 2 [Hz]", "≈ 6", "η(ν) of the ν sweep"),
    ("eta_5hz", "η at 5 Hz, 2e4 N [1/s]", "≈ 0.009", "baseline, whole periods after ρ0"),
    ("I_max", "max inertia number I of the ensemble mean", "< 0.02", "baseline, t > 0.1 s, p = run mean"),
    ("I_max_per_run", "max I of each run, mean over runs", "–", "baseline, t > 0.1 s, p = run mean"),
    ("I_max_instant", "max I of each run with p = p(t)", "–", "baseline, t > 0.1 s"),
    ("phi_initial", "initial solid fraction", "0.75", "control volume, t = 0"),
    ("rho0", "ρ0 at the end of the first period", "0.77", "baseline"),
    ("dphi_initial", "initial compaction ρ0 − φ(0)", "≈ 0.03 (3 %)", "baseline"),
    ("dx_max_5hz", "Δx_max at 5 Hz [m]", "–", "baseline, mean over periods"),
    ("v_max_5hz", "v_max at 5 Hz [m/s]", "–", "baseline"),
    ("dt_r_5hz", "δt_r at 5 Hz [s]", "same for all periods", "baseline"),
    ("compaction_per_period_5hz", "x_j − x'_j per period [m]", "> 0", "baseline"),
    ("dphi_active_5hz", "Δφ during extension (a → b)", "> 0 (compaction)", "baseline, mean over periods"),
    ("dphi_passive_5hz", "Δφ during contraction (b → c)", "< 0 (decompaction)", "baseline"),
    ("f1", "f1 (unjamming) [N]", "≈ 0 (fmin = 0)", "baseline"),
    ("f2", "f2 (jamming) [N]", "∝ fmax", "baseline"),
    ("f3", "f3 (active → passive) [N]", "∝ mg, indep. of fmax", "baseline"),
    ("f2_exponent_fmax", "exponent of f2 in fmax", "1", "fmax sweep"),
    ("f3_exponent_fmax", "exponent of f3 in fmax", "0", "fmax sweep"),
    ("f3_exponent_g", "exponent of f3 in g", "1", "g sweep"),
    ("model_rms_over_dx", "model: rms of x(t) / Δx_max", "“fits correctly”", "baseline, median over periods"),
    ("fg_minus_f_active", "rms of f_g − f in the active state [N]", "–", "baseline (vs f1, f3)"),
    ("k", "k (active branch) [1/m]", "nearly constant over periods", "baseline, median over periods"),
    ("k_prime", "k' (passive branch) [1/m]", "nearly constant over periods", "baseline"),
]


def write_tables(res, out: Path):
    tdir = out / "tables"
    tdir.mkdir(parents=True, exist_ok=True)
    for name, df in (("runs", res.runs), ("periods", res.periods), ("points", res.points)):
        atomic_write(tdir / f"{name}.csv", lambda fh, df=df: df.to_csv(fh, index=False))


def report_md(study, summ, res, figs, run_info, params_note, extra_lines=()) -> str:
    L = [f"# Study `{study.name}`", "", study.description, "",
         f"{len(res.runs)} runs analysed ({len(res.missing)} missing), "
         f"engine{'s' if len(study.all_engines()) > 1 else ''} {', '.join(study.all_engines())}, "
         f"seeds {', '.join(map(str, study.seeds))}; every run at least {study.min_periods:g} "
         f"periods and {study.min_duration:g} s.", ""]
    wt = run_info.get("wall_time_s")
    if wt is not None:
        L += [f"**Wall time of this invocation: {wt:.1f} s** ({run_info.get('ran', 0)} runs "
              f"made, {run_info.get('skipped', 0)} already done, {run_info.get('jobs', 1)} "
              f"workers{', scheduler ' + run_info['scheduler'] if run_info.get('scheduler') else ''}); "
              f"total solver time of the runs {res.runs['wall_time_s'].sum():.1f} s.", ""]
    if run_info.get("failed"):
        L += ["Failed: " + ", ".join(f"`{f['key']}` ({f['error']})" for f in run_info["failed"]), ""]
    L += ["## Paper against ours", "",
          "Intervals are 95 % (Student t over seeds, or over the fit's standard error).", "",
          "| quantity | paper | ours (value [95 % interval]) | measured on |", "|---|---|---|---|"]
    for key, q, paper, on in ROWS:
        e = summ.get(key)
        if e is None:
            continue
        extra = ""
        if key == "C" and e.get("slope") is not None:
            extra = f"; free slope {e['slope']:.2f}"
        if key in ("k", "k_prime") and e.get("cv_over_periods") is not None:
            extra = f"; spread over periods {100 * e['cv_over_periods']:.0f} %"
        if key.endswith("_nu") and "nu_range_hz" in e:
            extra = f"; ν {e['nu_range_hz'][0]:g}–{e['nu_range_hz'][1]:g} Hz, {e['n']} runs"
        L.append(f"| {q} | {paper} | {_ours(e)}{extra} | {on} |")
    L += [""] + list(extra_lines)
    L += ["", "## Reading the numbers", ""] + notes(summ) + ["", "## Parameters used", "",
                                                               params_note, "", "## Figures", ""]
    for name, paths in figs.items():
        if isinstance(paths, str):
            L.append(f"- {name}: {paths}")
        else:
            L.append(f"![{name}](figures/{name}.png)")
    L += ["", "Tables: `tables/runs.csv` (one row per run), `tables/periods.csv` (per period), "
          "`tables/points.csv` (per parameter point). Numbers: `summary.json`.", ""]
    return "\n".join(L)


def notes(s) -> list:
    """Short generated remarks on where ours and the paper's numbers meet or part."""
    out = []
    v = lambda k: (s.get(k) or {}).get("value")
    e = v("dx_max_exponent_nu")
    if e is not None:
        out.append(f"- Δx_max falls as ν^{e:.2f} over the fit range (paper −2). Above about 20 Hz it "
                   "levels off near 20 µm, the size of the jammed wall's creep over half a period "
                   "(≈ 1 mm/s at the NLGS tolerance); the power-law fits leave those points out "
                   "(README: a tighter tolerance lowers that plateau by about a third at 40 Hz).")
    c = v("C")
    if c is not None and s["C"].get("slope") is not None:
        out.append(f"- C = {c:.3g} against the paper's 0.04: the same collapse (free slope "
                   f"{s['C']['slope']:.2f}) with a prefactor {0.04 / c:.1f}× "
                   "smaller. The paper does not give the box width, the grain density or the wall "
                   "mass; C is compared with that caveat.")
    r = v("model_rms_over_dx")
    d = v("fg_minus_f_active")
    if r is not None and d is not None:
        out.append(f"- The phenomenological model misses our x(t) (rms {r:.3g} × Δx_max): with a "
                   f"15 kg wall, f_g tracks f(t) within {d:.3g} N rms in the active state while f1, "
                   "f3 are hundreds of N, so f_g is not a function of x alone here and any fixed "
                   "f_g(x) between f1 and f3 over-drives the wall. The fitted branches (figs 9, 11) "
                   "still describe f_g(x) and the passive stiffness.")
    return out


def params_note(res) -> str:
    r = res.runs.iloc[0] if len(res.runs) else None
    if r is None:
        return "no run finished"
    return (f"Box width {r['box_width']:.3f} m, grains' mass m = {r['total_mass']:.1f} kg per "
            f"metre of thickness, wall D mass {r['wall_mass']:g} kg, fmin = {r['fmin']:g} N, "
            f"friction 0.4 grain–grain and grain–floor/lid, 0 on the vertical walls, "
            "h = 2.5e-4 s, θ = 0.5, NLGS 'Quad' tolerance 1.666e-4 (at least 50 sweeps); "
            "jammed means |v| ≤ max(1 mm/s, 5 % of the period's largest |v|); the first 0.1 s "
            "(initial contraction) is left out of the per-period statistics; ρ0 is φ at the "
            "first period end after 0.1 s, η the slope of φ(t) over the whole periods after it "
            "divided by ρ0.")


def finish(study, out, run_info=None, extra_figures=None) -> dict:
    """Analyse the finished runs under OUT and write tables, figures, summary.json, report.md."""
    out = Path(out)
    t0 = time.perf_counter()
    specs = study.runs()
    engines = study.all_engines()
    res_all = results.collect(specs, out / "runs")
    if res_all.runs.empty:
        raise RuntimeError("no finished run to analyse")
    write_tables(res_all, out)
    # the paper's numbers and figures come from the first engine; the others are compared
    res = results.for_engine(res_all, engines[0]) if len(engines) > 1 else res_all
    summ = results.summary(res, study.analysis)
    comp = None
    if len(engines) > 1:
        fr = study.analysis.get("nu_fit_range", [0.0, float("inf")])
        comp = crosscheck.compare(res_all, engines, fr)
        summ["comparison"] = comp
        summ["by_engine"] = {e: results.summary(results.for_engine(res_all, e), study.analysis)
                             for e in engines[1:]}
        extra_figures = list(extra_figures or []) + crosscheck.figure_plan(res_all, engines,
                                                                           study.analysis)
    figs = figures.write_figures(res, summ, study.analysis, out / "figures", extra_figures)
    info = dict(run_info or {})
    info["analysis_s"] = time.perf_counter() - t0
    if "wall_time_s" in info:
        info["wall_time_s"] += info["analysis_s"]
    doc = {"study": study.name, "engine": study.engine, "paper": results.PAPER,
           "runs": len(res.runs), "missing": res.missing, **summ,
           "wall_time_s": info.get("wall_time_s"), "analysis_s": info["analysis_s"],
           "figures": figs}
    write_json(out / "summary.json", _clean(doc))
    text = report_md(study, _clean(summ), res_all, figs, info, params_note(res),
                     crosscheck.report_lines(_clean(comp)) if comp else [])
    atomic_write(out / "report.md", lambda fh: fh.write(text))
    return {"summary": summ, "figures": figs, "results": res, "analysis_s": info["analysis_s"],
            "wall_time_s": info.get("wall_time_s")}
