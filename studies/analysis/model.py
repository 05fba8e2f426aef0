"""The phenomenological model of the wall (the paper's figs 9–12, eqs. model and para).

The packing's force on the wall is a function of the wall position only, one branch per state:

    active  (extension, a → b):  f_g(x) = α + β exp(k (x − x_j))
    passive (contraction, b → c): f_g(x) = f3 [1 + k' (x_b − x)]

with α, β from eq. (para): α = (f3 − f1 e^{kΔ}) / (1 − e^{kΔ}), β = (f1 − f3) / (1 − e^{kΔ}),
Δ = Δx_max, so that f_g(x_j) = f1 and f_g(x_j + Δ) = f3. The wall then obeys
m ẍ = f_g(x) − f(t) (x outward), integrated with scipy's solve_ivp, the switches being events:
active until v falls to 0 (b), passive until v rises back to 0 (c, jammed at x'_j).

About k': the paper's passive form α' + β'{1 + k'(x − x_j)} with α', β' from eq. (para) is
the straight line through (x_j, f2) and (x_j + Δ, f3) for every k', so k' cancels out and
cannot be fitted. We keep the paper's idea (a linear passive branch continuous with the active
one at b) but let its slope follow the data: f_g = f3 [1 + k' (x_b − x)], k' [1/m] fitted by
least squares on the passive samples. Like k [1/m], it is a relative stiffness of the packing.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar


def active_coefficients(f1, f3, k, dx):
    """(α, β) of the active branch (eq. para); the k → 0 limit is the straight line."""
    e = math.expm1(k * dx)          # e^{kΔ} − 1, exact near k = 0
    if abs(e) < 1e-12:
        return float("nan"), float("nan")
    beta = (f3 - f1) / e
    return f1 - beta, beta


def fg_active(x, x_j, f1, f3, k, dx):
    """α + β e^{k(x − x_j)} [N]; linear between (x_j, f1) and (x_j + Δ, f3) when kΔ → 0.

    Outside [x_j, x_j + Δ] the branch is held at its end values f1, f3: the exponential is a
    fit of the data in that interval, and continued beyond x_j + Δ (where f_g grows with x)
    it would push a model wall that overshoots off to infinity."""
    s = np.clip(np.asarray(x, float) - x_j, 0.0, dx)
    if abs(k * dx) < 1e-9:
        return f1 + (f3 - f1) * s / dx
    return f1 + (f3 - f1) * np.expm1(k * s) / math.expm1(k * dx)


def fg_passive(x, x_b, f3, kp):
    """f3 [1 + k' (x_b − x)] [N]."""
    return f3 * (1.0 + kp * (x_b - np.asarray(x, float)))


def fit_k(x, fg, x_j, f1, f3, dx, bound=20.0):
    """k [1/m] minimising Σ (f_g − fg_active)² over the active samples, |k Δ| ≤ bound; NaN
    when the best value sits on the bound (the data do not determine k)."""
    x = np.asarray(x, float)
    fg = np.asarray(fg, float)
    ok = np.isfinite(x) & np.isfinite(fg)
    x, fg = x[ok], fg[ok]
    if len(x) < 3 or not dx > 0:
        return float("nan")
    cost = lambda u: float(np.sum((fg - fg_active(x, x_j, f1, f3, u / dx, dx)) ** 2))
    res = minimize_scalar(cost, bounds=(-bound, bound), method="bounded",
                          options={"xatol": 1e-6})
    if abs(res.x) > 0.99 * bound:
        return float("nan")
    return float(res.x / dx)


def fit_kp(x, fg, x_b, f3):
    """k' [1/m] of the passive branch: least squares of f_g − f3 = f3 k' (x_b − x)."""
    x = np.asarray(x, float)
    fg = np.asarray(fg, float)
    ok = np.isfinite(x) & np.isfinite(fg)
    s = (x_b - x[ok]) * f3
    if len(s) < 3 or not np.any(s):
        return float("nan")
    return float(np.dot(s, fg[ok] - f3) / np.dot(s, s))


def simulate(m, force, x_j, t_a, t_end, f1, f3, k, dx, kp, max_step=None, start="active"):
    """Integrate m ẍ = f_g(x) − f(t) from the unjamming instant (x = x_j, v = 0 at t_a).

    force: callable f(t) [N]. Active branch until v returns to 0 (event b), then the passive
    branch until v comes back up to 0 (event c); jammed (x constant, v = 0) afterwards up to
    t_end. start="passive" begins at (b) instead: x = x_j is then taken as x_b at t_a.
    Returns a DataFrame t, x, v, f_g, state ('active', 'passive', 'jammed')."""
    if start not in ("active", "passive"):
        raise ValueError(f"start must be 'active' or 'passive', got {start!r}")
    span = t_end - t_a
    max_step = max_step or span / 400.0
    pieces = []

    def rhs_active(t, y):
        return [y[1], (fg_active(y[0], x_j, f1, f3, k, dx) - force(t)) / m]

    def rhs_passive(t, y):
        return [y[1], (fg_passive(y[0], xb, f3, kp) - force(t)) / m]

    def stop(t, y):
        return y[1]

    # active: v starts at 0 and grows; stop when it crosses 0 downward
    ev_b = lambda t, y: stop(t, y)
    ev_b.terminal, ev_b.direction = True, -1
    if start == "active":
        y0 = [x_j, 0.0]
        if (f1 - force(t_a)) <= 0:            # the model cannot unjam here: nudge it forward
            y0 = [x_j, 1e-9]
        sa = solve_ivp(rhs_active, (t_a, t_end), y0, events=ev_b, max_step=max_step,
                       rtol=1e-8, atol=1e-12)
        pieces.append(pd.DataFrame({"t": sa.t, "x": sa.y[0], "v": sa.y[1],
                                    "f_g": fg_active(sa.y[0], x_j, f1, f3, k, dx),
                                    "state": "active"}))
        go_on = sa.status == 1 and sa.t[-1] < t_end
        tb, xb = float(sa.t[-1]), float(sa.y[0][-1])
    else:
        go_on, tb, xb = True, t_a, x_j
    if go_on:
        ev_c = lambda t, y: stop(t, y)
        ev_c.terminal, ev_c.direction = True, +1
        sp = solve_ivp(rhs_passive, (tb, t_end), [xb, -1e-12], events=ev_c, max_step=max_step,
                       rtol=1e-8, atol=1e-12)
        pieces.append(pd.DataFrame({"t": sp.t, "x": sp.y[0], "v": sp.y[1],
                                    "f_g": fg_passive(sp.y[0], xb, f3, kp), "state": "passive"}))
        if sp.status == 1 and sp.t[-1] < t_end:
            tc, xc = float(sp.t[-1]), float(sp.y[0][-1])
            tt = np.linspace(tc, t_end, 50)
            pieces.append(pd.DataFrame({"t": tt, "x": xc, "v": 0.0, "f_g": force(tt),
                                        "state": "jammed"}))
    return pd.concat(pieces, ignore_index=True)


def fit_period(ts: pd.DataFrame, p, m, force) -> dict:
    """Model of one period: k and k' fitted on the run's samples of that period, the model
    integrated from its unjamming instant, and its rms error in x against the data.

    ts: the run's timeseries; p: one row of cycle.period_table (needs t_a, t_b, t_c, x_j,
    x_b, dx_max, f1, f3); m: wall mass [kg]; force: f(t)."""
    need = ("t_a", "t_b", "t_c", "x_j", "x_b", "dx_max", "f1", "f3")
    if any(not np.isfinite(p[c]) for c in need) or not p["dx_max"] > 0:
        return {"period": int(p["period"]), "k": float("nan"), "k_prime": float("nan"),
                "rms_x": float("nan"), "x_j_model": float("nan")}
    t = ts["t"].to_numpy(float)
    act = (t > p["t_a"]) & (t <= p["t_b"])
    pas = (t > p["t_b"]) & (t < p["t_c"])
    k = fit_k(ts["x"][act], ts["f_g"][act], p["x_j"], p["f1"], p["f3"], p["dx_max"])
    kp = fit_kp(ts["x"][pas], ts["f_g"][pas], p["x_b"], p["f3"])
    res = {"period": int(p["period"]), "k": k, "k_prime": kp, "rms_x": float("nan"),
           "x_j_model": float("nan")}
    if not (np.isfinite(k) and np.isfinite(kp)):
        return res
    sol = simulate(m, force, p["x_j"], p["t_a"], p["t_end"], p["f1"], p["f3"], k,
                   p["dx_max"], kp)
    inw = (t >= p["t_a"]) & (t < p["t_end"])
    xm = np.interp(t[inw], sol["t"], sol["x"])
    res["rms_x"] = float(np.sqrt(np.mean((xm - ts["x"].to_numpy(float)[inw]) ** 2)))
    res["x_j_model"] = float(sol["x"].iloc[-1])
    return res
