"""Does the stick solve's division set the NLGS update's cost? A measurement, not package code.

The NLGS update's chain (read v, local velocity, solve, scatter the impulse into v) is serial
when consecutive contacts share a body. The stick case divides twice by det = Wnn Wtt − Wnt²,
which is fixed for the step. Variant `inv` multiplies by 1/det computed once per step instead
(not the same bits: x/det and x·(1/det) differ in the last place). Both sweeps here are copies
of solve.sweep_range without the Quad sums (quad=False), on the paper box's local problem after
0.2 s of the default run, cold-started, alternating, several rounds.

    python scripts/idet_proto.py [ROUNDS] [SWEEPS] [SAMPLE.json]

A second question on the same loop: does the scatter into a fixed wall's velocity row (±0 added,
read back by the next contact on that wall) chain the wall contacts, which come one after the
other in the contact order? Variant `no fixed-wall writes` uses apply_impulse's skip_fixed_a.
"""
from __future__ import annotations

import json
import sys
import time
from importlib import resources

import numpy as np
from numba import njit

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.mechanics import layout as L
from incore.mechanics.solve import apply_impulse, local_velocity
from studies.bench import local_problem


@njit(cache=True, inline="always")
def _solve(wnn, wnt, wtt, idet, mu, bn, bt, use_inv):
    if bn >= 0.0:
        return 0.0, 0.0, L.OPEN
    det = wnn * wtt - wnt * wnt
    s = 1.0
    if det > 1e-12 * wnn * wtt:
        if use_inv:
            rn = (wnt * bt - wtt * bn) * idet
            rt = (wnt * bn - wnn * bt) * idet
        else:
            rn = (wnt * bt - wtt * bn) / det
            rt = (wnt * bn - wnn * bt) / det
        if rn > 0.0 and abs(rt) <= mu * rn:
            return rn, rt, L.STICK
        s = 1.0 if rt < 0.0 else -1.0
    for _ in range(2):
        den = wnn - s * mu * wnt
        if den > 0.0:
            rn = -bn / den
            rt = -s * mu * rn
            ut = wnt * rn + wtt * rt + bt
            if s * ut >= -L.SLIDE_TOL * (abs(wnt * rn) + abs(wtt * rt) + abs(bt)):
                return rn, rt, L.SLIDE
        s = -s
    return -bn / wnn, 0.0, L.SLIDE


@njit(cache=True)
def sweeps(v, invm, cint, cflt, idet, nc, n, use_inv, mobile):
    for _ in range(n):
        for c in range(nc):
            wnn = cflt[c, L.WNN]
            wnt = cflt[c, L.WNT]
            wtt = cflt[c, L.WTT]
            rn0 = cflt[c, L.RN]
            rt0 = cflt[c, L.RT]
            un, ut = local_velocity(v, cint, cflt, c)
            bn = un - wnn * rn0 - wnt * rt0
            bt = ut - wnt * rn0 - wtt * rt0
            rn, rt, st = _solve(wnn, wnt, wtt, idet[c], cflt[c, L.MU], bn + cflt[c, L.SHIFT], bt,
                                use_inv)
            if mobile:
                apply_impulse(v, invm, cint, cflt, c, rn - rn0, rt - rt0, True)
            else:
                apply_impulse(v, invm, cint, cflt, c, rn - rn0, rt - rt0)
            cflt[c, L.RN] = rn
            cflt[c, L.RT] = rt
            cint[c, 3] = st


def main(rounds=20, n=200, path=None):
    text = (open(path).read() if path else
            resources.files("incore").joinpath("data/paper_box_seed0.json").read_text())
    sample = json.loads(text)
    sim = build_run(sample, RunParams())
    for _ in range(800):
        sim.step()
    _, cint, cflt, nc, v0 = local_problem(sim)
    f = cflt[:nc]
    idet = 1.0 / (f[:, L.WNN] * f[:, L.WTT] - f[:, L.WNT] ** 2)
    variants = {"division": (False, False), "1/det once": (True, False),
                "no fixed-wall writes": (False, True), "both": (True, True)}
    t = {k: [] for k in variants}
    out = {}
    for r in range(rounds + 1):
        for k, (use_inv, mobile) in variants.items():
            v, ci, cf = v0.copy(), cint.copy(), cflt.copy()
            cf[:nc, L.RN] = cf[:nc, L.RT] = 0.0
            t0 = time.perf_counter_ns()
            sweeps(v, sim.invm, ci, cf, idet, nc, n, use_inv, mobile)
            if r:
                t[k].append((time.perf_counter_ns() - t0) / (nc * n))
            out[k] = cf[:nc, L.RN].copy()
    for k in variants:
        a = np.array(t[k])
        same = np.array_equal(out[k], out["division"])
        print(f"{k:21s} ns/update min {a.min():.2f} median {np.median(a):.2f}  same bits: {same}")
    walls = int((sim.kind[cint[:nc, L.A]] == L.WALL).sum())
    print("contacts", nc, "of which on a wall", walls)


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]), *sys.argv[3:4])
