"""From a study's run directories to its tables and headline numbers.

Reads the run directories (either engine, the schema of ../shared/DESIGN.md), applies the pure
functions of `analysis`, `model` and `scaling`, and returns tidy tables:

    runs     one row per run: parameters, per-run means over the non-transient periods
             (cycle.run_summary), compaction (cycle.compaction), I_max, model k, k'
    periods  one row per (run, period): cycle.period_table + the model's k, k', rms_x
    points   one row per parameter point (ν, fmax, g): mean and 95 % interval over seeds

and `summary(...)`, the numbers of summary.json.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..analysis import cycle, model, scaling
from .forked import forked_map

PAPER = {   # the paper's values (../shared/PAPER.md)
    "dx_max_exponent_nu": -2.0, "v_max_exponent_nu": -1.0, "dx_max_exponent_fmax": -1.0,
    "dx_max_exponent_g": 2.0, "C": 0.04, "nu_c": 6.0, "eta_5hz": 0.009, "I_max": 0.02,
    "phi_initial": 0.75, "rho0": 0.77, "dphi_initial": 0.03, "drho_max_over_rho0": 1.5e-3,
}


def read_run(run_dir) -> dict:
    """params.json, run.json and timeseries.csv of one finished run directory."""
    d = Path(run_dir)
    rec = json.loads((d / "params.json").read_text())
    info = json.loads((d / "run.json").read_text()) if (d / "run.json").exists() else {}
    ts = pd.read_csv(d / "timeseries.csv")
    return {"dir": d, "record": rec, "params": rec["params"], "info": info, "ts": ts}


def in_sweep(table: pd.DataFrame, name: str) -> pd.DataFrame:
    """Rows of a runs or points table that belong to sweep `name` (column `sweeps`: names
    joined by ';'); an empty table stays empty."""
    if table.empty or "sweeps" not in table:
        return table.iloc[0:0]
    return table[table["sweeps"].str.split(";").apply(lambda s: name in s)]


def point_id(params: dict) -> str:
    """The same hash for runs of every engine at one parameter point (the seed left out)."""
    rest = {k: v for k, v in params.items() if k != "seed"}
    return hashlib.sha256(json.dumps(rest, sort_keys=True).encode()).hexdigest()[:12]


def analyse_run(run: dict, key: str, sweeps=(), label: str | None = None) -> tuple[dict, pd.DataFrame]:
    """The run's row of the runs table and its periods table; `label` is the study's name of
    its engine (default: the engine recorded in params.json)."""
    p, rec, ts = run["params"], run["record"], run["ts"]
    # drive_scaling "stress": params hold the forces applied to this packing (they differ from
    # seed to seed with the wall height); the point and the fmax column are the given ones
    drive = rec.get("drive") or {}
    given = dict(p, **drive["given"], drive_scaling="stress") if drive.get("scaling") == "stress" else p
    nu = float(p["nu"])
    per = cycle.period_table(ts, nu)
    fits = pd.DataFrame([model.fit_period(ts, row, p["wall_mass"], nu, p["fmax"], p["fmin"])
                         if not row["transient"] else {"period": int(row["period"]), **model.NAN_FIT}
                         for _, row in per.iterrows()])
    per = per.merge(fits, on="period", how="left")
    per.insert(0, "key", key)
    row = {"key": key, "engine": label or rec.get("engine", "?"), "solver": rec.get("engine", "?"),
           "point": point_id(given), "seed": int(p["seed"]),
           "sweeps": ";".join(sweeps), "nu": nu, "fmax": float(given["fmax"]),
           "fmin": float(given["fmin"]), "g": float(p["g"]), "duration": float(p["duration"]),
           "fmax_applied": float(p["fmax"]), "fmin_applied": float(p["fmin"]),
           "drive_factor": float(drive.get("factor", 1.0)),
           "total_mass": float(rec["total_mass"]), "wall_mass": float(p["wall_mass"]),
           "box_width": float(rec["box_width"]), "n_grains": int(rec.get("n_grains", 0))}
    for k in ("dt", "theta", "tol", "min_iter", "max_iter", "error_tol", "beta", "slop",
              "mu_gg", "mu_hwall", "mu_vwall"):
        if k in p:
            row[k] = p[k]
    row.update(cycle.run_summary(per))
    row.update(cycle.compaction(ts, nu))
    late = ts["t"] >= cycle.T_SKIP
    row["I_max"] = row["I_max_instant"] = float("nan")
    if "p" in ts and late.any() and ts["p"].notna().any():   # an engine may not record p
        I = cycle.inertia_number(ts, row["total_mass"], row["box_width"])
        Ii = cycle.inertia_number(ts, row["total_mass"], row["box_width"], pressure="instant")
        row["I_max"] = float(np.nanmax(I[late]))
        row["I_max_instant"] = float(np.nanmax(Ii[late]))
    steady = per[~per["transient"].astype(bool)]
    med = lambda c: float(steady[c].median()) if steady[c].notna().any() else float("nan")
    row["k"], row["k_prime"], row["k_u"] = med("k"), med("k_prime"), med("k_u")
    for c in MODEL_MEASURES:      # the model's fit, median over the run's periods
        row["model_" + c] = med(c)
    row["model_rms_over_dx"] = row["model_rms_x"]
    row["f2_over_fmax"] = row["f2"] / float(p["fmax"])
    row["f3_over_mg"] = row["f3"] / (float(rec["total_mass"]) * float(p["g"]))
    row["f1_over_mg"] = row["f1"] / (float(rec["total_mass"]) * float(p["g"]))
    row.update(cycle.solver_quality(ts, per))
    st = cycle.label_states(ts, per)
    act = (st == "active").to_numpy()
    d = ts["f_g"].to_numpy()[act] - ts["f"].to_numpy()[act]
    row["fg_minus_f_active"] = float(np.sqrt(np.nanmean(d ** 2))) if act.any() else float("nan")
    row["X"] = float(scaling.collapse_variable(row["total_mass"], row["g"], row["fmax_applied"], nu))
    row["wall_time_s"] = float(run["info"].get("wall_time_s", float("nan")))
    row["unconverged_steps"] = int(run["info"].get("unconverged_steps", 0))
    return row, per


@dataclass
class Results:
    runs: pd.DataFrame
    periods: pd.DataFrame
    points: pd.DataFrame
    missing: list
    run_dirs: dict = field(default_factory=dict)
    _ts: dict = field(default_factory=dict)
    labels: dict = field(default_factory=dict)     # key -> the study's engine label

    def ts(self, key) -> pd.DataFrame:
        if key not in self._ts:
            self._ts[key] = pd.read_csv(self.run_dirs[key] / "timeseries.csv")
        return self._ts[key]

    def select(self, **kw) -> pd.DataFrame:
        """Rows of the runs table at these parameter values (floats compared to 1e-9)."""
        m = np.ones(len(self.runs), bool)
        for k, v in kw.items():
            m &= np.isclose(self.runs[k].to_numpy(float), float(v), rtol=1e-9, atol=0)
        return self.runs[m]


def for_engine(res: Results, engine: str) -> Results:
    """The part of a study's results made by one engine."""
    runs = res.runs[res.runs["engine"] == engine].reset_index(drop=True)
    keys = set(runs["key"])
    periods = res.periods[res.periods["key"].isin(keys)].reset_index(drop=True)
    return Results(runs, periods, points_table(runs),
                   [k for k in res.missing if res.labels.get(k) == engine],
                   {k: d for k, d in res.run_dirs.items() if k in keys}, res._ts, res.labels)


# the model's measures of fit per period (model.fit_period), all relative (see its module)
MODEL_MEASURES = ("rms_x", "rms_x_active", "rms_x_passive", "rms_x_paper", "rms_x_passive_paper",
                  "rms_v", "rms_v_paper", "rms_fg", "rms_fg_paper", "rms_fg_x", "rms_x_active_lo",
                  "rms_x_passive_analytic")

POINT_COLUMNS = ["dx_max", "v_max", "v_max_active", "dt_r", "compaction", "eta", "rho0", "phi0",
                 "dphi_initial", "I_max", "f1", "f2", "f3", "k", "k_prime", "jammed_fraction",
                 "f2_over_fmax", "f3_over_mg", "f1_over_mg"]


def collect(specs, runs_dir, jobs: int = 1) -> Results:
    """Analyse every finished run of `specs` (RunSpec list) found under runs_dir, on `jobs`
    forked processes (the same tables as on one)."""
    missing, dirs, done = [], {}, []
    for s in specs:
        d = Path(runs_dir) / s.key
        if not (d / "DONE").exists():
            missing.append(s.key)
            continue
        dirs[s.key] = d
        done.append(s)

    def one(s):
        return analyse_run(read_run(dirs[s.key]), s.key, s.sweeps, s.label or s.engine)

    analysed = forked_map(one, done, jobs)
    runs = pd.DataFrame([row for row, _ in analysed])
    periods = pd.concat([per for _, per in analysed], ignore_index=True) if analysed else pd.DataFrame()
    return Results(runs, periods, points_table(runs), missing, dirs,
                   labels={s.key: s.label or s.engine for s in specs})


def points_table(runs: pd.DataFrame) -> pd.DataFrame:
    if runs.empty:
        return pd.DataFrame()
    out = []
    for (engine, nu, fmax, g), grp in runs.groupby(["engine", "nu", "fmax", "g"], sort=True):
        r = {"engine": engine, "nu": nu, "fmax": fmax, "g": g, "n_seeds": len(grp),
             "sweeps": ";".join(sorted({s for x in grp["sweeps"] for s in x.split(";") if s})),
             "X": float(grp["X"].mean())}
        for c in POINT_COLUMNS:
            mi = cycle.mean_interval(grp[c])
            r[c] = mi["mean"]
            r[c + "_lo"], r[c + "_hi"] = mi["lo"], mi["hi"]
            r[c + "_sem"] = float(grp[c].std(ddof=1) / np.sqrt(grp[c].notna().sum())) if grp[c].notna().sum() > 1 else float("nan")
        out.append(r)
    return pd.DataFrame(out)


def ensemble_inertia_max(res, runs) -> float:
    """max over t ≥ t_skip of I(t) computed from the ensemble-mean x, v and p of `runs` (the
    paper's figs 2 and 8 are ensemble means over seven packings); NaN without a p column."""
    if not all("p" in res.ts(k) for k in runs["key"]):
        return float("nan")
    ens = cycle.ensemble_mean([res.ts(k) for k in runs["key"]], ["x", "v", "p"])
    e = pd.DataFrame({"t": ens["t"], "x": ens["x_mean"], "v": ens["v_mean"], "p": ens["p_mean"]})
    I = cycle.inertia_number(e, float(runs["total_mass"].iloc[0]), float(runs["box_width"].iloc[0]))
    late = e["t"] >= cycle.T_SKIP
    return float(np.nanmax(I[late])) if late.any() else float("nan")


def _iv(d, value="mean", lo="lo", hi="hi", **extra):
    return {"value": d[value], "interval": [d[lo], d[hi]], **extra}


def _fit_entry(fit, paper=None, **extra):
    lo, hi = fit["exponent_ci"]
    return {"value": fit["exponent"], "interval": [lo, hi], "n": fit["n"], "r2": fit["r2"], **extra}


def floor_ratio(nu_runs: pd.DataFrame, nu_lo: float, nu_hi: float) -> dict:
    """{'dx_max_ratio_hi_lo': ...}: Δx_max(ν_hi)/Δx_max(ν_lo) per packing (same seed), its mean
    and 95 % interval, beside ν⁻²'s (ν_lo/ν_hi)². {} when either frequency was not run."""
    a = nu_runs[np.isclose(nu_runs["nu"], nu_lo)].set_index("seed")["dx_max"]
    b = nu_runs[np.isclose(nu_runs["nu"], nu_hi)].set_index("seed")["dx_max"]
    q = (b / a.reindex(b.index)).dropna()
    if not len(q):
        return {}
    return {"dx_max_ratio_hi_lo": _iv(cycle.mean_interval(q.to_numpy()), n=int(len(q)),
                                      nu=[float(nu_hi), float(nu_lo)],
                                      nu_minus2=float((nu_lo / nu_hi) ** 2))}


def summary(res: Results, study_analysis: dict) -> dict:
    """The headline numbers with their 95 % intervals (summary.json)."""
    runs = res.runs
    base = study_analysis.get("baseline", {"nu": 5.0, "fmax": 2.0e4, "g": 9.81})
    lo_nu, hi_nu = study_analysis.get("nu_fit_range", [0.0, np.inf])
    out = {}
    nu_runs = in_sweep(runs, "nu")
    nu_fit = nu_runs[(nu_runs["nu"] >= lo_nu - 1e-9) & (nu_runs["nu"] <= hi_nu + 1e-9)]
    rng = {"nu_range_hz": [float(nu_fit["nu"].min()), float(nu_fit["nu"].max())]} if len(nu_fit) else {}
    out["dx_max_exponent_nu"] = _fit_entry(scaling.power_law(nu_fit["nu"], nu_fit["dx_max"]), **rng)
    out["v_max_exponent_nu"] = _fit_entry(scaling.power_law(nu_fit["nu"], nu_fit["v_max"]), **rng)
    out.update(floor_ratio(nu_runs, *study_analysis.get("floor_ratio", [20.0, 60.0])))
    fr = in_sweep(runs, "fmax")
    out["dx_max_exponent_fmax"] = _fit_entry(scaling.power_law(fr["fmax"], fr["dx_max"]))
    out["f2_exponent_fmax"] = _fit_entry(scaling.power_law(fr["fmax"], fr["f2"]))
    out["f3_exponent_fmax"] = _fit_entry(scaling.power_law(fr["fmax"], fr["f3"]))
    gr = in_sweep(runs, "g")
    out["dx_max_exponent_g"] = _fit_entry(scaling.power_law(gr["g"], gr["dx_max"]))
    out["f3_exponent_g"] = _fit_entry(scaling.power_law(gr["g"], gr["f3"]))
    coll = pd.concat([nu_fit, fr, gr]).drop_duplicates("key")
    c = scaling.collapse_constant(coll["X"], coll["dx_max"])
    out["C"] = {"value": c["C"], "interval": list(c["C_ci"]), "n": c["n"],
                "slope": c["slope"], "slope_interval": list(c.get("slope_ci", (np.nan, np.nan)))}
    pts = res.points
    nu_pts = in_sweep(pts, "nu")
    eta_fit = scaling.fit_eta(nu_pts["nu"], nu_pts["eta"],
                              sigma=nu_pts["eta_sem"] if nu_pts["eta_sem"].notna().all() else None)
    f1_, f2_ = eta_fit["form1"], eta_fit["form2"]
    out["nu_c"] = {"value": f1_["nu_c"], "interval": list(f1_["nu_c_ci"]), "form": 1,
                   "drho_max_over_rho0": f1_["a"]}
    out["drho_max_over_rho0"] = {"value": f1_["a"], "interval": list(f1_["a_ci"]), "form": 1}
    out["nu_c_form2"] = {"value": f2_["nu_c"], "interval": list(f2_["nu_c_ci"]), "form": 2,
                         "drho_max_over_rho0": f2_["a"],
                         "drho_max_over_rho0_interval": list(f2_["a_ci"])}
    b = res.select(**base)
    for name, col in (("eta_5hz", "eta"), ("I_max", "I_max"), ("I_max_instant", "I_max_instant"),
                      ("phi_initial", "phi0"), ("rho0", "rho0"), ("dphi_initial", "dphi_initial"),
                      ("f1", "f1"), ("f2", "f2"), ("f3", "f3"),
                      ("dx_max_5hz", "dx_max"), ("v_max_5hz", "v_max"), ("dt_r_5hz", "dt_r"),
                      ("compaction_per_period_5hz", "compaction"),
                      ("jammed_fraction_5hz", "jammed_fraction"),
                      ("dphi_active_5hz", "dphi_active"), ("dphi_passive_5hz", "dphi_passive"),
                      ("fg_minus_f_active", "fg_minus_f_active")):
        out[name] = _iv(cycle.mean_interval(b[col]), n=int(b[col].notna().sum()))
    out["I_max_per_run"] = out.pop("I_max")
    if len(b):
        out["I_max_per_run"]["max_over_runs"] = float(b["I_max"].max())
        out["I_max"] = {"value": ensemble_inertia_max(res, b), "interval": [None, None],
                        "n": int(len(b)), "of": "ensemble-mean x(t), v(t), p(t) of the baseline"}
    out["parameters"] = {"baseline": base, "nu_fit_range": [lo_nu, hi_nu],
                         "n_runs": int(len(runs)), "missing_runs": res.missing}
    return out
