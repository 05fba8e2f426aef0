"""A study's outputs: tables (CSV), summary.json, figures, report.md — all written atomically.

    OUT/tables/runs.csv, periods.csv, points.csv     (columns: results.py, analysis.PERIOD_COLUMNS)
    OUT/figures/figNN_*.png|pdf
    OUT/summary.json
    OUT/report.md
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

from incore.experiment.rundir import atomic_write, write_json

from . import figures, kinds, results, wallmodel
from .html import write_report_html
from .section import clean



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
    ("dx_max_ratio_hi_lo", "Δx_max(60 Hz) / Δx_max(20 Hz), per packing", "1/9 (ν⁻²)", "ν sweep"),
    ("v_max_exponent_nu", "exponent of v_max in ν", "−1", "ν sweep"),
    ("dx_max_exponent_fmax", "exponent of Δx_max in fmax", "−1", "fmax sweep, ν 5 Hz"),
    ("dx_max_exponent_g", "exponent of Δx_max in g", "+2", "g sweep, ν 5 Hz"),
    ("C", "C in Δx_max = C (mg/fmax)(g/ν²)", "≈ 0.04", "all sweeps (ν in the fit range)"),
    ("nu_c", "ν_c, form 1 [Hz]", "≈ 6", "η(ν) of the ν sweep"),
    ("nu_c_form2", "ν_c, form 2 [Hz]", "≈ 6", "η(ν) of the ν sweep"),
    ("drho_max_over_rho0", "Δρ_max/ρ0 (form 1 prefactor)", "≈ 1.5e-3", "η(ν) of the ν sweep"),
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
    ("model_rms_over_dx", "model: rms(x_model − x) / Δx_max, t_1 → t_c", "“fits correctly”",
     "baseline, median over periods and packings"),
    ("model_rms_v", "model: rms(v_model − v) / v span (figs 11, 12)", "“fairly good”", "baseline"),
    ("fg_minus_f_active", "rms of f_g − f in the active state [N]", "–", "baseline (vs f1, f3)"),
    ("k", "k (active branch) [1/m]", "nearly constant over periods", "baseline, median over periods"),
    ("k_prime", "k' (passive branch) [1/m]", "nearly constant over periods", "baseline"),
]


def write_tables(res, out: Path):
    tdir = out / "tables"
    tdir.mkdir(parents=True, exist_ok=True)
    for name, df in (("runs", res.runs), ("periods", res.periods), ("points", res.points)):
        atomic_write(tdir / f"{name}.csv", lambda fh, df=df: df.to_csv(fh, index=False))


def preamble(study, res, run_info) -> list:
    """The report's opening lines: what ran, how long it took, what failed."""
    L = [study.description, "",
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
    hist = run_info.get("invocations") or []
    if len(hist) > 1:
        L += [f"All {len(hist)} invocations on this folder: "
              + ", ".join(f"{h['wall_time_s']:.0f} s ({h['ran']} runs made)" for h in hist)
              + f"; {sum(h['wall_time_s'] for h in hist):.0f} s in all.", ""]
    if run_info.get("failed"):
        L += ["Failed: " + ", ".join(f"`{f['key']}` ({f['error']})" for f in run_info["failed"]), ""]
    return L


def paper_table(summ) -> list:
    """The 'Paper against ours' table (summ: the cleaned generic summary)."""
    L = ["Intervals are 95 % (Student t over seeds, or over the fit's standard error).", "",
         "| quantity | paper | ours (value [95 % interval]) | measured on |", "|---|---|---|---|"]
    for key, q, paper, on in ROWS:
        e = summ.get(key)
        if e is None:
            continue
        extra = ""
        if key == "C" and e.get("slope") is not None:
            extra = f"; free slope {e['slope']:.2f}"
        if key in ("k", "k_prime") and e.get("cv_over_periods") is not None:
            extra = (f"; spread over the periods of a packing {100 * e['cv_over_periods']:.0f} %")
        if key.endswith("_nu") and "nu_range_hz" in e:
            extra = f"; ν {e['nu_range_hz'][0]:g}–{e['nu_range_hz'][1]:g} Hz, {e['n']} runs"
        L.append(f"| {q} | {paper} | {_ours(e)}{extra} | {on} |")
    return L + [""]


def figure_lines(figs) -> list:
    L = []
    for name, paths in figs.items():
        L.append(f"- {name}: {paths}" if isinstance(paths, str) else f"![{name}](figures/{name}.png)")
    return L + ["", "Tables: `tables/runs.csv` (one row per run), `tables/periods.csv` (per period), "
                "`tables/points.csv` (per parameter point). Numbers: `summary.json`.", ""]


def sections(study, summ, res, figs, run_info, params_note, ref=None, kind_sections=()) -> list:
    """The report, in order, as [(title or None, Markdown lines)]: the one place that lists
    its sections (report_md renders them; another writer can too). summ: the cleaned summary;
    res: every run of the study; ref: the reference runs (the paper's numbers)."""
    ref = res if ref is None else ref
    return ([(None, preamble(study, res, run_info)),
             ("Paper against ours", paper_table(summ)),
             ("The model of the wall (figs 9–12)", wallmodel.model_lines(summ.get("model", {}))),
             ("The three forces f1, f2, f3", wallmodel.forces_lines(summ.get("forces", {})))]
            + [(sec.title, sec.lines) for sec in kind_sections]
            + [("Reading the numbers", notes(summ, ref) + [""]),
               ("Parameters used", [params_note, ""]),
               ("Figures", figure_lines(figs))])


def report_md(study, summ, res, figs, run_info, params_note, ref=None, kind_sections=()) -> str:
    """report.md: the study's name, then every section of `sections`."""
    L = [f"# Study `{study.name}`", ""]
    for title, lines in sections(study, summ, res, figs, run_info, params_note, ref, kind_sections):
        L += ([f"## {title}", ""] if title else []) + list(lines)
    return "\n".join(L)


def notes(s, res) -> list:
    """Short remarks generated from the numbers: where ours and the paper's meet or part."""
    out = []
    v = lambda k: (s.get(k) or {}).get("value")
    e = v("dx_max_exponent_nu")
    if e is not None:
        lo, hi = s["dx_max_exponent_nu"]["interval"]
        verdict = "includes" if lo is not None and lo <= -2 <= hi else "excludes"
        out.append(f"- Δx_max ∝ ν^{e:.2f} over ν = {s['dx_max_exponent_nu'].get('nu_range_hz')} Hz; "
                   f"its 95 % interval {verdict} the paper's −2.")
        r = res.runs
        above = r[r["sweeps"].str.contains("nu") & (r["nu"] > (s["parameters"]["nu_fit_range"][1]))]
        if len(above):
            m = above.groupby("nu")["dx_max"].mean()
            out.append("- Above the fit range, Δx_max is " + ", ".join(
                f"{1e6 * val:.0f} µm at {nu:g} Hz" for nu, val in m.items()) + ".")
    q = s.get("dx_max_ratio_hi_lo")
    if q and q.get("value") is not None:
        hi, lo = q["nu"]
        out.append(f"- Δx_max({hi:g} Hz)/Δx_max({lo:g} Hz) = {q['value']:.3g} "
                   f"[{_fmt(q['interval'][0])}, {_fmt(q['interval'][1])}] over {q['n']} packings; "
                   f"ν⁻² gives {q['nu_minus2']:.3g}.")
    c = v("C")
    if c is not None and s["C"].get("slope") is not None:
        word = f"{0.04 / c:.1f}× smaller than" if c < 0.04 else f"{c / 0.04:.1f}× larger than"
        out.append(f"- Δx_max against (m g / fmax)(g / ν²) has a free slope of {s['C']['slope']:.2f} "
                   f"(1 for the paper's collapse); C = {c:.3g} is {word} the paper's 0.04. The paper "
                   "does not give the box width, the grain density or the wall mass.")
    r_ = v("model_rms_over_dx")
    d = v("fg_minus_f_active")
    f1, f3 = v("f1"), v("f3")
    if r_ is not None and d is not None and f1 is not None and f3 is not None:
        wm = float(res.runs["wall_mass"].median())
        fit = "follows" if r_ <= wallmodel.TARGET else "misses"
        out.append(f"- The phenomenological model, one branch at a time from the simulated state "
                   f"at its start, {fit} x(t): median rms error {r_:.3g} × Δx_max. In the active "
                   f"state f_g − f is {d:.3g} N rms for a {wm:g} kg wall, against f1 = {f1:.3g} N "
                   f"and f3 = {f3:.3g} N: the wall's acceleration is a small difference of large "
                   "forces, so a branch integrated past its own end (or from (a), through the "
                   "unjamming transient) drifts.")
    return out


def params_note(res) -> str:
    r = res.runs
    if r.empty:
        return "no run finished"

    def vals(col, fmt="{:g}"):
        if col not in r:
            return "–"
        return " / ".join(fmt.format(x) for x in sorted(r[col].dropna().unique()))
    return (f"Box width {vals('box_width', '{:.3f}')} m, grains' mass m = "
            f"{vals('total_mass', '{:.1f}')} kg per metre of thickness, wall D mass "
            f"{vals('wall_mass')} kg, fmin = {vals('fmin')} N, friction {vals('mu_gg')} grain–grain, "
            f"{vals('mu_hwall')} grain–floor/lid, {vals('mu_vwall')} on the vertical walls; "
            f"h = {vals('dt')} s, θ = {vals('theta')}, NLGS 'Quad' tolerance {vals('tol')} (at least "
            f"{vals('min_iter')} sweeps, at most {vals('max_iter')}). Analysis: jammed means |v| ≤ "
            "max(1 mm/s, 5 % of the period's largest |v|); the first 0.1 s (initial contraction) is "
            "left out of the per-period statistics; ρ0 is φ at the first period end after 0.1 s, η "
            "the slope of φ(t) over the whole periods after it divided by ρ0; φ is measured in a "
            "control volume whose right edge keeps its distance d_max from wall D.")


def finish(study, out, run_info=None, extra_figures=None, jobs: int = 1) -> dict:
    """Analyse the finished runs under OUT and write tables, figures, summary.json, report.md.
    The generic summary is made of the reference runs (the study kind's choice, default its
    first engine's); the kind (outputs/kinds.py) adds its section. jobs: forked processes for
    the runs' analysis and the figures (the same files as on one)."""
    out = Path(out)
    t0 = time.perf_counter()
    specs = study.runs()
    engines = study.all_engines()
    res_all = results.collect(specs, out / "runs", jobs)
    if res_all.runs.empty:
        raise RuntimeError("no finished run to analyse")
    write_tables(res_all, out)
    kind = kinds.of(study)
    if kind is not None and kind.reference is not None:
        res = kind.reference(res_all, study)
    else:
        res = results.for_engine(res_all, engines[0]) if len(engines) > 1 else res_all
    if res.runs.empty:
        raise RuntimeError(f"no finished run of the reference engine {engines[0]} to analyse")
    summ = results.summary(res, study.analysis)
    base = study.analysis.get("baseline", {"nu": 5.0, "fmax": 2.0e4, "g": 9.81})
    summ["model"] = wallmodel.summarize_model(res, base)
    summ.update(wallmodel.paper_rows(summ["model"]))
    summ["forces"] = wallmodel.summarize_forces(res, base,
                                                tuple(study.analysis.get("nu_fit_range", [0.0, float("inf")])))
    secs = [kind.section(res_all, res, study, summ)] if kind is not None else []
    extra_figures = list(extra_figures or [])
    for sec in secs:
        summ[sec.key] = sec.summary
        summ.update(sec.extra)
        for name, df in sec.tables.items():
            atomic_write(out / "tables" / f"{name}.csv", lambda fh, df=df: df.to_csv(fh, index=False))
        extra_figures += sec.figures
    figs = figures.write_figures(res, summ, study.analysis, out / "figures", extra_figures, jobs)
    info = dict(run_info or {})
    info["analysis_s"] = time.perf_counter() - t0
    if "wall_time_s" in info:
        info["wall_time_s"] += info["analysis_s"]
        # every invocation on this folder (a resumed study's time is the sum)
        log = out / "invocations.json"
        try:
            hist = json.loads(log.read_text()) if log.exists() else []
        except (OSError, ValueError):
            hist = []
        hist.append({"date": time.strftime("%Y-%m-%dT%H:%M:%S"), "wall_time_s": info["wall_time_s"],
                     "ran": info.get("ran", 0), "skipped": info.get("skipped", 0),
                     "failed": len(info.get("failed", []))})
        write_json(log, hist)
        info["invocations"] = hist
    doc = {"study": study.name, "engine": study.engine, "paper": results.PAPER,
           "runs": len(res.runs), "missing": res.missing, **summ,
           "wall_time_s": info.get("wall_time_s"), "analysis_s": info["analysis_s"],
           "invocations": info.get("invocations", []),
           "figures": figs}
    write_json(out / "summary.json", clean(doc))
    text = report_md(study, clean(summ), res_all, figs, info, params_note(res), res, secs)
    atomic_write(out / "report.md", lambda fh: fh.write(text))
    write_report_html(out, text)      # report.html: the same text as one page
    headline = kind.headline(clean(summ.get(kind.name))) if kind is not None and kind.headline else []
    return {"summary": summ, "figures": figs, "results": res, "analysis_s": info["analysis_s"],
            "wall_time_s": info.get("wall_time_s"), "headline": headline}
