"""Direct Newton corrections between NLGS sweeps, measured on captured local problems (numpy/scipy).

    python scripts/newton_proto.py PROBLEMS.npz IDX[,IDX…]|all MODE [options]

PROBLEMS.npz comes from scripts/cpg_capture.py (the local problems of a run as its NLGS starts
them: the warm start in RN, RT and v). MODE:

    nlgs       sweeps to the tolerance, alone
    smooth     k sweeps, the Newton step (below) taken whole and projected onto the cones, k
               sweeps, …: the step as a coarse correction, judged after the next sweeps
    search     k sweeps, the Newton step with a line search on ‖e‖ (t = 1, ½, … ≥ 1/64)
    deadband   nlgs on the same problems with the gap terms of |g| < GTOL removed (a gap or an
               overlap narrower than GTOL treated as touching), to show where NLGS stalls

The Newton step, over the bodies' velocities with the statuses of the last sweep:

    stick  u + H_c Δv + α Δr = 0                     (both rows)
    slide  u_n + h_n Δv + α Δr_n = 0,  Δr_t = σ μ Δr_n   (implicit: the slide direction)
    open   Δr = 0,                     M Δv = Hᵀ Δr
    ⇒ (M + Σ_stick H_cᵀH_c/α + Σ_slide (h_n + σ μ h_t)ᵀ h_n/α) Δv = −Σ … u/α

with α = EPS · W_nn per contact (a proximal term: the packing is hyperstatic, W singular). The
slide rows make the matrix unsymmetric and, for contacts whose normal is near a dof's
perpendicular, give it negative diagonal entries: scipy's LU with pivoting solves it here; an
LU without pivoting fails on the 950-grain box. Measured results: docs/performance/direct-correction.md.
"""
import argparse
import sys

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl

from incore.mechanics import layout as L, solve
from incore.mechanics.problem import jacobian


def load(path):
    """(invm, problems) of a cpg_capture.py file; a problem's qm (the predicted positions) when
    the capture has it."""
    z = np.load(path)
    return z["invm"], [dict(cint=z[f"cint_{i}"], cflt=z[f"cflt_{i}"], v=z[f"v_{i}"],
                            t=float(z[f"t_{i}"]),
                            **({"qm": z[f"qm_{i}"]} if f"qm_{i}" in z else {}))
                       for i in range(int(z["n"]))]


def summary(rows, max_sweeps):
    """The last line of a table of (sweeps, corrections) per problem."""
    r = np.array(rows)
    print(f"median sweeps {np.median(r[:, 0]):.0f}, corrections {np.median(r[:, 1]):.0f}, "
          f"reached {np.mean(r[:, 0] < max_sweeps):.2f} of {len(r)}")


class Problem:
    """One captured problem, its warm start, and the state NLGS and the corrections move."""

    def __init__(self, invm, p):
        self.invm, self.nc, self.nb = invm.copy(), p["cint"].shape[0], invm.shape[0]
        self.cint0, self.cflt0, self.v0 = p["cint"].copy(), p["cflt"].copy(), p["v"].copy()
        self.H = jacobian(self.cint0, self.cflt0, self.nc, self.nb)
        self.minv = invm.ravel()
        self.free = np.flatnonzero(self.minv > 0)
        self.vfree = self.v0.ravel() - self.minv * (self.H.T @ self.r(self.cflt0))
        self.linear = Exact()
        self.reset()

    @staticmethod
    def r(cflt):
        return np.column_stack([cflt[:, L.RN], cflt[:, L.RT]]).ravel()

    def reset(self):
        self.cint, self.cflt, self.v = self.cint0.copy(), self.cflt0.copy(), self.v0.copy()
        self.sync_u()

    def sync_u(self):
        for c in range(self.nc):
            self.cflt[c, L.UN], self.cflt[c, L.UT] = solve.local_velocity(self.v, self.cint,
                                                                          self.cflt, c)

    def sweeps(self, k):
        for _ in range(k):
            solve.sweep(self.v, self.invm, self.cint, self.cflt, self.nc, 1.0)

    def measure(self):
        """(e_rms [m/s] over the closed contacts, max e_c, Σ e_c²)."""
        s2, emax, closed, _ = solve.velocity_residual(self.v, self.cint, self.cflt, self.nc,
                                                      np.empty(0))
        return np.sqrt(s2 / max(closed, 1)), emax, s2

    def set_r(self, rn, rt):
        mu = self.cflt[:, L.MU]
        rn = np.maximum(rn, 0.0)
        self.cflt[:, L.RN], self.cflt[:, L.RT] = rn, np.clip(rt, -mu * rn, mu * rn)
        self.v[:] = (self.vfree + self.minv * (self.H.T @ self.r(self.cflt))).reshape(-1, 3)
        self.sync_u()

    def newton(self, eps):
        """(r_n, r_t, Δr_n, Δr_t) of the Newton step (module docstring)."""
        cf, st = self.cflt, self.cint[:, L.STATUS]
        rn, rt = cf[:, L.RN].copy(), cf[:, L.RT].copy()
        u = self.H @ self.v.ravel()
        un, ut = u[0::2] + cf[:, L.SHIFT], u[1::2]
        ia = 1.0 / (eps * cf[:, L.WNN])
        stick = (st == L.STICK) & (rn > 0)
        slide = (st == L.SLIDE) & (rn > 0)
        sg = np.sign(rt)
        f = self.free
        Hn, Ht = self.H[0::2][:, f], self.H[1::2][:, f]
        D = Hn + sp.diags(sg * cf[:, L.MU]) @ Ht
        K = (sp.diags(1.0 / self.minv[f]) + Hn.T @ sp.diags(ia * stick) @ Hn
             + Ht.T @ sp.diags(ia * stick) @ Ht + D.T @ sp.diags(ia * slide) @ Hn)
        b = -(Hn.T @ (ia * stick * un) + Ht.T @ (ia * stick * ut)) - D.T @ (ia * slide * un)
        dv = self.linear.solve(K.tocsc(), b)
        dun, dut = Hn @ dv, Ht @ dv
        drn = np.where(stick | slide, -(un + dun) * ia, 0.0)
        drt = np.where(stick, -(ut + dut) * ia, np.where(slide, sg * cf[:, L.MU] * drn, 0.0))
        return rn, rt, drn, drt


class Exact:
    """K Δv = b by a new sparse LU each time."""
    def __init__(self):
        self.factors = self.solves = 0

    def solve(self, K, b):
        self.factors += 1
        self.solves += 1
        return spl.splu(K).solve(b)


class Reused(Exact):
    """K Δv = b by GMRES preconditioned with the LU of an earlier K (the first correction's, or
    an earlier problem's: K is over the bodies' dofs, whatever the contacts), refactorized when
    GMRES needs more than `refactor` preconditioned products to reach `rtol`."""
    def __init__(self, rtol, refactor):
        super().__init__()
        self.rtol, self.refactor, self.lu = rtol, refactor, None

    def solve(self, K, b):
        if self.lu is None:
            self.lu = spl.splu(K)
            self.factors += 1
            self.solves += 1
            return self.lu.solve(b)
        n = [0]

        def prec(x):
            n[0] += 1
            return self.lu.solve(x)
        x, info = spl.gmres(K, b, M=spl.LinearOperator(K.shape, prec), rtol=self.rtol,
                            atol=0.0, restart=self.refactor, maxiter=1)
        self.solves += n[0]
        if info != 0:           # not reached within `refactor` products: a new factor
            self.lu = None
            return self.solve(K, b)
        return x


def run(pr, mode, tol, k, eps, max_sweeps, max_corr):
    """(sweeps, corrections, e_rms, max e) until e_rms ≤ tol or max_sweeps."""
    sweeps = corr = 0
    while sweeps < max_sweeps:
        pr.sweeps(k)
        sweeps += k
        rms, emax, s2 = pr.measure()
        if rms <= tol:
            break
        if mode == "nlgs" or corr >= max_corr:
            continue
        corr += 1
        rn, rt, drn, drt = pr.newton(eps)
        if mode == "smooth":
            pr.set_r(rn + drn, rt + drt)
            continue
        for t in 0.5 ** np.arange(7):
            pr.set_r(rn + t * drn, rt + t * drt)
            if pr.measure()[2] < s2:
                break
        else:
            pr.set_r(rn, rt)
    return sweeps, corr, rms, emax


def deadband(p, gtol, beta=0.05, theta_h=0.5 * 2.5e-4):
    """The problem with s(g) = 0 for |g| < gtol (and β (g + gtol) below −gtol)."""
    cf = p["cflt"].copy()
    g = cf[:, L.GAP]
    shift = np.where(g >= gtol, g, np.where(g > -gtol, 0.0, beta * (g + gtol))) / theta_h
    cf[:, L.QN] += shift - cf[:, L.SHIFT]
    cf[:, L.SHIFT] = shift
    return dict(p, cflt=cf)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problems")
    ap.add_argument("which", help="comma-separated indices or 'all'")
    ap.add_argument("mode", choices=("nlgs", "smooth", "search", "deadband"))
    ap.add_argument("--tol", type=float, default=1e-5, help="e_rms to reach [m/s]")
    ap.add_argument("--sweeps", type=int, default=5, help="NLGS sweeps between corrections")
    ap.add_argument("--eps", type=float, default=1e-2, help="α / W_nn")
    ap.add_argument("--max-sweeps", type=int, default=4000)
    ap.add_argument("--max-corr", type=int, default=1000)
    ap.add_argument("--gtol", type=float, default=1e-7, help="deadband half-width [m]")
    ap.add_argument("--reuse", choices=("none", "problem", "run"), default="none",
                    help="the corrections' factor: new each time (none), the first correction's "
                         "for a problem's others (problem), carried on to the next problems (run); "
                         "with a reused factor the correction is GMRES preconditioned by it")
    ap.add_argument("--rtol", type=float, default=1e-3, help="GMRES's relative residual")
    ap.add_argument("--refactor", type=int, default=20,
                    help="a new factor when GMRES needs more products than this")
    a = ap.parse_args(argv)
    invm, probs = load(a.problems)
    idx = range(len(probs)) if a.which == "all" else [int(i) for i in a.which.split(",")]
    rows = []
    linear = Reused(a.rtol, a.refactor) if a.reuse != "none" else Exact()
    for i in idx:
        p = deadband(probs[i], a.gtol) if a.mode == "deadband" else probs[i]
        pr = Problem(invm, p)
        if a.reuse == "problem":
            linear = Reused(a.rtol, a.refactor)
        f0, s0 = linear.factors, linear.solves
        pr.linear = linear
        mode = "nlgs" if a.mode == "deadband" else a.mode
        sw, corr, rms, emax = run(pr, mode, a.tol, a.sweeps, a.eps, a.max_sweeps, a.max_corr)
        rows.append((sw, corr))
        print(f"{i:4d} t={probs[i]['t']:.4f} nc={pr.nc}: sweeps {sw:5d} corrections {corr:4d} "
              f"factors {linear.factors - f0:3d} solves {linear.solves - s0:4d} "
              f"e_rms {rms:.1e} max {emax:.1e} m/s", flush=True)
    summary(rows, a.max_sweeps)


if __name__ == "__main__":
    sys.exit(main())
