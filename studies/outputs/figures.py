"""The study's figures (the paper's 2–21), one function per panel: plot_x(res, ax, ...) -> ax.

`write_figures(res, summary, analysis_cfg, out_dir)` is the one entry point that writes files
(PNG and PDF, atomically); nothing here calls plt.show().
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..analysis import cycle, scaling  # noqa: E402
from . import wallmodel  # noqa: E402
from .forked import forked_map  # noqa: E402
from .results import in_sweep  # noqa: E402

STATE_COLORS = {"jammed": "0.5", "active": "C3", "passive": "C0", "transient": "0.8",
                "unknown": "0.8"}


# ----------------------------------------------------------------------------- helpers
def log_axes(ax, xlabel, ylabel, ncol=2, fontsize=6):
    """The finish of a log–log plot: both scales logarithmic, the labels, a small legend."""
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=fontsize, ncol=ncol)
    return ax


def _baseline_runs(res, base):
    return res.select(**base).sort_values("seed")


def _first(res, base):
    b = _baseline_runs(res, base)
    if b.empty:
        raise LookupError("no baseline run")
    return b.iloc[0]


def _steady_period(res, key, which=1):
    """A complete, non-transient period of the run (the `which`-th one), or None."""
    per = res.periods[(res.periods["key"] == key) & ~res.periods["transient"].astype(bool)]
    per = per.dropna(subset=["t_a", "t_b", "t_c"])
    if per.empty:
        return None
    return per.iloc[min(which, len(per) - 1)]


def _window(ts, p):
    return ts[(ts["t"] >= p["t_start"]) & (ts["t"] < p["t_end"])]


# ----------------------------------------------------------------------------- figs 2–5
def plot_x(res, ax, base):
    """Fig 2 (top): ensemble-mean x(t) of wall D with its ±1 s.d. band."""
    b = _baseline_runs(res, base)
    ens = cycle.ensemble_mean([res.ts(k) for k in b["key"]], ["x"])
    ax.fill_between(ens["t"], 1e3 * (ens["x_mean"] - ens["x_std"]),
                    1e3 * (ens["x_mean"] + ens["x_std"]), color="C0", alpha=0.25, lw=0)
    ax.plot(ens["t"], 1e3 * ens["x_mean"], "C0", lw=1.2, label=f"mean of {len(b)} packings")
    ax.set_ylabel("x [mm]")
    ax.legend(loc="upper right", fontsize=8)
    return ax


def plot_force(res, ax, base):
    row = _first(res, base)
    ts = res.ts(row["key"])
    ax.plot(ts["t"], 1e-3 * ts["f"], "k", lw=1)
    ax.set_ylabel("f [kN]")
    ax.set_xlabel("t [s]")
    return ax


def plot_period_zoom(res, ax, base):
    """Fig 3: one period of one run with x_j, (a), (b), (c), Δx_max, δt_r marked."""
    row = _first(res, base)
    ts = res.ts(row["key"])
    p = _steady_period(res, row["key"])
    w = _window(ts, p)
    ax.plot(w["t"], 1e3 * w["x"], "C0")
    for tag, tc, xc in (("a", p["t_a"], p["x_j"]), ("b", p["t_b"], p["x_b"]),
                        ("c", p["t_c"], p["x_j_next"])):
        ax.plot(tc, 1e3 * xc, "ko", ms=4)
        ax.annotate(tag, (tc, 1e3 * xc), textcoords="offset points", xytext=(4, 4))
    ax.axhline(1e3 * p["x_j"], color="0.5", ls=":", lw=0.8)
    ax.annotate(f"x_j; Δx_max = {1e3 * p['dx_max']:.3f} mm, δt_r = {1e3 * p['dt_r']:.1f} ms",
                (w["t"].iloc[0], 1e3 * p["x_j"]), textcoords="offset points", xytext=(2, -12),
                fontsize=8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("x [mm]")
    ax2 = ax.twinx()
    ax2.plot(w["t"], 1e-3 * w["f"], "k", lw=0.6, alpha=0.5)
    ax2.set_ylabel("f [kN]")
    return ax


def plot_fg_t(res, ax, base):
    """Fig 4: f_g(t) and f(t)."""
    row = _first(res, base)
    ts = res.ts(row["key"])
    ax.plot(ts["t"], 1e-3 * ts["f"], color="0.6", lw=2.5, label="f (applied)")
    ax.plot(ts["t"], 1e-3 * ts["f_g"], "C3", lw=0.7, label="f_g (grains on D)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("force [kN]")
    ax.legend(fontsize=8)
    return ax


def _states(res, key):
    ts = res.ts(key)
    per = res.periods[res.periods["key"] == key]
    return ts, cycle.label_states(ts, per)


def plot_fg_vs(res, ax, base, var="x", n_periods=4):
    """Fig 5: f_g vs x (var='x') or vs v (var='v') over four periods, by state."""
    row = _first(res, base)
    ts, st = _states(res, row["key"])
    m = st != "transient"
    t0 = ts["t"][m].min()
    m &= ts["t"] < t0 + n_periods / row["nu"]
    scale = 1e3
    for s, c in STATE_COLORS.items():
        mm = m & (st == s)
        if mm.any():
            ax.plot(scale * ts[var][mm], 1e-3 * ts["f_g"][mm], ".", ms=1.5, color=c, label=s)
    ax.set_xlabel("x [mm]" if var == "x" else "v [mm/s]")
    ax.set_ylabel("f_g [kN]")
    ax.legend(fontsize=7, markerscale=5)
    return ax


def _frames_period(res, base):
    from ..views.snapshots import load_frames, nearest
    row = _first(res, base)
    p = _steady_period(res, row["key"])
    fr = load_frames(res.run_dirs[row["key"]])
    return fr, p, nearest


def force_anisotropy(c) -> float:
    """Σ fn nx² / Σ fn ny² of a snapshot's contacts: > 1 when the chains run horizontally."""
    fn = np.asarray(c["fn"], float)
    return float(np.sum(fn * c["nx"] ** 2) / max(np.sum(fn * c["ny"] ** 2), 1e-300))


def plot_displacement_field(res, ax, base):
    """Fig 6: grain displacements over one period (arrows from the centres at the period's
    start to its end, scaled up), over the packing at the start."""
    from ..views.pictures import draw_packing
    fr, p, nearest = _frames_period(res, base)
    i0, i1 = nearest(fr, p["t_start"]), nearest(fr, p["t_end"])
    draw_packing(ax, fr, i0, color_by=None, forces=False)
    q0, q1 = fr.q[i0], fr.q[i1]
    d = q1[:, :2] - q0[:, :2]
    dref = float(np.percentile(np.hypot(d[:, 0], d[:, 1]), 90)) or 1.0
    scale = 0.02 / dref          # the 90th-percentile displacement drawn 2 cm long
    ax.quiver(q0[:, 0], q0[:, 1], d[:, 0] * scale, d[:, 1] * scale, angles="xy",
              scale_units="xy", scale=1, color="C3", width=0.004, zorder=5)
    r = q0[:, :2] - q0[:, :2].mean(0)
    spin = float(np.sum(r[:, 0] * d[:, 1] - r[:, 1] * d[:, 0]))   # Σ r × d (z component)
    ax.set_title(f"t = {fr.t[i0]:.3f} → {fr.t[i1]:.3f} s; arrows ×{scale:.0f}; "
                 f"{'clockwise' if spin < 0 else 'counter-clockwise'} net circulation", fontsize=8)
    ax.set_aspect("equal")
    ax.set_axis_off()
    return ax


def plot_force_networks(res, axs, base):
    """Fig 7: normal force network (line width ∝ fn, one scale) in the passive/jammed state
    (at the force maximum that ends the period) and in the active state (mid-extension)."""
    from ..views.pictures import draw_packing, largest_chain
    fr, p, nearest = _frames_period(res, base)
    i_pas = nearest(fr, p["t_end"])
    i_act = nearest(fr, 0.5 * (p["t_a"] + p["t_b"]))
    fs = largest_chain(fr, [i_pas, i_act])
    for ax, i, name in ((axs[0], i_pas, "passive (jammed, f = fmax)"), (axs[1], i_act, "active")):
        draw_packing(ax, fr, i, color_by=None, forces=True, force_scale=fs)
        ax.set_title(f"{name}, t = {fr.t[i]:.3f} s; Σfn·nx²/Σfn·ny² = "
                     f"{force_anisotropy(fr.contacts(i)):.2f}", fontsize=8)
        ax.set_aspect("equal")
        ax.set_axis_off()
    return axs


def plot_inertia(res, ax, base, n_periods=5):
    """Fig 8: inertia number I(t) over five periods (p = the run's mean pressure)."""
    row = _first(res, base)
    ts = res.ts(row["key"])
    I = cycle.inertia_number(ts, row["total_mass"], row["box_width"])
    Ii = cycle.inertia_number(ts, row["total_mass"], row["box_width"], pressure="instant")
    m = ts["t"] <= n_periods / row["nu"] + 1e-9
    ax.plot(ts["t"][m], I[m], "C0", lw=0.8, label="p = run mean (paper)")
    ax.plot(ts["t"][m], Ii[m], "C1", lw=0.5, alpha=0.7, label="p = p(t)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("I")
    ax.set_yscale("log")
    ax.set_ylim(1e-5, None)
    ax.legend(fontsize=8)
    return ax


# ----------------------------------------------------------------------------- figs 13–16
def plot_drho(res, ax, base):
    """Fig 13: Δρ(t) = φ(t) − φ(0) in the control volume, ensemble mean ± s.d."""
    b = _baseline_runs(res, base)
    tabs = []
    for k in b["key"]:
        ts = res.ts(k).copy()
        ts["drho"] = ts["phi"] - ts["phi"].iloc[0]
        tabs.append(ts)
    ens = cycle.ensemble_mean(tabs, ["drho"])
    ax.fill_between(ens["t"], ens["drho_mean"] - ens["drho_std"],
                    ens["drho_mean"] + ens["drho_std"], color="C2", alpha=0.25, lw=0)
    ax.plot(ens["t"], ens["drho_mean"], "C2")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("Δρ")
    return ax


def plot_xj(res, ax, base, freqs):
    """Fig 14: jamming position x_j per period for several frequencies, from each run's first
    steady period (the packings' widths after the initial contraction differ by millimetres)."""
    per = res.periods[~res.periods["transient"].astype(bool)]
    for i, nu in enumerate(freqs):
        keys = res.select(**{**base, "nu": nu})["key"]
        pp = per[per["key"].isin(keys)].dropna(subset=["x_j"])
        if pp.empty:
            continue
        pp = pp.assign(rel=pp["x_j"] - pp.groupby("key")["x_j"].transform("first"))
        m = pp.groupby("period").agg(t=("t_a", "mean"), x=("rel", "mean"), s=("rel", "sem"))
        ax.errorbar(m["t"], 1e3 * m["x"], yerr=1e3 * m["s"].fillna(0), fmt="o-", ms=3,
                    color=f"C{i}", label=f"{nu:g} Hz", capsize=2)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("x_j − x_j(first steady period) [mm], mean ± s.e.")
    ax.legend(fontsize=8)
    return ax


def plot_drho_x(res, ax, base):
    """Fig 15: Δρ vs x over the steady periods: compaction on extension, decompaction on
    contraction."""
    row = _first(res, base)
    ts, st = _states(res, row["key"])
    d = ts["phi"] - ts["phi"].iloc[0]
    for s in ("jammed", "active", "passive"):
        m = st == s
        ax.plot(1e3 * ts["x"][m], d[m], ".", ms=1.5, color=STATE_COLORS[s], label=s)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("Δρ")
    ax.legend(fontsize=7, markerscale=5)
    return ax


def plot_phase_scaled(res, ax, base, freqs):
    """Fig 16: phase trajectories (v ν, (x − x_j) ν²) for two frequencies: they collapse if
    Δx ∝ ν⁻² and v ∝ ν⁻¹."""
    for i, nu in enumerate(freqs):
        sel = res.select(**{**base, "nu": nu})
        if sel.empty:
            continue
        row = sel.sort_values("seed").iloc[0]
        p = _steady_period(res, row["key"])
        if p is None:
            continue
        w = _window(res.ts(row["key"]), p)
        ax.plot((w["x"] - p["x_j"]) * nu ** 2, w["v"] * nu, color=f"C{i}", lw=1, label=f"{nu:g} Hz")
    ax.set_xlabel("(x − x_j) ν² [m/s²]")
    ax.set_ylabel("v ν [m/s²]")
    ax.legend(fontsize=8)
    return ax


# ----------------------------------------------------------------------------- figs 17–21 (scaling)
def _sweep(res, name):
    return in_sweep(res.runs, name)


def plot_power(res, ax, sweep, var, ycol, fit, xlabel, ylabel, yscale=1.0, fit_range=None):
    """Per-run points (small), per-point mean ± 95 % interval, and the fitted power law."""
    r = _sweep(res, sweep)
    ax.plot(r[var], yscale * r[ycol], ".", color="0.6", ms=3, label="runs")
    pts = in_sweep(res.points, sweep)
    err = np.vstack([pts[ycol] - pts[ycol + "_lo"], pts[ycol + "_hi"] - pts[ycol]])
    ax.errorbar(pts[var], yscale * pts[ycol], yerr=yscale * np.nan_to_num(err), fmt="o",
                color="C0", ms=4, capsize=2, label="mean, 95 %")
    if fit and np.isfinite(fit["value"]):
        lo, hi = fit_range if fit_range else (r[var].min(), r[var].max())
        xs = np.geomspace(max(lo, r[var].min()), min(hi, r[var].max()), 50)
        pl = scaling.power_law(r[var][(r[var] >= lo) & (r[var] <= hi)],
                               r[ycol][(r[var] >= lo) & (r[var] <= hi)])
        ax.plot(xs, yscale * pl["prefactor"] * xs ** pl["exponent"], "k--",
                label=f"∝ {var}^{pl['exponent']:.2f} [{pl['exponent_ci'][0]:.2f}, "
                      f"{pl['exponent_ci'][1]:.2f}]")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7)
    return ax


def plot_collapse(res, ax, summ, fit_range):
    """Fig 20: Δx_max vs X = m g² / (fmax ν²) for the three sweeps, with Δx_max = C X."""
    lo, hi = fit_range
    for name, mk in (("nu", "s"), ("fmax", "o"), ("g", "D")):
        r = _sweep(res, name)
        if name == "nu":
            r = r[(r["nu"] >= lo - 1e-9) & (r["nu"] <= hi + 1e-9)]
        ax.plot(r["X"], r["dx_max"], mk, ms=3, mfc="none", label=f"{name} sweep")
    C = summ["C"]["value"]
    xs = np.geomspace(res.runs["X"].min(), res.runs["X"].max(), 20)
    ax.plot(xs, C * xs, "k--", label=f"C = {C:.3g} [{summ['C']['interval'][0]:.3g}, "
                                      f"{summ['C']['interval'][1]:.3g}]")
    ax.plot(xs, 0.04 * xs, ":", color="0.5", label="paper, C = 0.04")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("(m g / fmax)(g / ν²) [m]")
    ax.set_ylabel("Δx_max [m]")
    ax.legend(fontsize=7)
    return ax


def plot_eta(res, ax, summ):
    """Fig 21: η(ν) with the fitted forms 1 (piecewise) and 2 (smooth)."""
    pts = in_sweep(res.points, "nu")
    err = np.vstack([pts["eta"] - pts["eta_lo"], pts["eta_hi"] - pts["eta"]])
    ax.errorbar(pts["nu"], pts["eta"], yerr=np.nan_to_num(err), fmt="o", color="C0", capsize=2,
                ms=4, label="η, mean 95 %")
    xs = np.geomspace(pts["nu"].min(), pts["nu"].max(), 200)
    f1, f2 = summ["nu_c"], summ["nu_c_form2"]
    ax.plot(xs, scaling.eta_form1(xs, f1["drho_max_over_rho0"], f1["value"]), "k--",
            label=f"form 1, ν_c = {f1['value']:.3g} Hz")
    ax.plot(xs, scaling.eta_form2(xs, f2["drho_max_over_rho0"], f2["value"]), "C3-",
            label=f"form 2, ν_c = {f2['value']:.3g} Hz")
    ax.axhline(0, color="0.7", lw=0.5)
    ax.set_xscale("log")
    ax.set_xlabel("ν [Hz]")
    ax.set_ylabel("η [1/s]")
    ax.legend(fontsize=7)
    return ax


# ----------------------------------------------------------------------------- entry point
def _save(fig, out_dir: Path, name: str) -> list:
    paths = []
    for ext in ("png", "pdf"):
        path = out_dir / f"{name}.{ext}"
        fd, tmp = tempfile.mkstemp(dir=out_dir, prefix=f".{name}.", suffix=f".{ext}")
        os.close(fd)
        try:
            fig.savefig(tmp, dpi=130, format=ext)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        paths.append(path)
    plt.close(fig)
    return paths


def figure_plan(res, summ, cfg, extra=None):
    """[(name, builder(fig) -> None, figsize)] of every figure; builders draw into a Figure."""
    base = cfg.get("baseline", {"nu": 5.0, "fmax": 2.0e4, "g": 9.81})
    fr = cfg.get("nu_fit_range", [0, np.inf])
    xj_f = cfg.get("x_j_frequencies", [2.5, 5.0, 10.0, 20.0])
    ph_f = cfg.get("phase_frequencies", [5.0, 10.0])

    def one(fn, *a, **k):
        return lambda fig: fn(res, fig.add_subplot(111), *a, **k)

    def fig2(fig):
        a1, a2 = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
        plot_x(res, a1, base)
        plot_force(res, a2, base)

    def two(fn_a, fn_b):
        def build(fig):
            a1, a2 = fig.subplots(1, 2)
            fn_a(a1)
            fn_b(a2)
        return build

    s = summ
    plan = [
        ("fig02_x_t", fig2, (6, 4.5)),
        ("fig03_period_zoom", one(plot_period_zoom, base), (6, 4)),
        ("fig04_fg_t", one(plot_fg_t, base), (6, 4)),
        ("fig05_fg_x_v", two(lambda a: plot_fg_vs(res, a, base, "x"),
                             lambda a: plot_fg_vs(res, a, base, "v")), (10, 4)),
        ("fig06_displacement_field", one(plot_displacement_field, base), (6, 5)),
        ("fig07_force_networks", lambda fig: plot_force_networks(res, fig.subplots(1, 2), base),
         (11, 5)),
        ("fig08_inertia", one(plot_inertia, base), (6, 4)),
    ] + wallmodel.figure_plan(res, summ, cfg) + [
        ("fig13_drho_t", one(plot_drho, base), (6, 4)),
        ("fig14_xj_t", one(plot_xj, base, xj_f), (6, 4)),
        ("fig15_drho_x", one(plot_drho_x, base), (6, 4)),
        ("fig16_phase_scaled", one(plot_phase_scaled, base, ph_f), (6, 4)),
        ("fig17_nu_scaling", two(
            lambda a: plot_power(res, a, "nu", "nu", "dx_max", s["dx_max_exponent_nu"],
                                 "ν [Hz]", "Δx_max [m]", fit_range=fr),
            lambda a: plot_power(res, a, "nu", "nu", "v_max", s["v_max_exponent_nu"],
                                 "ν [Hz]", "v_max [m/s]", fit_range=fr)), (10, 4)),
        ("fig18_fmax_scaling", one(plot_power, "fmax", "fmax", "dx_max",
                                   s["dx_max_exponent_fmax"], "fmax [N]", "Δx_max [m]"), (6, 4)),
        ("fig19_g_scaling", one(plot_power, "g", "g", "dx_max", s["dx_max_exponent_g"],
                                "g [m/s²]", "Δx_max [m]"), (6, 4)),
        ("fig20_collapse", one(plot_collapse, s, fr), (6, 4)),
        ("fig21_eta_nu", one(plot_eta, s), (6, 4)),
    ]
    keep = cfg.get("figures")      # a study may ask for some of the figures only
    if keep:
        plan = [p for p in plan if any(p[0].startswith(k) for k in keep)]
    return plan + list(extra or [])


def write_figures(res, summ, cfg, out_dir, extra=None, jobs: int = 1) -> dict:
    """Every figure as PNG and PDF in out_dir, on `jobs` forked processes; returns {name: [paths]
    or 'error: ...'}."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    def draw(item):
        name, build, size = item
        fig = plt.figure(figsize=size)
        try:
            build(fig)
            fig.tight_layout()
            return name, [str(p) for p in _save(fig, out_dir, name)]
        except Exception as e:    # one figure that cannot be drawn must not lose the others
            plt.close(fig)
            return name, f"error: {type(e).__name__}: {e}"

    return dict(forked_map(draw, figure_plan(res, summ, cfg, extra), jobs))
