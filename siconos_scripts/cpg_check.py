"""Siconos's fc2d_cpg against fc2d_nsgs on exported local problems (issue 12, outside check).

    /usr/bin/python3 siconos_scripts/cpg_check.py PROBLEMS.npz [ITERS ...]

PROBLEMS.npz: n, and per problem i W{i}_data/_indices/_indptr (CSR), q{i}, mu{i}, t{i}
(scripts/cpg_export in scripts/cpg_proto.py writes it). Both solvers start from r = 0
(fc2d_driver ignores the r it is given); each runs exactly ITERS iterations (tolerance 0) and
the natural-map error of its answer, normalised by ‖q‖ + 1 as incore's `error`, is computed here
in numpy. Prints, per problem and solver, the error after each ITERS.
"""
import sys

import numpy as np
import siconos.numerics as sn


def error(W, q, mu, r):
    w = W @ r + q
    rn, rt, wn, wt = r[0::2], r[1::2], w[0::2], w[1::2]
    xn = rn - (wn + mu * np.abs(wt))
    xt = rt - wt
    at = np.abs(xt)
    apex = mu * at <= -xn
    edge = ~apex & (at > mu * xn)
    pn = np.where(apex, 0.0, np.where(edge, (mu * at + xn) / (mu * mu + 1.0), xn))
    pt = np.where(apex, 0.0, np.where(edge, mu * pn * np.sign(xt), xt))
    return float(np.sqrt(((rn - pn) ** 2 + (rt - pt) ** 2).sum()) / (np.linalg.norm(q) + 1.0))


def main(path, iters):
    d = np.load(path)
    for i in range(int(d["n"])):
        data, ind, ptr = d[f"W{i}_data"], d[f"W{i}_indices"], d[f"W{i}_indptr"]
        n = len(ptr) - 1
        W = np.zeros((n, n))
        for row in range(n):
            W[row, ind[ptr[row]:ptr[row + 1]]] = data[ptr[row]:ptr[row + 1]]
        q, mu = d[f"q{i}"], d[f"mu{i}"]
        out = []
        for name in ("NSGS", "CPG"):
            errs = []
            for it in iters:
                prob = sn.FrictionContactProblem(2, n // 2, W.copy(), q.copy(), mu.copy())
                opt = sn.SolverOptions(getattr(sn, f"SICONOS_FRICTION_2D_{name}"))
                opt.dparam[sn.SICONOS_DPARAM_TOL] = 0.0
                opt.iparam[sn.SICONOS_IPARAM_MAX_ITER] = it
                r, u = np.zeros(n), np.zeros(n)
                sn.fc2d_driver(prob, r, u, opt)
                errs.append(error(W, q, mu, r))
            out.append(f"{name} " + " ".join(f"{e:.1e}" for e in errs))
        print(f"t={float(d[f't{i}']):.3f} nc={n // 2} | " + " | ".join(out), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], [int(a) for a in sys.argv[2:]] or [10, 30, 100, 300, 1000, 3000])
