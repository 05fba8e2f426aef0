"""Friction of the sphere-clump grains: the two-blocks test and the effective friction.

Invocation (YADE's interpreter):

    OMP_NUM_THREADS=1 yade -n -x yade_scripts/friction_test.py MODE OUT.json [KEY=VALUE ...]

MODE
  push   a block B (0.12 m × 0.025 m) on the floor, a block A (0.025 m square) on it, both
         clumps built like the grains (clumps.py) with density 2700 kg/m³ per metre; after a
         damped settle, A is pushed horizontally by P = push·m_A·g for `time` s with no damping.
         Reports the displacements of A and B, the per-contact ratio |f_t|/f_n of the A–B
         sphere contacts in sliding, and the effective friction of the pair while A slides,
         mu_eff = (P − m_A ā)/(m_A g) (ā the mean acceleration of A).
  ramp   the same blocks, P rising at `rate`·m_A·g per second: the effective static friction
         is P/(m_A g) when A has moved 0.1 r.
KEYs: defaults.json (kn, spacing, corner_frac, mu_contact_gg, law, zeta, radius_frac, ...),
and push (0.5), time (0.2 s), rate (2 /s), offset (x offset of A in units of r, 0),
mu_gg (0.4), mu_hwall (0.4), corner (corner shape of A: 'square' or 'wedge' (a 60° corner down)).
The result is written as JSON to OUT.json; exit 0, or 2 on bad arguments.
"""
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))
import clumps  # noqa: E402

from yade import O, Vector3, utils  # noqa: E402
from yade.wrapper import (Bo1_Sphere_Aabb, Bo1_Wall_Aabb, ForceResetter,  # noqa: E402
                          InsertionSortCollider, InteractionLoop, NewtonIntegrator)

RHO = 2700.0
D_MIN = 0.025


def parse(argv):
    opt = dict(clumps.DEFAULTS, push=0.5, time=0.2, rate=2.0, offset=0.0, mu_gg=0.4,
               mu_hwall=0.4, corner="square")
    for kv in argv:
        k, _, v = kv.partition("=")
        if k not in opt:
            raise ValueError(f"unknown key {k!r}")
        if k in ("law", "corner"):
            opt[k] = v
        elif v == "None":
            opt[k] = None
        else:
            opt[k] = float(v)
    return opt


def polygon_props(verts):
    v = np.asarray(verts, float)
    c = clumps.centroid(v)
    v = v - c
    x, y = v[:, 0], v[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    a = 0.5 * cr.sum()
    j = (cr * (x * x + x * xn + xn * xn + y * y + y * yn + yn * yn)).sum() / 12.0
    return v, c, RHO * a, RHO * j


def build(opt):
    O.reset()
    kn = float(opt["kn"])
    r = float(opt["radius_frac"]) * D_MIN
    mu = (float(opt["mu_gg_factor"]) * opt["mu_gg"] if opt["mu_contact_gg"] is None
          else float(opt["mu_contact_gg"]))
    wb, hb = 0.12, 0.025
    vb, cb, mb, ib = polygon_props([[-wb / 2, 0], [wb / 2, 0], [wb / 2, hb], [-wb / 2, hb]])
    if opt["corner"] == "wedge":     # an isosceles triangle standing on its 60° corner
        s = 0.025
        va, ca, ma, ia = polygon_props([[0, 0], [s / 2, s * math.sqrt(3) / 2], [-s / 2, s * math.sqrt(3) / 2]])
    else:
        va, ca, ma, ia = polygon_props([[0, 0], [0.025, 0], [0.025, 0.025], [0, 0.025]])
        ca = ca - np.array([0.0125, 0.0])
    m_min = min(ma, mb)
    cn = 2.0 * float(opt["zeta"]) * math.sqrt(kn * 0.5 * m_min)
    model = clumps.ContactModel(O, opt["law"], kn, float(opt["ks_ratio"]), cn, r,
                                float(opt["corner_frac"]) * r, mu, opt["mu_hwall"], 0.0)
    floor = O.bodies.append(utils.wall(0.0, axis=1, sense=1, material=model.hwall))
    B, _, _ = clumps.add_polygon_clump(O, model, vb, cb[0], cb[1], 0.0, mb, ib, float(opt["spacing"]))
    A, ida, _ = clumps.add_polygon_clump(O, model, va, ca[0] + float(opt["offset"]) * r,
                                         ca[1] + hb, 0.0, ma, ia, float(opt["spacing"]))
    ig2, ip2, law2 = model.functors()
    O.engines = [ForceResetter(),
                 InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Wall_Aabb()], verletDist=0.2 * r),
                 InteractionLoop(ig2, ip2, law2),
                 NewtonIntegrator(gravity=(0.0, -9.81, 0.0), damping=0.5, label="newton")]
    O.dt = float(opt["dt_factor"]) * math.sqrt(m_min / kn)
    return {"A": A, "B": B, "members_A": set(ida), "m_A": ma, "m_B": mb, "r": r, "floor": floor,
            "mu_contact": mu, "kn": kn}


def advance(n):
    """n steps now (O.run(n, True) polls for the end and loses tens of ms per call)."""
    for _ in range(n):
        O.step()


def ab_contacts(m):
    """(fn, |ft|, tan φ) of every real sphere contact between A and B."""
    out = []
    for I in O.interactions:
        if not I.isReal:
            continue
        ia, ib = I.id1 in m["members_A"], I.id2 in m["members_A"]
        if ia == ib:
            continue
        other = I.id2 if ia else I.id1
        if O.bodies[other].clumpId != m["B"]:
            continue
        out.append((I.phys.normalForce.norm(), I.phys.shearForce.norm(), I.phys.tangensOfFrictionAngle))
    return out


def settle(m):
    newton = next(e for e in O.engines if isinstance(e, NewtonIntegrator))
    advance(int(0.05 / O.dt))
    for b in (m["A"], m["B"]):
        O.bodies[b].state.vel = Vector3(0, 0, 0)
        O.bodies[b].state.angVel = Vector3(0, 0, 0)
    newton.damping = 0.0


def push(opt, m):
    settle(m)
    A, B = O.bodies[m["A"]], O.bodies[m["B"]]
    P = float(opt["push"]) * m["m_A"] * 9.81
    O.forces.setPermF(m["A"], Vector3(P, 0, 0))
    xa0, xb0 = A.state.pos[0], B.state.pos[0]
    n = int(float(opt["time"]) / O.dt)
    chunk = max(1, n // 200)
    ts, xs, ratios, fsum = [], [], [], []
    t0 = O.time
    for _ in range(200):
        advance(chunk)
        ts.append(O.time - t0)
        xs.append(A.state.pos[0] - xa0)
        c = ab_contacts(m)
        slide = [ft / fn for fn, ft, tf in c if fn > 0 and ft >= (1 - 1e-6) * tf * fn]
        ratios += slide
        fsum.append((sum(fn for fn, _, _ in c), sum(ft for _, ft, _ in c)))
    t, x = np.array(ts), np.array(xs)
    moved = x[-1] - x[0] > 0.5 * m["r"]
    res = {"mode": "push", "push": float(opt["push"]), "dx_A": float(x[-1]),
           "dx_B": float(B.state.pos[0] - xb0), "slides": bool(moved),
           "n_sliding_contact_samples": len(ratios),
           "ratio_min": float(min(ratios)) if ratios else None,
           "ratio_max": float(max(ratios)) if ratios else None,
           "mu_contact": m["mu_contact"]}
    if moved:
        # mean acceleration of A from x = x0 + v0 t + a t²/2 over the sliding part
        k = x > 0.05 * m["r"]
        if k.sum() >= 5:
            coef = np.polyfit(t[k], x[k], 2)
            a = 2.0 * coef[0]
            res["a_A"] = float(a)
            res["mu_eff"] = float(opt["push"]) - a / 9.81
            res["slide_distance_over_spacing"] = float((x[-1] - x[k][0]) / (float(opt["spacing"]) * m["r"]))
    return res


def ramp(opt, m):
    settle(m)
    A = O.bodies[m["A"]]
    xa0 = A.state.pos[0]
    rate = float(opt["rate"]) * m["m_A"] * 9.81
    t0 = O.time
    step = max(1, int(1e-4 / O.dt))
    while O.time - t0 < 1.0 / float(opt["rate"]):
        P = rate * (O.time - t0)
        O.forces.setPermF(m["A"], Vector3(P, 0, 0))
        advance(step)
        if A.state.pos[0] - xa0 > 0.1 * m["r"]:
            return {"mode": "ramp", "mu_static": P / (m["m_A"] * 9.81), "offset": float(opt["offset"]),
                    "mu_contact": m["mu_contact"]}
    return {"mode": "ramp", "mu_static": None, "offset": float(opt["offset"]), "mu_contact": m["mu_contact"]}


def main(argv):
    if len(argv) < 3 or argv[1] not in ("push", "ramp"):
        print("usage: yade -n -x friction_test.py push|ramp OUT.json [KEY=VALUE ...]", file=sys.stderr)
        return 2
    try:
        opt = parse(argv[3:])
    except ValueError as e:
        print(f"friction_test: error: {e}", file=sys.stderr)
        return 2
    m = build(opt)
    res = push(opt, m) if argv[1] == "push" else ramp(opt, m)
    res.update(kn=m["kn"], spacing=float(opt["spacing"]), corner_frac=float(opt["corner_frac"]),
               law=opt["law"], corner=opt["corner"], dt=O.dt)
    with open(argv[2], "w") as fh:
        json.dump(res, fh, indent=1)
    return 0


try:
    code = main(sys.argv)
except Exception as e:
    import traceback
    traceback.print_exc()
    print(f"friction_test: error: {type(e).__name__}: {e}", file=sys.stderr)
    code = 1
sys.stdout.flush()
sys.stderr.flush()
os._exit(code)
