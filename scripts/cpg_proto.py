"""Projected conjugate gradient (CPG) for the 2D frictional contact problem, plain numpy on the
assembled W, and the measurement against NLGS from the same warm start (issue 12, step 1).

    python scripts/cpg_proto.py PROBLEMS.npz [MAX_ITER]

PROBLEMS.npz from scripts/cpg_capture.py. From Python (scripts/ on sys.path): main (NLGS against
three CPG variants), main_mprgp (against mprgp_proto.mprgp), export (problems for
siconos_scripts/cpg_check.py), from_zero (our methods from r = 0, as Siconos starts);
scripts/cpg_table.py makes the README's table. Per problem: the sweeps NLGS (solve.sweep, the
kernel's own) needs until the natural-map error (solve.natural_map_error) first reaches 1e-4 and
1.6e-5, and the iterations CPG needs from the same warm start r⁰ (the variants below).

Coulomb as a fixed point on De Saxcé's shift (Renouf & Alart): with s = (μ|u_t|, 0), u = W r + q,
the law is the optimality system of  min ½ rᵀWr + (q + s)ᵀr  over K = Π{|r_t| ≤ μ r_n}; CPG
solves it with the gradient g = W r + q + s projected on the tangent cone of K at r, a step
r ← proj_K(r + α d) with α = −g·d / dᵀWd, and conjugation β = −gₚ·Wd / dᵀWd of the new projected
gradient against the previous direction restricted to the tangent cone (the free set).

Work: one NLGS sweep reads every contact's u from the bodies and pushes Δr back (one gather and
one scatter per contact); a CPG iteration computes W d (scatter d, gather) and the new u after
the projected step (scatter Δr, gather): two sweeps' worth of contact passes.
"""
import sys

import numpy as np

from incore.mechanics import layout as L, solve
from incore.mechanics.problem import delassus, interleave, jacobian, natural_map_error

TARGETS = (1e-4, 1.6e-5)


def proj_cone(xn, xt, mu):
    """Per-contact projection on K = {|r_t| ≤ μ r_n} (vectorised)."""
    at = np.abs(xt)
    apex = mu * at <= -xn
    edge = ~apex & (at > mu * xn)
    pn = np.where(apex, 0.0, np.where(edge, (mu * at + xn) / (mu * mu + 1.0), xn))
    pt = np.where(apex, 0.0, np.where(edge, mu * pn * np.sign(xt), xt))
    return pn, pt


def proj_tangent(rn, rt, mu, xn, xt):
    """Projection of (xn, xt) on the tangent cone of K at r (per contact)."""
    apex = rn <= 0.0
    pn, pt = proj_cone(xn, xt, mu)              # at the apex the tangent cone is K itself
    on_edge = ~apex & (np.abs(rt) >= mu * rn)
    sig = np.where(rt > 0.0, 1.0, -1.0)
    # edge σ r_t = μ r_n: outward normal ν ∝ (−μ, σ); drop the outward part of x
    nu2 = mu * mu + 1.0
    out = (-mu * xn + sig * xt)
    on = on_edge & (out > 0.0) & (mu > 0.0)
    en = np.where(on, xn + mu * out / nu2, xn)
    et = np.where(on, xt - sig * out / nu2, xt)
    et = np.where(~apex & (mu == 0.0), 0.0, et)  # frictionless: r_t = 0 is the whole face
    return np.where(apex, pn, en), np.where(apex, pt, et)


def split(x):
    return x[0::2], x[1::2]


def cpg(W, q, mu, r0, max_iter, shift_every=1, restart_on_shift=False, record=None):
    """CPG with De Saxcé's shift updated every `shift_every` iterations; returns r and the error
    after every iteration (record: a list to append to)."""
    r = r0.copy()
    rn, rt = split(r)
    rn[:], rt[:] = proj_cone(rn, rt, mu)
    u = W @ r + q
    s = np.zeros_like(r)
    s[0::2] = mu * np.abs(u[1::2])
    g = u + s
    gpn, gpt = proj_tangent(rn, rt, mu, *split(-g))
    gp = interleave(gpn, gpt)
    d = gp.copy()
    errs = [] if record is None else record
    qn = np.linalg.norm(q) + 1.0
    for k in range(1, max_iter + 1):
        Wd = W @ d
        dWd = d @ Wd
        if not dWd > 0.0:
            errs.append(natural_map_error(W, q, mu, r, qn))
            continue
        alpha = -(g @ d) / dWd
        rn, rt = proj_cone(*split(r + alpha * d), mu)
        r = interleave(rn, rt)
        u = W @ r + q
        shifted = k % shift_every == 0
        if shifted:
            s[0::2] = mu * np.abs(u[1::2])
        g = u + s
        gpn, gpt = proj_tangent(rn, rt, mu, *split(-g))
        gp = interleave(gpn, gpt)
        if shifted and restart_on_shift:
            d = gp.copy()
        else:
            beta = -(gp @ Wd) / dWd
            dn, dt = proj_tangent(rn, rt, mu, *split(d))
            d = gp + beta * interleave(dn, dt)
            if d @ gp <= 0.0:       # not a descent direction: restart on the gradient
                d = gp.copy()
        errs.append(natural_map_error(W, q, mu, r, qn))
    return r, errs


def nlgs_errors(prob, invm, max_iter):
    """Error after every NLGS sweep from the captured warm start."""
    cint, cflt, v, nc = prob["cint"].copy(), prob["cflt"].copy(), prob["v"].copy(), prob["nc"]
    for c in range(nc):
        cflt[c, L.UN], cflt[c, L.UT] = solve.local_velocity(v, cint, cflt, c)
    errs = []
    for _ in range(max_iter):
        solve.sweep(v, invm, cint, cflt, nc, 1.0)
        errs.append(solve.natural_map_error(v, cint, cflt, nc))
    return np.array(errs)


def first_below(errs, target):
    hit = np.flatnonzero(np.asarray(errs) <= target)
    return int(hit[0]) + 1 if len(hit) else None


def load(path):
    d = np.load(path)
    invm = d["invm"]
    probs = []
    for i in range(int(d["n"])):
        probs.append({k: d[f"{k}_{i}"][()] if d[f"{k}_{i}"].ndim == 0 else d[f"{k}_{i}"]
                      for k in ("nc", "cint", "cflt", "v", "t", "vd", "nlgs_sweeps", "nlgs_error")})
    return invm, probs


def local(prob, invm):
    nc, cint, cflt = prob["nc"], prob["cint"], prob["cflt"]
    W = delassus(jacobian(cint, cflt, nc, invm.shape[0]), invm).tocsr()
    q = interleave(cflt[:, L.QN], cflt[:, L.QT])
    return W, q, cflt[:, L.MU].copy(), interleave(cflt[:, L.RN], cflt[:, L.RT])


VARIANTS = {"cpg_s1": dict(shift_every=1), "cpg_s1r": dict(shift_every=1, restart_on_shift=True),
            "cpg_s10r": dict(shift_every=10, restart_on_shift=True)}


def main(path, max_iter=2000, only=None):
    invm, probs = load(path)
    print("t       vD[mm/s]  nc  | default sweeps err | NLGS sweeps to 1e-4 1.6e-5 | "
          + " | ".join(f"{v} it to 1e-4 1.6e-5 (×2 passes)" for v in VARIANTS), flush=True)
    rows = []
    for p in probs:
        if only is not None and not only(p):
            continue
        W, q, mu, r0 = local(p, invm)
        e0 = natural_map_error(W, q, mu, r0)
        en = nlgs_errors(p, invm, max_iter)
        row = [p["t"], p["vd"], p["nc"], p["nlgs_sweeps"], p["nlgs_error"], e0]
        row += [first_below(en, t) for t in TARGETS]
        for kw in VARIANTS.values():
            _, ec = cpg(W, q, mu, r0, max_iter // 2, **kw)
            row += [first_below(ec, t) for t in TARGETS] + [min(ec)]
        rows.append(row)
        print(" ".join(str(x) if not isinstance(x, float) else f"{x:.3g}" for x in row), flush=True)
    return rows


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 2000)


def export(path, out, times):
    """Write the problems at `times` for siconos_scripts/cpg_check.py (CSR W, q, μ, t)."""
    invm, probs = load(path)
    arrs = {}
    k = 0
    for p in probs:
        if not any(abs(p["t"] - t) < 1e-6 for t in times):
            continue
        W, q, mu, _ = local(p, invm)
        arrs.update({f"W{k}_data": W.data, f"W{k}_indices": W.indices, f"W{k}_indptr": W.indptr,
                     f"q{k}": q, f"mu{k}": mu, f"t{k}": p["t"]})
        k += 1
    np.savez(out, n=k, **arrs)


def work_to(hist, target):
    """First work count (W products) at which the error is ≤ target, from mprgp's history."""
    for w, e in hist:
        if e <= target:
            return w
    return None


def main_mprgp(path, max_work=2000, only=None, shift_every=(5, 20), scaled=False):
    """NLGS sweeps against MPRGP's W products to each target, from the same warm start."""
    from mprgp_proto import mprgp
    invm, probs = load(path)
    print("t vD[m/s] nc e0 | NLGS sweeps to 1e-4 1.6e-5 | "
          + " | ".join(f"MPRGP s{k}: products to 1e-4 1.6e-5, min err" for k in shift_every))
    rows = []
    for p in probs:
        if only is not None and not only(p):
            continue
        W, q, mu, r0 = local(p, invm)
        en = nlgs_errors(p, invm, max_work)
        row = [p["t"], p["vd"], p["nc"], natural_map_error(W, q, mu, r0)]
        row += [first_below(en, t) for t in TARGETS]
        for k in shift_every:
            _, h = mprgp(W, q, mu, r0, max_work, shift_every=k, scaled=scaled)
            row += [work_to(h, t) for t in TARGETS] + [min(e for _, e in h)]
        rows.append(row)
        print(" ".join(str(x) if not isinstance(x, float) else f"{x:.3g}" for x in row), flush=True)
    return rows


def from_zero(path, times, iters=(10, 30, 100, 300, 1000, 3000)):
    """Errors after `iters` from r = 0 (as Siconos's fc2d_driver starts): NLGS sweeps, CPG
    iterations, MPRGP W products; to set beside siconos_scripts/cpg_check.py's output."""
    from mprgp_proto import mprgp
    invm, probs = load(path)
    for p in probs:
        if not any(abs(p["t"] - t) < 1e-6 for t in times):
            continue
        W, q, mu, r0 = local(p, invm)
        H = jacobian(p["cint"], p["cflt"], p["nc"], invm.shape[0])
        z = dict(p, cflt=p["cflt"].copy(), v=p["v"] - invm * (H.T @ r0).reshape(-1, 3))
        z["cflt"][:, L.RN] = 0.0
        z["cflt"][:, L.RT] = 0.0
        zero = np.zeros_like(r0)
        en = nlgs_errors(z, invm, max(iters))
        _, ec = cpg(W, q, mu, zero, max(iters))
        _, hm = mprgp(W, q, mu, zero, max(iters), shift_every=5, scaled=True)
        em = {w: e for w, e in hm}
        last = lambda k: em.get(k, em[max(w for w in em if w <= k)])
        print(f"t={p['t']:.3f} nc={p['nc']} | NLGS " + " ".join(f"{en[k - 1]:.1e}" for k in iters)
              + " | CPG " + " ".join(f"{ec[k - 1]:.1e}" for k in iters)
              + " | MPRGP " + " ".join(f"{last(k):.1e}" for k in iters), flush=True)
