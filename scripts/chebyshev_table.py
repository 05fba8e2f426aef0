"""Plain NLGS against the Chebyshev semi-iteration on captured local problems (solve.nlgs itself).

    python scripts/chebyshev_table.py PROBLEMS.npz [RHO ...]

PROBLEMS.npz from scripts/cpg_capture.py (a run's local problems as NLGS starts them). For plain
sweeps (ρ = 0) and each RHO (default 0.9 0.95): the sweeps to reach e_rms ≤ 1e-4, 5e-5, 3e-5 and
1e-5 m/s (the stopping rule reduced to res_tol: min_iter 1, Quad always met, error_tol 0;
checked every 5th sweep; at most 2000), median and 90th percentile over the problems, and the
accuracy res = e_rms/(G0 h) after exactly 50, 80, 100 and 200 sweeps (median, 90th percentile,
largest). Prints a markdown table; docs/performance/chebyshev.md holds the measured ones.
"""
import sys

import numpy as np

from incore.mechanics import layout as L, solve

TOLS = (1e-4, 5e-5, 3e-5, 1e-5)
FIXED = (50, 80, 100, 200)
H = 2.5e-4


def problems(path):
    z = np.load(path)
    invm = z["invm"]
    for i in range(int(z["n"])):
        yield invm, z[f"v_{i}"], z[f"cint_{i}"], z[f"cflt_{i}"]


def solve_copy(invm, v, cint, cflt, rho, min_iter, max_iter, res_tol):
    v, cint, cflt = v.copy(), cint.copy(), cflt.copy()
    nc = cint.shape[0]
    st = np.zeros(L.NSTAT)
    tol = 1e300 if res_tol > 0 else 1e-300          # Quad always met / never met
    solve.nlgs(v, invm, cint, cflt, nc, tol, min_iter, max_iter, 0.0, res_tol, 1.0, st, rho)
    return int(st[L.ST_ITER]), bool(st[L.ST_CONV]), solve.residual_rms(v, cint, cflt, nc)


def main(path, rhos):
    probs = list(problems(path))
    print(f"{len(probs)} problems from {path}\n")
    print("| ρ | sweeps to e_rms ≤ " + " / ".join(f"{t:g}" for t in TOLS) + " m/s: median (p90) "
          "| res after " + " / ".join(map(str, FIXED)) + " sweeps: median (p90, max) |")
    print("|---|---|---|")
    for rho in (0.0, *rhos):
        to = []
        for t in TOLS:
            n = [it if conv else np.inf for it, conv, _ in
                 (solve_copy(*p, rho, 1, 2000, t) for p in probs)]
            to.append(f"{np.median(n):.0f} ({np.percentile(n, 90):.0f})")
        fixed = []
        for s in FIXED:
            res = np.array([solve_copy(*p, rho, s, s, 0.0)[2] for p in probs]) / (L.G0 * H)
            fixed.append(f"{np.median(res):.4f} ({np.percentile(res, 90):.3f}, {res.max():.2f})")
        print(f"| {rho:g} | " + " / ".join(to) + " | " + " / ".join(fixed) + " |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], [float(x) for x in sys.argv[2:]] or [0.9, 0.95])
