"""NLGS's cost per contact and sweep on one box, plain sweeps against the Chebyshev semi-iteration.

    python scripts/nlgs_cost.py 95|950|9500 [ROUNDS]

The box's local problem after a few steps of the default 5-Hz run (the packaged paper box, the
packaged 950-grain box, or the paper box tiled 10 × 10), cold-started (studies.bench.local_problem),
solved by solve.nlgs itself for exactly 200 sweeps, the Quad sums from the 199th (as a run's steps
read them from min_iter on) or from the first, with ρ = 0 and 0.95; the variants alternate, the
first round is dropped (it may compile). To compare two commits, run it under each in turn
(PYTHONPATH=a worktree of the other): docs/performance/chebyshev.md holds such a comparison.
"""
import json
import sys
import time
from importlib import resources

import numpy as np

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.experiment.tile import tile_sample
from incore.mechanics import layout as L, solve
from studies.bench import local_problem

SWEEPS = 200


def problem(which):
    name = "box950_seed0.json" if which == "950" else "paper_box_seed0.json"
    sample = json.loads(resources.files("incore").joinpath("data/" + name).read_text())
    if which == "9500":
        sample = tile_sample(sample, 10, 10)
    sim = build_run(sample, RunParams())
    for _ in range(40 if which == "9500" else 400):
        sim.step()
    _, cint, cflt, nc, v0 = local_problem(sim)
    return sim.invm, cint, cflt, nc, v0


def ns_per_contact_sweep(invm, cint0, cflt0, nc, v0, rho, min_iter):
    v, cint, cflt = v0.copy(), cint0.copy(), cflt0.copy()
    stats = np.zeros(L.NSTAT)
    t0 = time.perf_counter_ns()
    solve.nlgs(v, invm, cint, cflt, nc, 1e-300, min_iter, SWEEPS, 0.0, 0.0, 1.0, stats, rho)
    return (time.perf_counter_ns() - t0) / (nc * SWEEPS)


def main(which, rounds=5):
    prob = problem(which)
    variants = {"plain, Quad from 199": (0.0, SWEEPS), "ρ 0.95, Quad from 199": (0.95, SWEEPS),
                "plain, Quad always": (0.0, 1), "ρ 0.95, Quad always": (0.95, 1)}
    t = {k: [] for k in variants}
    for r in range(rounds + 1):
        order = list(variants.items()) if r % 2 else list(variants.items())[::-1]
        for k, (rho, min_iter) in order:
            x = ns_per_contact_sweep(*prob, rho, min_iter)
            if r:
                t[k].append(x)
    print(f"{which} grains, {prob[3]} contacts, ns per contact and sweep (median, min):")
    for k, a in t.items():
        print(f"  {k:24s} {np.median(a):6.2f} {np.min(a):6.2f}")


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:3]))
