"""The phenomenological model of the wall (the paper's figs 9–12, eqs. model and para), used as
the paper uses it: one branch at a time, each solved from the simulated state at its start.

The packing's force on wall D is a function of x alone, one branch per state (x outward,
s = x − x_j, Δ = Δx_max = x_b − x_j; f1, f2, f3 as cycle.period_table reads them):

    active  (t_1 → b):  f_g = α + β e^{k s},  α = (f3 − f1 e^{kΔ})/(1 − e^{kΔ}),
                                               β = (f1 − f3)/(1 − e^{kΔ})
                        i.e. f1 + (f3 − f1)(e^{ks} − 1)/(e^{kΔ} − 1): f1 at x_j, f3 at x_b
    passive (b → c):    f_g = f3 + K (x_b − x)

and the wall obeys m ẍ = f_g(x) − f(t), f(t) = F0 − A sin ωt, F0 = (fmax + fmin)/2,
A = (fmax − fmin)/2, ω = 2πν. The passive stiffness K [N/m] comes in two readings:

    "paper"   eq. (para)'s α' + β'{1 + k'(x − x_j)} is the straight line through (x_j, f2) and
              (x_b, f3) whatever k' (k' cancels out): K = (f2 − f3)/Δ, no free parameter.
    "free"    the paper also says k' is "adjusted in order to get the best fit for the plot": the
              line keeps f3 at b (the continuity eq. para ensures) and its slope K = f3 k' is
              fitted, k' [1/m] as in f3 [1 + k'(x_b − x)].

k [1/m] (and k' in the free reading) minimise the rms of x_model − x over the branch, the
paper's "best fit for the plot" (fig 10). Each branch starts from the simulated (t, x, v) at its
start, so an error of one branch does not carry into the next:

    active   from t_1, the end of the unjamming transient (f_g's minimum after (a)), to t_b.
             From (a) to t_1 the wall already moves while f_g still falls with f: the paper's
             unjamming transient, which its model leaves out (an f_g(x) that grows from f1
             cannot fall); started at (a) the model overshoots by ten Δx_max.
    passive  from t_b to t_c; the model wall jams (x held, v = 0) where f_g reaches f2, the
             jamming transient (or, past half-way down, where v comes back to 0).

Beside the numerical ODE (fixed-step RK4 at the samples' spacing, `integrate`), the closed forms
the paper mentions: the passive branch is linear, so its solution is exact (`passive_analytic`);
the active one is solved with e^{ks} expanded to first order, f_g ≈ f1 + K_a s,
K_a = k (f3 − f1)/(e^{kΔ} − 1) (`active_leading_order`).

The fit's measures (`fit_period`), per branch and over the whole excursion t_1 → t_c:
    rms_x   rms(x_model − x) / Δx_max                              (fig 10, fig 12's x)
    rms_v   rms(v_model − v) / (max v − min v over t_1 → t_c)       (figs 11, 12)
    rms_fg  rms(f_g,model − f_g) / (max f_g − min f_g over t_1 → t_c)  (fig 11; fig 9 on the
            data's x: rms_fg_x)
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

U_BOUND = 30.0        # |k Δ| ≤ this: e^{30} already makes the branch a step
N_SUB = 4             # RK4 sub-steps per sample interval
MIN_SAMPLES = 6       # a branch with fewer samples is not fitted
K_RANGE = (1e4, 1e9)  # N/m, the free passive stiffness searched (RK4 at h = dt/4 resolves
                      # √(K/m) h ≤ 0.5 for a 15-kg wall at the top)


# ----------------------------------------------------------------------------- the branches
def active_coefficients(f1, f3, k, dx):
    """(α, β) of the active branch (eq. para); NaN when kΔ → 0 (the branch is then the line)."""
    e = math.expm1(k * dx)          # e^{kΔ} − 1, exact near k = 0
    if abs(e) < 1e-12:
        return float("nan"), float("nan")
    beta = (f3 - f1) / e
    return f1 - beta, beta


def fg_active(x, x_j, f1, f3, k, dx):
    """α + β e^{k(x − x_j)} [N]: f1 at x_j, f3 at x_j + Δ; k may be an array (broadcast with x).

    Outside [x_j, x_j + Δ] the branch is held at its end values: the exponential is a fit of
    the data in that interval, and continued past x_j + Δ it would push a model wall that
    overshoots off to infinity."""
    s = np.clip(np.asarray(x, float) - x_j, 0.0, dx)
    u = np.asarray(k, float) * dx
    small = np.abs(u) < 1e-9
    us = np.where(small, 1.0, u)
    shape = np.where(small, s / dx, np.expm1(us * s / dx) / np.expm1(us))
    return f1 + (f3 - f1) * shape


def fg_passive(x, x_b, f3, K):
    """f3 + K (x_b − x) [N]; K [N/m] may be an array."""
    return f3 + np.asarray(K, float) * (x_b - np.asarray(x, float))


def paper_stiffness(f2, f3, dx):
    """K of eq. (para)'s passive branch, the line through (x_j, f2) and (x_j + Δ, f3)."""
    return (f2 - f3) / dx


# ----------------------------------------------------------------------------- integration
def integrate(t, x0, v0, accel, n_sub=N_SUB):
    """RK4 of ẍ = accel(t, x) from (x0, v0) at t[0], reported at the times t (any spacing).

    x0, v0 and accel's output may be arrays of one shape (candidates integrated together).
    Returns (x, v), each of shape (len(t),) + that shape."""
    t = np.asarray(t, float)
    x = np.asarray(x0, float) + 0.0 * np.asarray(v0, float)
    shape = np.shape(accel(t[0], x) + x)           # the candidates' shape
    x = np.broadcast_to(x, shape).astype(float)
    v = np.broadcast_to(np.asarray(v0, float), shape).astype(float)
    xs, vs = [x], [v]
    for i in range(1, len(t)):
        h = (t[i] - t[i - 1]) / n_sub
        tt = t[i - 1]
        for _ in range(n_sub):
            a1 = accel(tt, x)
            a2 = accel(tt + h / 2, x + h / 2 * v)
            a3 = accel(tt + h / 2, x + h / 2 * v + h * h / 4 * a1)
            a4 = accel(tt + h, x + h * v + h * h / 2 * a2)
            x, v = (x + h * v + h * h / 6 * (a1 + a2 + a3),
                    v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4))
            tt += h
        xs.append(x)
        vs.append(v)
    return np.array(xs), np.array(vs)


class Drive:
    """f(t) = F0 − A sin ωt, callable on t, with its parameters for the compiled branches."""

    def __init__(self, F0, A, w):
        self.F0, self.A, self.w = float(F0), float(A), float(w)

    def __call__(self, t):
        return self.F0 - self.A * np.sin(self.w * np.asarray(t))


def drive(nu, fmax, fmin=0.0):
    """f(t) = F0 − A sin ωt as a function of t (a Drive)."""
    return Drive(0.5 * (fmax + fmin), 0.5 * (fmax - fmin), 2.0 * math.pi * nu)


ACTIVE, PASSIVE = 0, 1


@njit(cache=True)
def _branch_force(law, x, a, b, c, d, kk):
    """f_g of a branch at x, as fg_active (law ACTIVE: x_j, f1, f3, Δ = a, b, c, d; kk = k) and
    fg_passive (law PASSIVE: x_b, f3 = a, b; kk = K) compute it."""
    if law == PASSIVE:
        return b + kk * (a - x)
    s = min(max(x - a, 0.0), d)
    u = kk * d
    if abs(u) < 1e-9:
        return b + (c - b) * (s / d)
    return b + (c - b) * (math.expm1(u * s / d) / math.expm1(u))


@njit(cache=True)
def _rk4_branches(t, x0, v0, m, F0, A, w, law, a, b, c, d, kk, n_sub):
    """`integrate` of m ẍ = f_g(x) − f(t) for every candidate kk[j] of one branch law, compiled:
    the same arithmetic, one candidate at a time. Returns (x, v), shape (len(t), len(kk))."""
    n, nk = t.shape[0], kk.shape[0]
    xs = np.empty((n, nk))
    vs = np.empty((n, nk))
    for j in range(nk):
        x, v = x0, v0
        xs[0, j], vs[0, j] = x, v
        for i in range(1, n):
            h = (t[i] - t[i - 1]) / n_sub
            tt = t[i - 1]
            for _ in range(n_sub):
                a1 = (_branch_force(law, x, a, b, c, d, kk[j]) - (F0 - A * math.sin(w * tt))) / m
                th = tt + h / 2
                fh = F0 - A * math.sin(w * th)
                a2 = (_branch_force(law, x + h / 2 * v, a, b, c, d, kk[j]) - fh) / m
                a3 = (_branch_force(law, x + h / 2 * v + h * h / 4 * a1, a, b, c, d, kk[j])
                      - fh) / m
                a4 = (_branch_force(law, x + h * v + h * h / 2 * a2, a, b, c, d, kk[j])
                      - (F0 - A * math.sin(w * (tt + h)))) / m
                x, v = (x + h * v + h * h / 6 * (a1 + a2 + a3),
                        v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4))
                tt += h
            xs[i, j], vs[i, j] = x, v
    return xs, vs


def _run_branch(t, x0, v0, m, force, law, a, b, c, d, kk, generic):
    """The compiled RK4 when the drive is a Drive and the start a scalar (every use here), else
    `integrate` on the numpy law (`generic`, the reference); k/K scalar or array, as integrate."""
    if not (isinstance(force, Drive) and np.ndim(x0) == 0 and np.ndim(v0) == 0):
        return integrate(t, x0, v0, generic)
    karr = np.atleast_1d(np.asarray(kk, float))
    xs, vs = _rk4_branches(np.asarray(t, float), float(x0), float(v0), float(m), force.F0,
                           force.A, force.w, law, float(a), float(b), float(c), float(d),
                           karr.ravel(), N_SUB)
    shape = (len(t),) + np.shape(kk)
    return xs.reshape(shape), vs.reshape(shape)


def run_active(t, x0, v0, m, force, x_j, f1, f3, k, dx):
    """The active branch's model over the times t from (x0, v0) at t[0]; k scalar or array."""
    return _run_branch(t, x0, v0, m, force, ACTIVE, x_j, f1, f3, dx, k,
                       lambda tt, x: (fg_active(x, x_j, f1, f3, k, dx) - force(tt)) / m)


def jam_passive(t, x, v, x_b, x_2):
    """The passive model jammed from the first sample where x ≤ x_2 (f_g = f2), or where v comes
    back up through 0 below the half-way point (x_b + x_2)/2: x held there, v = 0 after it.
    x, v: (len(t),) or (len(t), n). Returns (x, v, jammed) with jammed[i] the sample's state."""
    x, v = np.array(x, float), np.array(v, float)
    half = 0.5 * (x_b + x_2)
    below = x <= x_2
    back = (v >= 0) & (np.roll(v, 1, axis=0) < 0) & (x < half)
    back[0] = False
    hit = below | back
    first = np.where(hit.any(axis=0), hit.argmax(axis=0), len(t))
    idx = np.arange(len(t)).reshape((-1,) + (1,) * (x.ndim - 1))
    jam = idx >= first
    x_at = np.take_along_axis(x, np.minimum(first, len(t) - 1)[None, ...], 0)[0] if x.ndim > 1 \
        else x[min(int(first), len(t) - 1)]
    x = np.where(jam, x_at, x)
    v = np.where(jam, 0.0, v)
    return x, v, jam


def run_passive(t, x0, v0, m, force, x_b, f3, K, f2):
    """The passive branch's model over t from (x0, v0) at t[0], jammed at f_g = f2."""
    K = np.asarray(K, float)
    x, v = _run_branch(t, x0, v0, m, force, PASSIVE, x_b, f3, 0.0, 1.0, K,
                       lambda tt, x: (fg_passive(x, x_b, f3, K) - force(tt)) / m)
    x_2 = x_b - (f2 - f3) / K
    return jam_passive(t, x, v, x_b, x_2)


# ----------------------------------------------------------------------------- closed forms
def passive_analytic(t, t_b, x_b, v_b, m, nu, fmax, fmin, f3, K):
    """Exact solution of m ÿ = f3 − K y − F0 + A sin ωt, y = x − x_b, y(t_b) = 0, ẏ(t_b) = v_b
    (Ω² = K/m; the particular solution (f3 − F0)/K + A sin ωt / (m(Ω² − ω²))). No jamming."""
    F0, A, w = 0.5 * (fmax + fmin), 0.5 * (fmax - fmin), 2.0 * math.pi * nu
    W = math.sqrt(K / m)
    amp = A / (m * (W * W - w * w))
    yp = lambda tt: (f3 - F0) / K + amp * np.sin(w * tt)
    c1 = -yp(t_b)
    c2 = (v_b - amp * w * math.cos(w * t_b)) / W
    tau = np.asarray(t, float) - t_b
    y = yp(np.asarray(t, float)) + c1 * np.cos(W * tau) + c2 * np.sin(W * tau)
    return x_b + y


def active_leading_order(t, t_1, x_1, v_1, m, nu, fmax, fmin, x_j, f1, f3, k, dx):
    """The active branch with e^{ks} to first order: f_g ≈ f1 + K_a s, K_a = k(f3 − f1)/(e^{kΔ} − 1)
    (K_a = (f3 − f1)/Δ at k = 0). m s̈ = f1 − F0 + K_a s + A sin ωt, s(t_1) = x_1 − x_j,
    ṡ(t_1) = v_1: with Λ² = K_a/m the particular solution is (F0 − f1)/K_a − A sin ωt / (m(Λ² + ω²)),
    and the homogeneous part cosh/sinh (cos/sin if K_a < 0)."""
    F0, A, w = 0.5 * (fmax + fmin), 0.5 * (fmax - fmin), 2.0 * math.pi * nu
    Ka = (f3 - f1) / dx if abs(k * dx) < 1e-9 else k * (f3 - f1) / math.expm1(k * dx)
    lam2 = Ka / m
    amp = -A / (m * (lam2 + w * w))
    sp = lambda tt: (F0 - f1) / Ka + amp * np.sin(w * tt)
    dsp = lambda tt: amp * w * np.cos(w * tt)
    tau = np.asarray(t, float) - t_1
    c1 = (x_1 - x_j) - sp(t_1)
    d1 = v_1 - dsp(t_1)
    L = math.sqrt(abs(lam2))
    if lam2 > 0:
        h = c1 * np.cosh(L * tau) + d1 / L * np.sinh(L * tau)
    else:
        h = c1 * np.cos(L * tau) + d1 / L * np.sin(L * tau)
    return x_j + sp(np.asarray(t, float)) + h


# ----------------------------------------------------------------------------- fits
def _rms(a):
    a = np.asarray(a, float)
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def _best(cost_of, grid, refine=3, n=21):
    """The argmin of a vectorised cost over a grid, refined `refine` times on n points between
    the best point's neighbours. Returns (best parameter, its cost, True if the coarse best
    sits on the grid's edge: the data do not bound the parameter)."""
    def pick(g):
        c = np.asarray(cost_of(g), float)
        c = np.where(np.isfinite(c), c, np.inf)
        i = int(np.argmin(c))
        return i, c[i]
    i, c = pick(grid)
    edge = i in (0, len(grid) - 1)
    g = grid
    for _ in range(refine):
        lo, hi = g[max(i - 1, 0)], g[min(i + 1, len(g) - 1)]
        g = np.linspace(lo, hi, n)
        i, c = pick(g)
    return float(g[i]), float(c), edge


def fit_k(t, x, v0, m, force, x_j, f1, f3, dx):
    """k [1/m] of the active branch that minimises rms(x_model − x) over the samples (t, x), the
    model started from (x[0], v0). Returns (k, rms [m], at_bound)."""
    grid = np.linspace(-U_BOUND, U_BOUND, 121)

    def cost(u):
        xm, _ = run_active(t, x[0], v0, m, force, x_j, f1, f3, u / dx, dx)
        return np.sqrt(np.mean((xm - x[:, None]) ** 2, axis=0))
    u, c, edge = _best(cost, grid)
    return u / dx, c, edge


def fit_kp(t, x, v0, m, force, x_b, f3, f2):
    """k' [1/m] of the free passive branch, K = f3 k', minimising rms(x_model − x) over the
    samples, started from (x[0], v0). Returns (k', rms [m], at_bound)."""
    grid = np.linspace(math.log(K_RANGE[0]), math.log(K_RANGE[1]), 81)    # ln K [N/m]

    def cost(lnK):
        xm, _, _ = run_passive(t, x[0], v0, m, force, x_b, f3, np.exp(lnK), f2)
        return np.sqrt(np.mean((xm - x[:, None]) ** 2, axis=0))
    lnK, c, edge = _best(cost, grid)
    return math.exp(lnK) / f3, c, edge


NAN_FIT = {k: float("nan") for k in (
    "k", "k_u", "k_prime", "K_paper", "k_prime_paper",
    "rms_x_active", "rms_x_passive", "rms_x_passive_paper", "rms_x", "rms_x_paper",
    "rms_v", "rms_v_paper", "rms_fg", "rms_fg_paper", "rms_fg_x",
    "rms_x_active_lo", "rms_x_passive_analytic", "transient_time", "transient_share")}


def period_arrays(ts, p):
    """(t, x, v, f_g) of the active (t_1 → t_b) and passive (t_b → t_c) samples of period p."""
    t = ts["t"].to_numpy(float)
    cols = [ts[c].to_numpy(float) for c in ("t", "x", "v", "f_g")]
    i1, ib, ic = (int(np.searchsorted(t, p[c] - 1e-12)) for c in ("t_1", "t_b", "t_c"))
    return ([c[i1: ib + 1] for c in cols], [c[ib: ic + 1] for c in cols])


def fit_period(ts, p, m, nu, fmax, fmin=0.0) -> dict:
    """The model of one period (a row of cycle.period_table: t_1, t_b, t_c, x_j, x_b, dx_max,
    f1, f2, f3): k and k' fitted branch by branch, the measures of the module's doc, and the
    closed forms' rms against the numerical model (rms_x_active_lo, rms_x_passive_analytic,
    / Δx_max). m: wall mass [kg]. NaN where a branch has fewer than MIN_SAMPLES samples."""
    out = {"period": int(p["period"]), **NAN_FIT, "k_at_bound": False, "kp_at_bound": False}
    need = ("t_a", "t_1", "t_b", "t_c", "x_j", "x_b", "dx_max", "f1", "f2", "f3")
    if any(not np.isfinite(p[c]) for c in need) or not p["dx_max"] > 0 or not p["f2"] > p["f3"]:
        return out
    act, pas = period_arrays(ts, p)
    if len(act[0]) < MIN_SAMPLES or len(pas[0]) < MIN_SAMPLES:
        return out
    force = drive(nu, fmax, fmin)
    dx, x_j, x_b = float(p["dx_max"]), float(p["x_j"]), float(p["x_b"])
    f1, f2, f3 = float(p["f1"]), float(p["f2"]), float(p["f3"])
    k, ca, kedge = fit_k(act[0], act[1], act[2][0], m, force, x_j, f1, f3, dx)
    kp, cp, pedge = fit_kp(pas[0], pas[1], pas[2][0], m, force, x_b, f3, f2)
    Kp = paper_stiffness(f2, f3, dx)
    xa, va = run_active(act[0], act[1][0], act[2][0], m, force, x_j, f1, f3, k, dx)
    out.update(k=k, k_u=k * dx, k_prime=kp, K_paper=Kp, k_prime_paper=Kp / f3,
               k_at_bound=bool(kedge), kp_at_bound=bool(pedge),
               transient_time=float(p["t_1"] - p["t_a"]),
               transient_share=float((p["x_1"] - x_j) / dx) if "x_1" in p else float("nan"))
    x_all = np.concatenate([act[1], pas[1][1:]])
    v_all = np.concatenate([act[2], pas[2][1:]])
    fg_all = np.concatenate([act[3], pas[3][1:]])
    vspan = float(np.ptp(v_all)) or float("nan")
    fspan = float(np.nanmax(fg_all) - np.nanmin(fg_all)) or float("nan")
    fga = fg_active(xa, x_j, f1, f3, k, dx)
    for tag, K in (("", f3 * kp), ("_paper", Kp)):
        xp, vp, _ = run_passive(pas[0], pas[1][0], pas[2][0], m, force, x_b, f3, K, f2)
        xm = np.concatenate([xa, xp[1:]])
        vm = np.concatenate([va, vp[1:]])
        fgm = np.concatenate([fga, fg_passive(xp, x_b, f3, K)[1:]])
        out["rms_x_passive" + tag] = _rms(xp - pas[1]) / dx
        out["rms_x" + tag] = _rms(xm - x_all) / dx
        out["rms_v" + tag] = _rms(vm - v_all) / vspan
        ok = np.isfinite(fg_all)
        out["rms_fg" + tag] = _rms((fgm - fg_all)[ok]) / fspan
    out["rms_x_active"] = _rms(xa - act[1]) / dx
    # fig 9: the law f_g(x) itself on the data's x (free passive slope)
    law = np.concatenate([fg_active(act[1], x_j, f1, f3, k, dx),
                          fg_passive(pas[1][1:], x_b, f3, f3 * kp)])
    ok = np.isfinite(fg_all)
    out["rms_fg_x"] = _rms((law - fg_all)[ok]) / fspan
    # the closed forms against the numerical model of the same branch
    lo = active_leading_order(act[0], act[0][0], act[1][0], act[2][0], m, nu, fmax, fmin,
                              x_j, f1, f3, k, dx)
    out["rms_x_active_lo"] = _rms(lo - xa) / dx
    xpn, _ = _run_branch(pas[0], pas[1][0], pas[2][0], m, force, PASSIVE, x_b, f3, 0.0, 1.0,
                         f3 * kp, None)
    an = passive_analytic(pas[0], pas[0][0], pas[1][0], pas[2][0], m, nu, fmax, fmin, f3,
                          f3 * kp)
    out["rms_x_passive_analytic"] = _rms(an - xpn) / dx
    return out


def model_curves(ts, p, fit, m, nu, fmax, fmin=0.0) -> dict:
    """The curves of figs 9–12 for one fitted period: {'active': (t, x, v, f_g),
    'passive': ..., 'passive_paper': ... (held jammed after t_c to the window's end),
    'active_lo': (t, x), 'passive_analytic': (t, x), 'data': (t, x, v, f_g) over the period's
    window (t_start to t_end, or t_a to t_c if they reach past it)}."""
    act, pas = period_arrays(ts, p)
    force = drive(nu, fmax, fmin)
    dx, x_j, x_b = float(p["dx_max"]), float(p["x_j"]), float(p["x_b"])
    f1, f2, f3, k = float(p["f1"]), float(p["f2"]), float(p["f3"]), float(fit["k"])
    xa, va = run_active(act[0], act[1][0], act[2][0], m, force, x_j, f1, f3, k, dx)
    out = {"active": (act[0], xa, va, fg_active(xa, x_j, f1, f3, k, dx))}
    for tag, K in (("passive", f3 * float(fit["k_prime"])), ("passive_paper", float(fit["K_paper"]))):
        xp, vp, _ = run_passive(pas[0], pas[1][0], pas[2][0], m, force, x_b, f3, K, f2)
        out[tag] = (pas[0], xp, vp, fg_passive(xp, x_b, f3, K))
    out["active_lo"] = (act[0], active_leading_order(act[0], act[0][0], act[1][0], act[2][0], m,
                                                     nu, fmax, fmin, x_j, f1, f3, k, dx))
    K = f3 * float(fit["k_prime"])
    out["passive_analytic"] = (pas[0], passive_analytic(pas[0], pas[0][0], pas[1][0], pas[2][0],
                                                        m, nu, fmax, fmin, f3, K))
    t = ts["t"].to_numpy(float)
    lo = min(p.get("t_start", p["t_a"]), p["t_a"])
    hi = max(p.get("t_end", p["t_c"]), p["t_c"])
    w = (t >= lo - 1e-12) & (t <= hi + 1e-12)
    out["data"] = tuple(ts[c].to_numpy(float)[w] for c in ("t", "x", "v", "f_g"))
    # the model wall stays jammed from its jam to the window's end (v = 0, f_g = f)
    tj = t[(t > p["t_c"] + 1e-12) & (t <= hi + 1e-12)]
    for tag in ("passive", "passive_paper"):
        tt, xx, vv, ff = out[tag]
        out[tag] = (np.r_[tt, tj], np.r_[xx, np.full(len(tj), xx[-1])], np.r_[vv, np.zeros(len(tj))],
                    np.r_[ff, force(tj)])
    return out
