"""A two-level NLGS: sweeps, and between them a coarse correction over rigid clusters of grains.

    python scripts/twolevel_proto.py PROBLEMS.npz IDX[,IDX…]|all [options]

PROBLEMS.npz from scripts/cpg_capture.py (with the predicted positions qm). The exact Newton
correction of scripts/newton_proto.py cuts NLGS's sweeps tenfold on the 950-grain box but needs a
factorization of the bodies' whole matrix every few sweeps (docs/performance/direct-correction.md).
Here the correction is restricted to a coarse space, as a two-grid method's is: the grains are
grouped into square clusters of CLUSTER × CLUSTER pitches, each cluster moves rigidly (3 dofs about
its centroid; wall D its own dofs), Δv = P Δc, and the Galerkin system

    Pᵀ (M + Σ_stick H_cᵀH_c/α + Σ_slide (h_n + σμh_t)ᵀh_n/α) P Δc = Pᵀ b

(newton_proto's statuses, proximal α = EPS·W_nn) is as small as the number of clusters. A contact
inside a cluster has H_c P = 0 and drops out of it by itself. The impulses then change on the
contacts between clusters (Δr from their rows, newton_proto's formulas) and, with --interior, also
inside the clusters: the least-norm Δr_in of each cluster's inner contacts that makes its grains
follow the cluster's rigid motion (H_inᵀ Δr_in = M P Δc − H_outᵀ Δr_out per grain). Every impulse
is projected onto its cone and the velocities recomputed from them (v = v_free + M⁻¹Hᵀr), so NLGS's
invariant holds; the sweeps that follow smooth what the coarse space cannot represent.
"""
import argparse
import sys

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from incore.mechanics import layout as L
from newton_proto import Problem, load, summary

PITCH = 0.05      # grain spacing of the prepared packings [m]


class TwoLevel(Problem):
    def __init__(self, invm, p, size):
        super().__init__(invm, p)
        q = p["qm"]
        nb = self.nb
        grain = np.all(invm > 0, axis=1)
        lo = q[grain, :2].min(axis=0)
        cell = np.floor((q[:, :2] - lo) / (size * PITCH)).astype(int)
        key = np.where(grain, cell[:, 0] * 100000 + cell[:, 1], -1)
        ids = {k: n for n, k in enumerate(sorted(set(key[grain])))}
        cl = np.full(nb, -1)
        cl[grain] = [ids[k] for k in key[grain]]
        ncl = len(ids)
        # coarse dofs: 3 per grain cluster, then one per free dof of a mobile wall
        rows, cols, vals = [], [], []
        cent = np.zeros((ncl, 2))
        mass = np.zeros(ncl)
        m = np.where(invm[:, 0] > 0, 1.0 / np.where(invm[:, 0] > 0, invm[:, 0], 1.0), 0.0)
        for i in np.flatnonzero(grain):
            cent[cl[i]] += m[i] * q[i, :2]
            mass[cl[i]] += m[i]
        cent /= mass[:, None]
        ncoarse = 3 * ncl
        for i in range(nb):
            if grain[i]:
                k = cl[i]
                dx, dy = q[i, 0] - cent[k, 0], q[i, 1] - cent[k, 1]
                rows += [3 * i, 3 * i, 3 * i + 1, 3 * i + 1, 3 * i + 2]
                cols += [3 * k, 3 * k + 2, 3 * k + 1, 3 * k + 2, 3 * k + 2]
                vals += [1.0, -dy, 1.0, dx, 1.0]
            else:
                for d in range(3):
                    if invm[i, d] > 0:
                        cl[i] = ncl + i          # its own cluster
                        rows.append(3 * i + d)
                        cols.append(ncoarse)
                        vals.append(1.0)
                        ncoarse += 1
        self.cl = cl
        self.P = sp.csr_matrix((vals, (rows, cols)), shape=(3 * nb, ncoarse))[self.free]
        self.ncoarse = ncoarse
        self.grain = grain
        ci = self.cint0
        self.inter = cl[ci[:, L.A]] != cl[ci[:, L.B]]
        # per cluster: its grains' free dofs and its inner contacts (for --interior)
        self.members = [np.flatnonzero(cl == k) for k in range(ncl)]
        self.inner = [np.flatnonzero((~self.inter) & (cl[ci[:, L.B]] == k)) for k in range(ncl)]

    def coarse(self, eps, interior):
        cf, st = self.cflt, self.cint[:, L.STATUS]
        rn, rt = cf[:, L.RN].copy(), cf[:, L.RT].copy()
        u = self.H @ self.v.ravel()
        un, ut = u[0::2] + cf[:, L.SHIFT], u[1::2]
        ia = 1.0 / (eps * cf[:, L.WNN])
        closed = rn > 0
        stick = (st == L.STICK) & closed & self.inter
        slide = (st == L.SLIDE) & closed & self.inter
        sg = np.sign(rt)
        f = self.free
        Hn, Ht = self.H[0::2][:, f], self.H[1::2][:, f]
        HnP, HtP = (Hn @ self.P).toarray(), (Ht @ self.P).toarray()
        D = HnP + (sg * cf[:, L.MU])[:, None] * HtP
        Pd = self.P.toarray()
        mf = 1.0 / self.minv[f]
        K = (Pd.T * mf) @ Pd + (HnP.T * (ia * stick)) @ HnP + (HtP.T * (ia * stick)) @ HtP \
            + (D.T * (ia * slide)) @ HnP
        b = -(HnP.T @ (ia * stick * un) + HtP.T @ (ia * stick * ut) + D.T @ (ia * slide * un))
        dc = sla.solve(K, b)
        dun, dut = HnP @ dc, HtP @ dc
        drn = np.where(stick | slide, -(un + dun) * ia, 0.0)
        drt = np.where(stick, -(ut + dut) * ia, np.where(slide, sg * cf[:, L.MU] * drn, 0.0))
        if interior:
            dvf = np.zeros(3 * self.nb)
            dvf[f] = Pd @ dc
            dr = np.column_stack([drn, drt]).ravel()
            need = mf * dvf[f] - (self.H.T @ dr)[f]     # impulse each free dof still needs
            need_full = np.zeros(3 * self.nb)
            need_full[f] = need
            for k, cs in enumerate(self.inner):
                cs = cs[closed[cs]]
                if len(cs) == 0:
                    continue
                dofs = (3 * self.members[k][:, None] + np.arange(3)).ravel()
                rows = np.column_stack([2 * cs, 2 * cs + 1]).ravel()
                Hk = self.H[rows][:, dofs].toarray()           # (2n_in, dofs)
                x = np.linalg.lstsq(Hk.T, need_full[dofs], rcond=None)[0]
                drn[cs] += x[0::2]
                drt[cs] += x[1::2]
        return rn, rt, drn, drt


def run(pr, tol, k, eps, max_sweeps, interior, first):
    sweeps = corr = 0
    while sweeps < max_sweeps:
        n = first if sweeps == 0 else max(k, 1)
        pr.sweeps(n)
        sweeps += n
        rms, emax, _ = pr.measure()
        if rms <= tol:
            break
        if k == 0:
            continue
        corr += 1
        rn, rt, drn, drt = pr.coarse(eps, interior)
        pr.set_r(rn + drn, rt + drt)
    return sweeps, corr, rms, emax


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problems")
    ap.add_argument("which", help="comma-separated indices or 'all'")
    ap.add_argument("--tol", type=float, default=3e-5, help="e_rms to reach [m/s]")
    ap.add_argument("--sweeps", type=int, default=5, help="NLGS sweeps between corrections "
                    "(0: NLGS alone)")
    ap.add_argument("--first", type=int, default=5, help="sweeps before the first correction")
    ap.add_argument("--eps", type=float, default=1e-2, help="α / W_nn")
    ap.add_argument("--cluster", type=float, default=3.0, help="cluster side [pitches]")
    ap.add_argument("--interior", action="store_true")
    ap.add_argument("--max-sweeps", type=int, default=2000)
    a = ap.parse_args(argv)
    invm, probs = load(a.problems)
    idx = range(len(probs)) if a.which == "all" else [int(i) for i in a.which.split(",")]
    rows = []
    for i in idx:
        pr = TwoLevel(invm, probs[i], a.cluster)
        sw, corr, rms, emax = run(pr, a.tol, a.sweeps, a.eps, a.max_sweeps, a.interior,
                                  a.first if a.sweeps else 1)
        rows.append((sw, corr))
        print(f"{i:4d} t={probs[i]['t']:.4f} nc={pr.nc} coarse dofs {pr.ncoarse}: sweeps {sw:5d} "
              f"corrections {corr:4d} e_rms {rms:.1e} max {emax:.1e} m/s", flush=True)
    summary(rows, a.max_sweeps)


if __name__ == "__main__":
    sys.exit(main())
