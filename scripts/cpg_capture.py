"""Capture pre-NLGS local problems (after warm_start, before nlgs) of a default 5-Hz run.

    python scripts/cpg_capture.py SAMPLE.json T0 T1 EVERY OUT.npz

Steps the run with the defaults from t = 0 to T1; at every step whose t lies in [T0, T1) and is a
multiple of EVERY steps it repeats the step's first stages (prediction, detection, W blocks,
v_free, q, warm start) on the live state, keeps cint, cflt (RN, RT = the warm start), v (v_free +
M⁻¹Hᵀ r_warm), the predicted positions qm and wall D's x-velocity, restores the state and takes the real step. The stored
problem is exactly the one the real step's nlgs starts from.
"""
import json
import sys
import time

import numpy as np

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.mechanics import detect, kernels, layout as L, solve


def pre_nlgs(sim):
    """The stages of kernels._local_problem on sim's state; returns nc (sim.v is left warm)."""
    p = sim.par
    h, th = p[L.P_H], p[L.P_THETA]
    kernels.predict_positions(sim.q, sim.v, h, th, sim.qm)
    detect.transform_vertices(sim.qm, sim.kind, sim.voff, sim.vbody, sim.vworld)
    nc = detect.detect_contacts(sim.qm, sim.kind, sim.voff, sim.vworld, sim.radius, sim.wnorm,
                                sim.mat, sim.mutab, p[L.P_MARGIN], sim.cint, sim.cflt)
    assert 0 <= nc <= sim.cint.shape[0]
    kernels._local_problem(sim.q, sim.v, sim.invm, sim.fext, p, sim.qm, sim.cint, sim.cflt, nc,
                           sim.wkeys, sim.wr, sim.wcount, sim.kind)
    return nc


def main(sample_path, t0, t1, every, out):
    sample = json.loads(open(sample_path).read())
    sim = build_run(sample, RunParams())
    d = sim.wall_index["right"]
    n1 = int(round(t1 / sim.dt))
    probs = []
    c0 = time.process_time()
    for k in range(n1):
        if k * sim.dt >= t0 and k % every == 0:
            q, v, t = sim.q.copy(), sim.v.copy(), sim.par[L.P_T]
            vd = float(sim.v[d, 0])
            nc = pre_nlgs(sim)
            probs.append(dict(nc=nc, cint=sim.cint[:nc].copy(), cflt=sim.cflt[:nc].copy(),
                              v=sim.v.copy(), qm=sim.qm.copy(), t=t, vd=vd, step=k))
            sim.q[:] = q
            sim.v[:] = v
            sim.par[L.P_T] = t
        st = sim.step()
        if probs and probs[-1]["step"] == k:
            probs[-1]["nlgs_sweeps"] = int(st[L.ST_ITER])
            probs[-1]["nlgs_error"] = float(st[L.ST_ERROR])
            probs[-1]["nc_check"] = sim.nc
    flat = {f"{key}_{i}": val for i, p in enumerate(probs) for key, val in p.items()}
    np.savez(out, invm=sim.invm, n=len(probs), **flat)
    print(f"{len(probs)} problems, {time.process_time() - c0:.0f} s CPU; t, vD [mm/s], nc, sweeps:")
    for p in probs:
        assert p["nc_check"] == p["nc"]
        print(f"  t={p['t']:.4f} vD={1e3 * p['vd']:+8.3f} nc={p['nc']} sweeps={p['nlgs_sweeps']}"
              f" err={p['nlgs_error']:.2e}")


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], float(a[1]), float(a[2]), int(a[3]), a[4])
