"""Siconos's fc2d_cpg against fc2d_nsgs on exported local problems (issue 12, outside check).

    /usr/bin/python3 siconos_scripts/cpg_check.py PROBLEMS.npz [ITERS ...]

PROBLEMS.npz: n, and per problem i W{i}_data/_indices/_indptr (CSR), q{i}, mu{i}, t{i}
(scripts/cpg_export in scripts/cpg_proto.py writes it). Both solvers start from r = 0
(fc2d_driver ignores the r it is given); each runs exactly ITERS iterations (tolerance 0) and
the error of its answer is Siconos's fc2d_compute_error (solve_fclib.siconos_errors), normalised
by ‖q‖ + 1 as incore's `error`. Prints, per problem and solver, the error after each ITERS.
"""
import sys

import numpy as np
import siconos.numerics as sn

from solve_fclib import siconos_errors    # this folder: Siconos's own fc2d_compute_error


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
                e = siconos_errors(prob, q, r)
                if e is None:
                    sys.exit("cpg_check: fc2d_compute_error not found in libsiconos_numerics")
                errs.append(e["error_incore_norm"])
            out.append(f"{name} " + " ".join(f"{e:.1e}" for e in errs))
        print(f"t={float(d[f't{i}']):.3f} nc={n // 2} | " + " | ".join(out), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], [int(a) for a in sys.argv[2:]] or [10, 30, 100, 300, 1000, 3000])
