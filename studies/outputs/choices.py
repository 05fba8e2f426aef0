"""The free choices behind C (issue 22): what the paper leaves open (box width, grain density,
wall mass, lid gap, friction on the vertical walls), each moved one at a time around our
defaults, and what that does to C, the exponent of Δx_max in ν, f2/fmax and f3/(m g).

A `choices` study's variants each change one thing: a PrepConfig value (`prep`: its packings are
prepared anew) or a RunParams value (`params`: the default's packings). Every quantity is first
measured on each packing (scaling.per_packing: C and the ν exponent over the study's
frequencies, f2/fmax and f3/(m g) at the baseline frequency), then per variant: mean and 95 %
Student-t interval over the packings (C: geometric). Against the default: C's ratio (Welch on
the logs; the packings of a `prep` variant are not those of the default) and the exponent's
difference. Per parameter, C ∝ p^a (ln C linear in p for a parameter that can be 0) fitted over
every packing of the parameter's variants and the default, and the value of p at which that law
reaches the paper's C, which is an extrapolation outside the values tried. A value "reaches" the
paper's C if its mean C is at or above it, or if its interval includes it while C / C_default's
interval excludes 1 (with three packings the default's own interval may include 0.04).

summary.json's `choices`: one entry per parameter {parameter, label, unit, values, variants,
packings, C, C_interval, dx_exponent_nu, dx_exponent_nu_interval, f2_over_fmax(_interval),
f3_over_mg(_interval), C_ratio(_interval), reaches_target, law, value_for_target}, lists aligned
with `values` (the default's value included); `choices_target`: the paper's C and which choices
reach it.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

from incore.experiment.params import RunParams
from incore.experiment.prepare import PrepConfig

from ..analysis import scaling
from . import results
from .section import Kind, Section, clean

PAPER_C = 0.04
LABELS = {   # parameter: (label, unit, scale to the unit)
    "width": ("box width", "m", 1.0), "density": ("grain density", "kg/m³", 1.0),
    "wall_mass": ("wall D's mass", "kg", 1.0), "lid_gap": ("lid gap", "mm", 1e3),
    "mu_vwall": ("friction on the vertical walls", "", 1.0),
}
QUANTITIES = ("C", "dx_exponent_nu", "f2_over_fmax", "f3_over_mg")
BASELINE_COLUMNS = ("f2_over_fmax", "f3_over_mg", "dx_max", "total_mass", "box_width",
                    "wall_mass")


def defaults() -> dict:
    """Our value of every parameter a variant may change (PrepConfig's and RunParams')."""
    out = {f.name: f.default for f in dataclasses.fields(PrepConfig)}
    out.update({f.name: f.default for f in dataclasses.fields(RunParams)})
    return out


def variant_choice(var: dict):
    """(parameter, value) a variant changes, or None for the default (and for a variant that
    changes several things, (None, None))."""
    changes = {**var.get("prep", {}), **var.get("params", {})}
    if not changes:
        return None
    if len(changes) > 1:
        return None, None
    return next(iter(changes.items()))


def per_packing(runs, fit_range, baseline_nu) -> pd.DataFrame:
    """One row per (variant, seed): C, dx_exponent_nu, f2_over_fmax, f3_over_mg, ...."""
    return scaling.per_packing(runs, ("engine", "seed"), fit_range, baseline_nu,
                               BASELINE_COLUMNS).rename(columns={"engine": "variant"})


def reaches(C, C_interval, ratio_interval, target) -> bool:
    """A choice reaches the target C if its mean C is at least the target, or if its interval
    includes the target while C / C_default's interval excludes 1 (a change, not the scatter of
    three packings: the default's own interval may include the target)."""
    if not math.isfinite(C):
        return False
    if C >= target:
        return True
    lo, hi = C_interval
    rlo, rhi = ratio_interval
    return bool(math.isfinite(hi) and hi >= target and math.isfinite(rlo) and rlo > 1.0)


def _law(p, C):
    """C ∝ p^a (all p > 0) or ln C = a p + b: {form, a, a_interval, fit: callable p -> C}."""
    p, C = np.asarray(p, float), np.asarray(C, float)
    ok = np.isfinite(p) & np.isfinite(C) & (C > 0)
    p, C = p[ok], C[ok]
    if len(np.unique(p)) < 2:
        return None
    if (p > 0).all():
        f = scaling.power_law(p, C)
        a, A = f["exponent"], f["prefactor"]
        return {"form": "power", "a": a, "a_interval": list(f["exponent_ci"]),
                "at": lambda q: A * q ** a,
                "solve": lambda c: (c / A) ** (1.0 / a) if a != 0 else float("nan")}
    fit = scaling.power_law(np.exp(p), C)      # ln C = a p + b
    a, A = fit["exponent"], fit["prefactor"]
    return {"form": "exponential", "a": a, "a_interval": list(fit["exponent_ci"]),
            "at": lambda q: A * math.exp(a * q),
            "solve": lambda c: math.log(c / A) / a if a != 0 else float("nan")}


def summarize(runs: pd.DataFrame, variants: dict, cfg: dict, fit_range=(0.0, np.inf)) -> dict:
    """{'choices': [...], 'target': {...}, 'per_packing': DataFrame} (see the module's doc)."""
    bnu = float(cfg.get("baseline_nu", 5.0))
    target = float(cfg.get("target_C", PAPER_C))
    default = cfg.get("default", "default")
    pp = per_packing(runs, fit_range, bnu)
    ours = defaults()
    by_param = {}
    for v in dict.fromkeys(runs["engine"]):
        ch = variant_choice(variants.get(v, {}))
        if ch is None or ch[0] is None:
            continue
        by_param.setdefault(ch[0], []).append((float(ch[1]), v))
    d_pp = pp[pp["variant"] == default]
    entries = []
    for param, vals in by_param.items():
        vals = sorted(vals + [(float(ours[param]), default)])
        e = {"parameter": param, "label": LABELS.get(param, (param, "", 1.0))[0],
             "unit": LABELS.get(param, (param, "", 1.0))[1], "default_value": float(ours[param]),
             "values": [x for x, _ in vals], "variants": [v for _, v in vals], "packings": []}
        for q in QUANTITIES:
            e[q], e[q + "_interval"] = [], []
        e["C_ratio"], e["C_ratio_interval"], e["dx_exponent_nu_change"] = [], [], []
        for _, v in vals:
            g = pp[pp["variant"] == v]
            e["packings"].append(int(g["C"].notna().sum()))
            for q in QUANTITIES:
                iv = scaling.interval(g[q], geometric=(q == "C"))
                e[q].append(iv["value"])
                e[q + "_interval"].append([iv["lo"], iv["hi"]])
            r = [math.exp(x) if math.isfinite(x) else x
                 for x in scaling.welch(g["C"], d_pp["C"], log=True)]
            e["C_ratio"].append(r[0])
            e["C_ratio_interval"].append(r[1:])
            e["dx_exponent_nu_change"].append(list(scaling.welch(g["dx_exponent_nu"],
                                                                 d_pp["dx_exponent_nu"])))
        e["reaches_target"] = [reaches(c, iv, r, target) for c, iv, r in
                               zip(e["C"], e["C_interval"], e["C_ratio_interval"])]
        sub = pp[pp["variant"].isin(e["variants"])]
        pv = sub["variant"].map({v: x for x, v in vals})
        law = _law(pv, sub["C"])
        e["law"] = None if law is None else {k: law[k] for k in ("form", "a", "a_interval")}
        e["value_for_target"] = float(law["solve"](target)) if law else float("nan")
        entries.append(e)
    reach = [f"{e['label']} = {_val(e, x)}" for e in entries
             for x, ok in zip(e["values"], e["reaches_target"]) if ok]
    return {"choices": entries, "per_packing": pp,
            "target": {"C": target, "reached_by": reach, "default": default,
                       "default_C": scaling.interval(d_pp["C"], geometric=True),
                       "frequencies": sorted(float(x) for x in runs["nu"].unique()
                                             if fit_range[0] - 1e-9 <= x <= fit_range[1] + 1e-9),
                       "baseline_nu": bnu}}


def _val(e, x):
    s = LABELS.get(e["parameter"], (None, "", 1.0))[2]
    return f"{s * x:.3g}" + (f" {e['unit']}" if e["unit"] else "")


def _f(x, spec=".2f"):
    return format(x, spec) if _ok(x) else "–"


# ----------------------------------------------------------------------------- report
def _ok(x):
    return isinstance(x, (int, float)) and math.isfinite(x)


def _iv(v, iv, spec=".3g"):
    if not _ok(v):
        return "–"
    s = format(v, spec)
    if iv and all(_ok(x) for x in iv):
        s += f" [{format(iv[0], spec)}, {format(iv[1], spec)}]"
    return s


def target_sentence(entries, target) -> str:
    """Which choices reach the paper's C, and where each parameter's law would reach it."""
    t = target["C"]
    reach = target["reached_by"]
    s = (f"C reaches the paper's {t:g} (a mean at or above it, or an interval that includes it "
         "with C / C_default's excluding 1) with "
         + "; ".join(reach) + "." if reach else
         f"None of the choices tried reaches the paper's C = {t:g} (no mean at or above it, no "
         "resolved change whose interval includes it).")
    ext = []
    for e in entries:
        x, law = e.get("value_for_target"), e.get("law")
        if not _ok(x) or not law:
            continue
        a, (alo, ahi) = law["a"], law["a_interval"]
        name = "p" if law["form"] == "power" else "exp(p)"
        if not (_ok(alo) and _ok(ahi)) or alo <= 0 <= ahi:
            ext.append(f"{e['label']}: C ∝ {name}^{a:.2f} [{_f(alo)}, {_f(ahi)}], no trend resolved")
            continue
        lo, hi = min(e["values"]), max(e["values"])
        where = "inside" if lo <= x <= hi else "outside, an extrapolation of"
        ext.append(f"{e['label']} ≈ {_val(e, x)} ({where} the values tried; C ∝ {name}^{a:.2f} "
                   f"[{_f(alo)}, {_f(ahi)}])")
    if ext:
        s += (" Where each parameter's law over its packings (C ∝ p^a, or exp(a p) for a "
              "parameter that can be 0) reaches it: " + "; ".join(ext) + ".")
    return s


def report_lines(s: dict) -> list:
    """The report's section (s: the cleaned summary: {'choices': [...], 'target': {...}})."""
    t = s["target"]
    dc = t.get("default_C") or {}
    L = [f"Each variant changes one choice the paper leaves open; C and the exponent of Δx_max "
         f"in ν over ν = {', '.join(f'{x:g}' for x in t['frequencies'])} Hz, f2/fmax and "
         f"f3/(m g) at {t['baseline_nu']:g} Hz; mean [95 % interval] over the packings (C: "
         f"geometric). The default's C here: {_iv(dc.get('value'), [dc.get('lo'), dc.get('hi')])}"
         f" (the paper: {t['C']:g}). C / C_default: Welch interval on the logs.", "",
         "| choice | value | packings | C | C / C_default | exponent of Δx_max in ν | f2 / fmax "
         "| f3 / (m g) |", "|---|---|---|---|---|---|---|---|"]
    for e in s["choices"]:
        for i, x in enumerate(e["values"]):
            dflt = " (default)" if e["variants"][i] == t["default"] else ""
            L.append(f"| {e['label']} | {_val(e, x)}{dflt} | {e['packings'][i]} | "
                     f"{_iv(e['C'][i], e['C_interval'][i])} | "
                     f"{_iv(e['C_ratio'][i], e['C_ratio_interval'][i], '.2f')} | "
                     f"{_iv(e['dx_exponent_nu'][i], e['dx_exponent_nu_interval'][i], '.2f')} | "
                     f"{_iv(e['f2_over_fmax'][i], e['f2_over_fmax_interval'][i])} | "
                     f"{_iv(e['f3_over_mg'][i], e['f3_over_mg_interval'][i])} |")
    L += ["", target_sentence(s["choices"], t), "",
          "![choices](figures/choices_grid.png)", "",
          "Tables: `tables/choices.csv` (per choice and value), `tables/choices_packings.csv` "
          "(per packing).", ""]
    return L


def table(entries) -> pd.DataFrame:
    rows = []
    for e in entries:
        for i, x in enumerate(e["values"]):
            r = {"parameter": e["parameter"], "value": x, "variant": e["variants"][i],
                 "packings": e["packings"][i]}
            for q in QUANTITIES:
                r[q] = e[q][i]
                r[q + "_lo"], r[q + "_hi"] = e[q + "_interval"][i]
            r["C_ratio"] = e["C_ratio"][i]
            r["C_ratio_lo"], r["C_ratio_hi"] = e["C_ratio_interval"][i]
            rows.append(r)
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------- figures
def plot_grid(entries, axs, target):
    """One column per choice, one row per quantity: mean and 95 % interval against the value,
    the default's value marked, the paper's C and exponent as dashed lines."""
    names = {"C": "C", "dx_exponent_nu": "exponent of Δx_max in ν", "f2_over_fmax": "f2 / fmax",
             "f3_over_mg": "f3 / (m g)"}
    for j, e in enumerate(entries):
        s = LABELS.get(e["parameter"], (None, "", 1.0))[2]
        x = s * np.array(e["values"], float)
        for i, q in enumerate(QUANTITIES):
            ax = axs[i][j]
            y = np.array(e[q], float)
            lo = np.array([a if a is not None else np.nan for a, _ in e[q + "_interval"]], float)
            hi = np.array([b if b is not None else np.nan for _, b in e[q + "_interval"]], float)
            err = np.where(np.isfinite([y - lo, hi - y]), [y - lo, hi - y], 0.0)
            ax.errorbar(x, y, yerr=err, fmt="o-", ms=4, lw=1, capsize=2, color="C0")
            d = [k for k, v in enumerate(e["variants"]) if v == target["default"]]
            ax.plot(x[d], y[d], "s", color="C3", ms=6, label="default")
            if q == "C":
                ax.axhline(target["C"], color="k", ls="--", lw=0.8, label="paper")
                ax.set_yscale("log")
            elif q == "dx_exponent_nu":
                ax.axhline(-2.0, color="k", ls="--", lw=0.8, label="paper")
            if i == len(QUANTITIES) - 1:
                ax.set_xlabel(e["label"] + (f" [{e['unit']}]" if e["unit"] else ""))
            if j == 0:
                ax.set_ylabel(names[q])
            if i == 0 and j == 0:
                ax.legend(fontsize=6)
    return axs


def figure_plan(s) -> list:
    entries = s["choices"]
    if not entries:
        return []
    n = len(entries)
    return [("choices_grid",
             lambda fig: plot_grid(entries, fig.subplots(len(QUANTITIES), n, squeeze=False),
                                   s["target"]), (3.0 * n + 1, 9))]


# ----------------------------------------------------------------------------- the kind
def section(res_all, res, study, summ) -> Section:
    """The choices kind's outputs: summary.json's `choices` (a list, one entry per parameter)
    and `choices_target`, tables/choices*.csv, the figure, the report's section."""
    cfg = study.analysis.get("choices", {})
    fr = tuple(study.analysis.get("nu_fit_range", [0.0, float("inf")]))
    s = summarize(res_all.runs, study.variants, cfg, fr)
    pp = s.pop("per_packing")
    cl = clean(s)
    return Section("choices", "The free choices behind C", s["choices"], report_lines(cl),
                   figure_plan(cl), {"choices": table(s["choices"]), "choices_packings": pp},
                   extra={"choices_target": s["target"]})


def headline(entries) -> list:
    return [f"{e['parameter']}: C = " + ", ".join(
        f"{c:.3g} at {x:g}" if _ok(c) else f"– at {x:g}" for x, c in zip(e["values"], e["C"]))
        for e in entries or []]


def default_runs(res_all, study):
    """The default variant's runs: what the generic summary (the paper's table) is made of."""
    return results.for_engine(res_all, study.analysis.get("choices", {}).get("default", "default"))


KIND = Kind("choices", "The free choices behind C", section, reference=default_runs,
            headline=headline)
