"""The issue-12 table: work to reach the natural-map error 1e-4 and 1.6e-5 from the same warm
start, NLGS against two projected conjugate gradients, per box size and phase.

    python scripts/cpg_table.py OUT.json SIZE=PROBLEMS.npz[,PROBLEMS.npz] ...
    python scripts/cpg_table.py --summary OUT.json

Problems from scripts/cpg_capture.py. Phase: jammed when wall D's |v_x| at the step's start is
≤ 2 mm/s, unjammed when ≥ 9 mm/s (in between: left out). Work: NLGS sweeps; CPG (Renouf–Alart
projected step and conjugation, cpg_proto.cpg, shift every iteration) 2 per iteration (two W
products); MPRGP (mprgp_proto.mprgp, Jacobi-scaled, shift every 5 steps) its W products (its
‖A‖ estimate, 20 products, not counted). Each method runs at most 2000 sweeps' worth of work;
a target not reached counts as None. The table gives per group the median of the ratio
(method's work)/(NLGS's work), None counted as infinite (worse than any).
"""
import json
import sys

import numpy as np

import cpg_proto as cp
from mprgp_proto import mprgp

MAX_WORK = 2000
JAMMED, UNJAMMED = 2e-3, 9e-3


def measure(prob, invm):
    W, q, mu, r0 = cp.local(prob, invm)
    en = cp.nlgs_errors(prob, invm, MAX_WORK)
    _, ec = cp.cpg(W, q, mu, r0, MAX_WORK // 2, shift_every=1)
    _, hm = mprgp(W, q, mu, r0, MAX_WORK, shift_every=5, scaled=True)
    out = {"t": float(prob["t"]), "vd": float(prob["vd"]), "nc": int(prob["nc"]),
           "e0": cp.natural_map_error(W, q, mu, r0),
           "default_sweeps": int(prob["nlgs_sweeps"]), "default_error": float(prob["nlgs_error"])}
    for t in cp.TARGETS:
        k = cp.first_below(ec, t)
        out[f"nlgs_{t:g}"] = cp.first_below(en, t)
        out[f"cpg_{t:g}"] = None if k is None else 2 * k
        out[f"mprgp_{t:g}"] = cp.work_to(hm, t)
    out["cpg_min_error"] = float(min(ec))
    out["mprgp_min_error"] = float(min(e for _, e in hm))
    return out


def ratio(a, b):
    return np.inf if a is None else (a / b if b else np.inf)


def main(out, specs):
    rows = []
    for spec in specs:
        size, paths = spec.split("=")
        for path in paths.split(","):
            invm, probs = cp.load(path)
            for p in probs:
                v = abs(float(p["vd"]))
                phase = "jammed" if v <= JAMMED else "unjammed" if v >= UNJAMMED else None
                if phase is None:
                    continue
                row = dict(size=size, phase=phase, file=path, **measure(p, invm))
                rows.append(row)
                print(json.dumps(row), flush=True)
    with open(out, "w") as f:
        json.dump(rows, f, indent=1)
    summary(rows)


def inf(x):
    return np.inf if x is None else x


def summary(rows):
    """Per size and phase: medians of the work to each target and of the ratios to NLGS."""
    print("\nsize phase n | target: NLGS sweeps median [range]; CPG, MPRGP work median, "
          "median ratio to NLGS, reached")
    for size in dict.fromkeys(r["size"] for r in rows):
        for phase in ("jammed", "unjammed"):
            g = [r for r in rows if r["size"] == size and r["phase"] == phase]
            if not g:
                continue
            parts = []
            for t in cp.TARGETS:
                nl = [r[f"nlgs_{t:g}"] for r in g]
                s = (f"{t:g}: NLGS {np.median([inf(x) for x in nl]):.0f} "
                     f"[{min(map(inf, nl)):.0f}, {max(map(inf, nl)):.0f}] "
                     f"({sum(x is not None for x in nl)}/{len(nl)})")
                for m in ("cpg", "mprgp"):
                    w = [r[f"{m}_{t:g}"] for r in g]
                    rat = [ratio(r[f"{m}_{t:g}"], r[f"nlgs_{t:g}"]) for r in g]
                    s += (f"; {m} {np.median([inf(x) for x in w]):.0f}"
                          f" ×{np.median(rat):.2g} ({sum(x is not None for x in w)}/{len(w)})")
                parts.append(s)
            print(f"{size} {phase} {len(g)} | " + " | ".join(parts))


if __name__ == "__main__":
    if sys.argv[1] == "--summary":          # the table again from a saved OUT.json
        summary(json.load(open(sys.argv[2])))
    else:
        main(sys.argv[1], sys.argv[2:])
