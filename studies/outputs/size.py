"""The paper's laws against the box size (issue #13): a size study's runs, per (variant, number
of grains N), reduced to the paper's quantities with 95 % intervals over the packings, the
ratios between the largest and the smallest box that answer whether the laws depend on the
size, the figures of each quantity against N, and the report's section.

Pure functions of the runs table (one row per run; `engine` is the variant's name, `n_grains`
the packing's size, as params.json records it). Every quantity is first measured on each
packing (a packing is one seed at one size; the packings of two sizes are unrelated, so nothing
is paired across sizes):

    C               Δx_max = C (m g / fmax)(g / ν²): the geometric mean of Δx_max / X over the
                    packing's frequencies in the fit range (scaling.collapse_constant); m and
                    fmax those of the packing (fmax applied: the stress variant's is scaled)
    dx_exponent_nu  exponent of Δx_max in ν over those frequencies (scaling.power_law)
    v_exponent_nu   the same for v_max
    dt_r, v_max, eta, rho0, dx_max   at the baseline frequency (cycle.run_summary/compaction)

then averaged over the packings of a (variant, N): mean and Student-t interval (C: in log, a
geometric mean). summary.json's `size`: `by_n`, one entry per (N, variant) with {value, lo, hi}
per quantity; `answers`, per variant and quantity the largest box against the smallest (a
ratio, or a difference for the exponents) with its interval and whether it excludes no change.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats

from ..analysis import cycle, scaling
from . import results
from .figures import log_axes
from .section import Kind, Section, clean

QUANTITIES = {   # name: (label, unit, scale to the unit, how the largest box is compared)
    "C": ("C", "", 1.0, "ratio"),
    "dx_exponent_nu": ("exponent of Δx_max in ν", "", 1.0, "difference"),
    "v_exponent_nu": ("exponent of v_max in ν", "", 1.0, "difference"),
    "dt_r": ("δt_r", "ms", 1e3, "ratio"),
    "v_max": ("v_max", "mm/s", 1e3, "ratio"),
    "eta": ("η", "1/s", 1.0, "ratio"),
    "rho0": ("ρ0", "", 1.0, "ratio"),
    "dx_max": ("Δx_max", "µm", 1e6, "ratio"),
}
PAPER_LAW = {"C": "a constant (≈ 0.04)", "dx_exponent_nu": "−2", "v_exponent_nu": "−1"}


def per_packing(runs: pd.DataFrame, fit_range=(0.0, np.inf), baseline_nu: float = 5.0) -> pd.DataFrame:
    """One row per (variant, n_grains, seed): the quantities of the module's doc measured on
    that packing, with the drive applied at the baseline frequency."""
    return scaling.per_packing(runs, ("engine", "n_grains", "seed"), fit_range, baseline_nu,
                               BASELINE_COLUMNS).rename(columns={"engine": "variant"})


BASELINE_COLUMNS = ("dt_r", "v_max", "eta", "rho0", "dx_max", "fmax_applied", "wall_mass",
                    "drive_factor", "total_mass", "box_width")
_interval = scaling.interval


def by_n(pp: pd.DataFrame) -> list:
    """summary.json's `by_n`: per (N, variant) every quantity as {value, lo, hi, n} over the
    packings, the number of packings and the drive applied at the baseline."""
    out = []
    for (n, v), grp in pp.groupby(["n_grains", "variant"], sort=True):
        e = {"n_grains": int(n), "variant": v, "n_packings": int(len(grp)),
             "fmax_applied": float(grp["fmax_applied"].mean()),
             "wall_mass": float(grp["wall_mass"].mean()),
             "drive_factor": float(grp["drive_factor"].mean()),
             "total_mass": float(grp["total_mass"].mean()), "box_width": float(grp["box_width"].mean())}
        for q in QUANTITIES:
            e[q] = _interval(grp[q], geometric=(q == "C"))
        e["eta_5hz"] = e["eta"]     # the name (η at the baseline frequency)
        out.append(e)
    return out


_welch = scaling.welch


def compare(pp: pd.DataFrame, variant: str, q: str, n_hi: int, n_lo: int) -> dict:
    """q of the n_hi box against the n_lo box for one variant: a ratio (C: of geometric means;
    otherwise of arithmetic means, its interval by the delta method on the log) or, for the
    exponents, a difference; `excludes` says whether the interval leaves out no change."""
    kind = QUANTITIES[q][3]
    a = pp[(pp["variant"] == variant) & (pp["n_grains"] == n_hi)][q].to_numpy(float)
    b = pp[(pp["variant"] == variant) & (pp["n_grains"] == n_lo)][q].to_numpy(float)
    base = {"kind": kind, "n_hi": int(n_hi), "n_lo": int(n_lo),
            "packings": [int(np.isfinite(a).sum()), int(np.isfinite(b).sum())]}
    if kind == "difference":
        d, lo, hi = _welch(a, b)
        none = 0.0
    elif q == "C":
        d, lo, hi = (math.exp(x) if math.isfinite(x) else x for x in _welch(a, b, log=True))
        none = 1.0
    else:   # ratio of means; the interval of ln(ma/mb) from the two standard errors
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        if not len(a) or not len(b) or b.mean() == 0:
            return {**base, "value": float("nan"), "lo": float("nan"), "hi": float("nan"),
                    "excludes": None}
        ma, mb = a.mean(), b.mean()
        d, lo, hi = float(ma / mb), float("nan"), float("nan")
        if len(a) > 1 and len(b) > 1 and ma > 0 and mb > 0:
            va, vb = a.var(ddof=1) / len(a) / ma ** 2, b.var(ddof=1) / len(b) / mb ** 2
            dof = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1)) if va + vb else 1e9
            h = float(stats.t.ppf(0.975, dof)) * math.sqrt(va + vb)
            lo, hi = d * math.exp(-h), d * math.exp(h)
        none = 1.0
    ok = math.isfinite(lo) and math.isfinite(hi)
    return {**base, "value": d, "lo": lo, "hi": hi,
            "excludes": (not (lo <= none <= hi)) if ok else None}


def trend(pp: pd.DataFrame, variant: str, q: str = "C") -> dict:
    """q ∝ N^a over the packings of every size of one variant: a and its 95 % interval."""
    g = pp[pp["variant"] == variant]
    f = scaling.power_law(g["n_grains"], g[q])
    return {"value": f["exponent"], "lo": f["exponent_ci"][0], "hi": f["exponent_ci"][1],
            "n": f["n"]}


def summarize(runs: pd.DataFrame, cfg: dict, fit_range=(0.0, np.inf)) -> dict:
    """summary.json's `size` (see the module's doc)."""
    bnu = float(cfg.get("baseline_nu", 5.0))
    pp = per_packing(runs, fit_range, bnu)
    sizes = sorted(int(n) for n in pp["n_grains"].unique())
    variants = list(dict.fromkeys(runs["engine"]))
    lo, hi = fit_range
    nus = sorted(float(x) for x in runs["nu"].unique() if lo - 1e-9 <= x <= hi + 1e-9)
    out = {"baseline_nu": bnu, "fit_range": list(fit_range), "nus": nus, "sizes": sizes,
           "variants": variants,
           "reference": cfg.get("reference", variants[0]), "by_n": by_n(pp), "answers": {}}
    if len(sizes) > 1:
        for v in variants:
            out["answers"][v] = {q: compare(pp, v, q, sizes[-1], sizes[0]) for q in QUANTITIES}
            out["answers"][v]["C_exponent_n"] = trend(pp, v, "C")
    return out


def reference(res, cfg: dict) -> "results.Results":
    """The runs of the reference variant on the smallest box (the paper's): what the generic
    summary and figures are made of."""
    r = res.runs
    v = cfg.get("reference", r["engine"].iloc[0])
    keys = set(r[(r["engine"] == v) & (r["n_grains"] == r["n_grains"].min())]["key"])
    sub = r[r["key"].isin(keys)].reset_index(drop=True)
    return results.Results(sub, res.periods[res.periods["key"].isin(keys)].reset_index(drop=True),
                           results.points_table(sub), [], {k: d for k, d in res.run_dirs.items()
                                                           if k in keys}, res._ts, res.labels)


def tables(runs: pd.DataFrame, size: dict, fit_range) -> dict:
    """tables/size.csv (one row per N and variant, q, q_lo, q_hi) and size_packings.csv."""
    flat = []
    for e in size["by_n"]:
        row = {k: v for k, v in e.items() if not isinstance(v, dict)}
        for q in QUANTITIES:
            row[q], row[q + "_lo"], row[q + "_hi"] = e[q]["value"], e[q]["lo"], e[q]["hi"]
        flat.append(row)
    return {"size": pd.DataFrame(flat),
            "size_packings": per_packing(runs, fit_range, size["baseline_nu"])}


# ----------------------------------------------------------------------------- figures
def plot_against_n(size, ax, q):
    """One quantity against N per variant: mean and 95 % interval over the packings."""
    label, unit, scale, _ = QUANTITIES[q]
    for i, v in enumerate(size["variants"]):
        es = [e for e in size["by_n"] if e["variant"] == v]
        n = np.array([e["n_grains"] for e in es], float) * (1 + 0.03 * (i - 0.5))
        y = np.array([e[q]["value"] for e in es], float) * scale
        lo = np.array([e[q]["lo"] for e in es], float) * scale
        hi = np.array([e[q]["hi"] for e in es], float) * scale
        err = np.where(np.isfinite([y - lo, hi - y]), [y - lo, hi - y], 0.0)
        ax.errorbar(n, y, yerr=err, fmt="os"[i % 2] + "-", ms=4, lw=1, capsize=2, color=f"C{i}",
                    label=v)
    if q == "dx_exponent_nu":
        ax.axhline(-2.0, color="k", ls="--", lw=0.8, label="paper")
    elif q == "v_exponent_nu":
        ax.axhline(-1.0, color="k", ls="--", lw=0.8, label="paper")
    if q == "C":     # a geometric mean: its interval is symmetric in log
        ax.set_yscale("log")
    ax.set_xscale("log")
    ax.set_xticks(size["sizes"], [str(n) for n in size["sizes"]])
    ax.minorticks_off()
    ax.set_xlabel("N grains")
    where = "" if q in ("C", "dx_exponent_nu", "v_exponent_nu") else f" at {size['baseline_nu']:g} Hz"
    ax.set_ylabel(label + (f" [{unit}]" if unit else "") + where)
    ax.legend(fontsize=7)
    return ax


def plot_dx_nu(runs, ax):
    """Δx_max against ν per (variant, N): mean over the packings and 95 % interval."""
    sizes = sorted(runs["n_grains"].unique())
    for i, (v, g) in enumerate(runs.groupby("engine", sort=False)):
        for j, n in enumerate(sizes):
            e = g[g["n_grains"] == n].groupby("nu")["dx_max"].apply(
                lambda x: pd.Series(cycle.mean_interval(x))).unstack()
            if e.empty:
                continue
            err = np.vstack([e["mean"] - e["lo"], e["hi"] - e["mean"]])
            ax.errorbar(e.index, 1e6 * e["mean"], yerr=1e6 * np.where(np.isfinite(err), err, 0),
                        fmt="os^D"[j % 4] + ("-" if i == 0 else ":"), ms=4, lw=1, capsize=2,
                        color=f"C{j}", label=f"{v}, N = {n}")
    return log_axes(ax, "ν [Hz]", "Δx_max [µm]")


def plot_collapse(runs, ax):
    """Δx_max against X = (m g / fmax)(g / ν²) of every run, per (variant, N), with C X of the
    paper (C = 0.04)."""
    sizes = sorted(runs["n_grains"].unique())
    for i, (v, g) in enumerate(runs.groupby("engine", sort=False)):
        for j, n in enumerate(sizes):
            s = g[g["n_grains"] == n]
            ax.scatter(s["X"], s["dx_max"], s=14, marker="os^D"[j % 4], color=f"C{j}",
                       facecolors="none" if i else None, label=f"{v}, N = {n}")
    x = np.geomspace(runs["X"].min(), runs["X"].max(), 10)
    ax.plot(x, 0.04 * x, "k--", lw=0.8, label="0.04 X (paper)")
    return log_axes(ax, "X = (m g / fmax)(g / ν²) [m]", "Δx_max [m]")


def figure_plan(runs, size):
    def laws(fig):
        axes = fig.subplots(2, 3).ravel()
        for ax, q in zip(axes, ("C", "dx_exponent_nu", "dt_r", "v_max", "eta", "rho0")):
            plot_against_n(size, ax, q)
    one = lambda fn: (lambda fig: fn(runs, fig.add_subplot(111)))
    return [("size_laws", laws, (13, 7)), ("size_dx_nu", one(plot_dx_nu), (7, 5)),
            ("size_collapse", one(plot_collapse), (7, 5))]


# ----------------------------------------------------------------------------- report
def _ok(x):
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def _e(e, scale=1.0, spec=".3g"):
    if not e or not _ok(e.get("value")):
        return "–"
    s = format(scale * e["value"], spec)
    if _ok(e.get("lo")) and _ok(e.get("hi")):
        s += f" [{format(scale * e['lo'], spec)}, {format(scale * e['hi'], spec)}]"
    return s


def answer_words(q, a, baseline_nu) -> str:
    """One line: q of the largest box against the smallest, with the verdict."""
    label = QUANTITIES[q][0] + ("" if q in PAPER_LAW else f" at {baseline_nu:g} Hz")
    if not _ok(a.get("value")):
        return f"- {label}: not measured at both sizes."
    what = "−" if a["kind"] == "difference" else "/"
    s = (f"- {label}: N = {a['n_hi']} {what} N = {a['n_lo']} = {_e(a, spec='.3g')} "
         f"({a['packings'][0]} and {a['packings'][1]} packings): ")
    none = "0" if a["kind"] == "difference" else "1"
    if a.get("excludes") is None:
        return s + "no interval (fewer than two packings at a size)."
    if a["excludes"]:
        return s + f"the interval excludes {none}: it depends on the box size."
    if a["kind"] == "difference":
        bound = f"{max(abs(a['lo']), abs(a['hi'])):.2g}"
    elif a["lo"] > 0.5 and a["hi"] < 2.0:
        bound = f"{100 * max(1 - a['lo'], a['hi'] - 1):.0f} %"
    else:
        bound = f"a factor {max(a['hi'], 1 / a['lo'] if a['lo'] > 0 else math.inf):.2g}"
    return s + f"the interval includes {none}: no size effect resolved (at most {bound})."


def report_lines(size) -> list:
    """The report's `Size effect` section (size: summarize's dict, NaN as None)."""
    bnu = size["baseline_nu"]
    L = [f"Boxes of {', '.join(map(str, size['sizes']))} grains with the paper's aspect ratio; "
         "variants: " + ", ".join(f"`{v}`" for v in size["variants"]) + " (in `size.toml`, "
         "`force`: the paper's fmax and wall mass in every box; `stress`: both scaled with the "
         "wall's height, the same stress on D). Every quantity is measured per packing, then mean [95 % interval] over "
         f"the packings; C and the ν exponents over ν = "
         f"{', '.join(f'{x:g}' for x in size.get('nus', []))} Hz, the others at {bnu:g} Hz.", "",
         "| variant | N | packings | fmax applied [N] | C | exponent of Δx_max in ν | "
         "exponent of v_max in ν | δt_r [ms] | v_max [mm/s] | η [1/s] | ρ0 |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in sorted(size["by_n"], key=lambda e: (e["variant"], e["n_grains"])):
        L.append(f"| `{e['variant']}` | {e['n_grains']} | {e['n_packings']} | "
                 f"{e['fmax_applied']:.4g} | {_e(e['C'])} | {_e(e['dx_exponent_nu'])} | "
                 f"{_e(e['v_exponent_nu'])} | {_e(e['dt_r'], 1e3)} | {_e(e['v_max'], 1e3)} | "
                 f"{_e(e['eta'])} | {_e(e['rho0'], spec='.4g')} |")
    L += ["", "Do the paper's laws depend on the box size? The largest box against the smallest, "
          "per variant (a ratio, or a difference for the exponents; Welch 95 % intervals over "
          "the packings, which are not paired across sizes):", ""]
    for v, ans in size.get("answers", {}).items():
        L.append(f"`{v}`:")
        L.append("")
        L += [answer_words(q, ans[q], bnu) for q in QUANTITIES]
        t = ans.get("C_exponent_n")
        if t and _ok(t.get("value")):
            L.append(f"- C ∝ N^a over all sizes: a = {_e(t)} ({t['n']} packings).")
        L.append("")
    if not size.get("answers"):
        L += ["Only one box size ran: nothing to compare.", ""]
    L += ["![laws against N](figures/size_laws.png)", "![dx_max(nu) per N](figures/size_dx_nu.png)",
          "![collapse](figures/size_collapse.png)", "",
          "Tables: `tables/size.csv` (per variant and N), `tables/size_packings.csv` (per packing).",
          "The table *Paper against ours* above is the reference variant on the smallest box.", ""]
    return L


def section(res_all, res, study, summ) -> Section:
    """The size kind's outputs: summary.json's `size`, tables/size*.csv, the figures, the
    report's section."""
    cfg = study.analysis.get("size", {})
    fr = tuple(study.analysis.get("nu_fit_range", [0.0, float("inf")]))
    size = summarize(res_all.runs, cfg, fr)
    return Section("size", "Size effect", size, report_lines(clean(size)),
                   figure_plan(res_all.runs, size), tables(res_all.runs, size, fr))


def headline(size) -> list:
    return [f"{v}: C(N = {a['C']['n_hi']}) / C(N = {a['C']['n_lo']}) = {a['C']['value']:.3g}"
            for v, a in (size or {}).get("answers", {}).items()]


KIND = Kind("size", "Size effect", section,
            reference=lambda res_all, study: reference(res_all, study.analysis["size"]),
            headline=headline)
