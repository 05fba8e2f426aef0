"""The confined box run by YADE on a packing prepared by incore: the second, independent engine.

Invocation (YADE's own interpreter, Debian's Python; imports YADE, the standard library, numpy):

    OMP_NUM_THREADS=1 yade -n -x yade_scripts/confined_box.py RUNDIR

RUNDIR must hold `sample.json` (the packing, as written by incore) and `params.json` with
`params` (every RunParams field, SI, as incore writes them) and optionally `yade` (this engine's
numerical settings, defaults.json; missing keys take the defaults). The script writes, each file
atomically (temporary name + os.replace): `timeseries.csv`, `snapshots.npz`, `run.json`, then
`DONE`. It prints `progress DONE TOTAL` lines (simulated steps, the settle included) on stdout. Exit codes: 0 done,
1 failure, 2 bad arguments or unreadable RUNDIR. There is no resume: an interrupted run is run
again from the start (the caller, studies/yade_engine.py, clears the folder's outputs).

Model (per metre of thickness: a 1 m extrusion along z; grains move in x-y, blockedDOFs 'zXY'):
- each polygon is a clump of spheres of radius r = radius_frac·d_min on its outline shrunk by r
  (clumps.py), with the polygon's mass and polar inertia; the clump's centre is the centroid;
- contacts (clumps.ContactModel): law 'viscel' (default), a linear spring–dashpot normal force
  (kn per sphere contact [N/m], cn = 2 zeta sqrt(kn m_min/2)) with a Coulomb-limited tangential
  spring ks = ks_ratio·kn (Ip2_ViscElMat_ViscElMat_ViscElPhys + Law2_ScGeom_ViscElPhys_Basic),
  or 'frict' (Ip2_FrictMat_FrictMat_FrictPhys + Law2_ScGeom_FrictPhys_CundallStrack, no
  dashpot); friction per contact by a MatchMaker: grain–grain mu_gg_factor·mu_gg (or
  mu_contact_gg; calibrated so that the clumps' effective friction is mu_gg), grain–floor/lid
  mu_hwall, grain–left/right mu_vwall;
- wall D: a dynamic wall body with blockedDOFs 'yzXYZ' and the run's wall_mass, pushed by an
  InterpolatingDirectedForceEngine with f(t) tabulated at every record instant; f_g, the mean
  force of the grains on D over a record interval, follows from D's momentum:
  m (v_end − v_start) = Σ dt (f_g − f);
- time step dt = dt_factor·sqrt(m_min/kn) (m_min the lightest grain: the clump's mass is what a
  member's contact works against), rounded down so that a whole number of steps spans one record
  interval (the run's dt·stride, as incore);
- settle: `settle_time` seconds under gravity with D fixed and local damping `settle_damping`
  (the sphere outline is not the polygon: corners are rounded, faces grooved, so the packing
  takes up a few µm); then velocities are zeroed, t = 0, D is released and the drive starts
  with NO numerical damping.

Recorded (one row every dt·stride s of simulated time, t = 0 first): t, x (displacement of D's
face since t = 0, outward), v, f (f(t), compressive positive), f_g (mean over the record
interval, as incore's impulse/dt; NaN at t = 0), phi (exact clipping of the polygons, not of the
spheres, in the sample's control volume, whose right edge follows D), phi_box, n_contacts (sphere contacts), f_floor, f_lid.
Snapshots every snapshot_interval: q, v of the grains (polygon frame), wall_x, and the contacts
aggregated per body pair (sum of the sphere-contact forces; point: fn-weighted mean; normal: the
direction of Σ fn_i n_i; status 0 open, 2 if every sphere contact of the pair slides, else 1).
"""
import json
import math
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))
import clumps  # noqa: E402  (this folder)
from polygons import Polygons, solid_fraction  # noqa: E402,F401

from yade import O, Vector3, utils  # noqa: E402
from yade.wrapper import (Bo1_Sphere_Aabb, Bo1_Wall_Aabb, ForceResetter,  # noqa: E402
                          InsertionSortCollider, InteractionLoop, InterpolatingDirectedForceEngine,
                          NewtonIntegrator, PyRunner)

DEFAULTS = clumps.DEFAULTS

COLUMNS = ["t", "x", "v", "f", "f_g", "phi", "phi_box", "n_contacts", "f_floor", "f_lid"]


# --------------------------------------------------------------------------- files
def atomic_write(path, write, mode="w"):
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path, obj):
    atomic_write(path, lambda fh: json.dump(obj, fh, indent=1, sort_keys=True))


# --------------------------------------------------------------------------- the model
def drive_force(run, t):
    """f(t) = (fmax+fmin)/2 − (fmax−fmin)/2 · sin(2πνt), compressive positive [N]."""
    return 0.5 * (run["fmax"] + run["fmin"]) - 0.5 * (run["fmax"] - run["fmin"]) * math.sin(
        2.0 * math.pi * run["nu"] * t)


def d_min(sample):
    ds = [g.get("d") or 2.0 * max(math.hypot(*v) for v in g["vertices"]) for g in sample["grains"]]
    return float(min(ds))


def build(sample, run, opt):
    """Materials, walls, clumps and engines. Returns a dict of ids and derived settings."""
    O.reset()
    kn = float(opt["kn"])
    r = float(opt["radius_frac"]) * d_min(sample)
    mu_gg = (float(opt["mu_gg_factor"]) * run["mu_gg"] if opt["mu_contact_gg"] is None
             else float(opt["mu_contact_gg"]))
    m_min = min(g["mass"] for g in sample["grains"])
    cn = 2.0 * float(opt["zeta"]) * math.sqrt(kn * 0.5 * m_min)
    model = clumps.ContactModel(O, opt["law"], kn, float(opt["ks_ratio"]), cn, r,
                                float(opt["corner_frac"]) * r, mu_gg, run["mu_hwall"], run["mu_vwall"])
    mats = {"hwall": model.hwall, "vwall": model.vwall}
    walls = {}
    for w in sample["walls"]:
        n = w["normal"]
        axis = 0 if abs(n[0]) > abs(n[1]) else 1
        sense = 1 if n[axis] > 0 else -1
        b = utils.wall(float(w["point"][axis]), axis=axis, sense=sense,
                       material=mats[w["material"]])
        walls[w["name"]] = O.bodies.append(b)
    clump_ids, n_spheres = [], 0
    member_grain = {}
    for i, g in enumerate(sample["grains"]):
        cid, ids, n_out = clumps.add_polygon_clump(O, model, g["vertices"], g["x"], g["y"],
                                                   g["theta"], g["mass"], g["inertia"],
                                                   float(opt["spacing"]))
        pos = O.bodies[cid].state.pos
        if math.hypot(pos[0] - g["x"], pos[1] - g["y"]) > 1e-9:
            raise RuntimeError(f"clump {i}: centre {pos} is not the centroid ({g['x']}, {g['y']})")
        clump_ids.append(cid)
        for m in ids:
            member_grain[m] = i
        n_spheres += len(ids)
    n = len(sample["grains"])
    wall_index = {walls[w["name"]]: n + k for k, w in enumerate(sample["walls"])}
    d = O.bodies[walls["right"]]
    d.state.mass = float(run["wall_mass"])
    d.state.inertia = Vector3(1.0, 1.0, 1.0)
    d.state.blockedDOFs = "xyzXYZ"        # fixed during the settle
    ig2, ip2, law2 = model.functors()
    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Wall_Aabb()], verletDist=0.2 * r),
        InteractionLoop(ig2, ip2, law2),
        NewtonIntegrator(gravity=(0.0, -run["g"], 0.0), damping=float(opt["settle_damping"]),
                         label="newton"),
    ]
    return {"walls": walls, "clumps": clump_ids, "member_grain": member_grain,
            "wall_index": wall_index, "r": r, "kn": kn, "n_spheres": n_spheres, "cn": cn,
            "m_min": m_min, "mu_contact_gg": mu_gg}


# --------------------------------------------------------------------------- the run
class Run:
    def __init__(self, rundir, sample, record, opt):
        self.dir = rundir
        self.sample = sample
        self.run = record["params"]
        self.version = record.get("version")
        self.opt = opt
        self.m = build(sample, self.run, opt)
        run = self.run
        self.rec_dt = run["dt"] * run["stride"]
        dt0 = float(opt["dt_factor"]) * math.sqrt(self.m["m_min"] / self.m["kn"])
        self.k = max(1, int(math.ceil(self.rec_dt / dt0 - 1e-9)))   # steps per record
        self.dt = self.rec_dt / self.k
        n_steps_incore = int(round(run["duration"] / run["dt"]))
        self.n_rec = int(math.ceil(n_steps_incore / run["stride"] - 1e-9))
        self.n_steps = self.n_rec * self.k
        O.dt = self.dt
        self.poly = Polygons(sample["grains"])
        self.cv = {k: float(v) for k, v in sample["control_volume"].items()}
        self.theta0 = np.array([g["theta"] for g in sample["grains"]])
        self.lid_y = next(float(w["point"][1]) for w in sample["walls"] if w["name"] == "lid")
        self.x0 = next(float(w["point"][0]) for w in sample["walls"] if w["name"] == "right")
        self.snap_dt = run["snapshot_every"] if run["snapshot_every"] > 0 else 1.0 / (20.0 * run["nu"])
        self.D = self.m["walls"]["right"]
        self.floor = self.m["walls"]["floor"]
        self.lid = self.m["walls"]["lid"]
        self.driving = False
        self.rows, self.snaps = [], []
        # orientation reference: the sample's angles theta0 belong to the clumps as built
        self.ori0 = [O.bodies[c].state.ori for c in self.m["clumps"]]

    # Every k-th step, a PyRunner after the interaction loop and before the drive and the
    # integrator records a row: at step j (O.time = t0 + j·dt) the positions are those of t_j
    # and the velocities those of t_j − dt/2 (leapfrog).
    def step_hook(self):
        if self.driving:
            self.record()

    def record(self):
        q, v = self.grain_state()
        self.rows.append(self.row(q))
        if O.time - self.t0 >= self.next_snap - 0.5 * self.rec_dt:
            self.snapshot(q, v)
            self.next_snap += self.snap_dt
        i = len(self.rows) - 1
        if i % self.progress_rec == 0:
            print(f"progress {self.n_settle + i * self.k} {self.n_settle + self.n_steps}", flush=True)

    def settle_progress(self):
        # the settle is a sixth of a 0.3-s run and takes minutes at 950 grains: shown as well
        print(f"progress {O.iter - self.iter_start} {self.n_settle + self.n_steps}", flush=True)

    def settle(self):
        n = self.n_settle
        if n > 0:
            self.iter_start = O.iter
            O.engines = O.engines + [PyRunner(iterPeriod=self.progress_every,
                                              command="settle_progress()", label="settle_progress")]
            O.run(n, True)
            O.engines = O.engines[:-1]
        for cid in self.m["clumps"]:
            st = O.bodies[cid].state
            st.vel = Vector3(0, 0, 0)
            st.angVel = Vector3(0, 0, 0)
        self.newton.damping = 0.0
        d = O.bodies[self.D]
        d.dynamic = True
        d.state.blockedDOFs = "yzXYZ"
        d.state.vel = Vector3(0, 0, 0)
        self.t0 = O.time
        self.iter0 = O.iter
        # the drive: f(t) tabulated at every record instant, linear in between (its error
        # against the sine is below (2πν·dt·stride)²/8 · (fmax−fmin)/2: 0.3 N at 10 Hz)
        self.f_nodes = [drive_force(self.run, i * self.rec_dt) for i in range(self.n_rec + 2)]
        drive = InterpolatingDirectedForceEngine(
            ids=[self.D], direction=Vector3(-1.0, 0.0, 0.0), wrap=False,
            times=[self.t0 + i * self.rec_dt for i in range(self.n_rec + 2)],
            magnitudes=self.f_nodes, label="drive")
        hook = PyRunner(iterPeriod=self.k, iterLast=O.iter, command="step_hook()", label="hook")
        O.engines = O.engines[:3] + [hook, drive] + O.engines[3:]
        self.v_last = 0.0
        self.driving = True

    def grain_state(self):
        q = np.empty((len(self.m["clumps"]), 3))
        v = np.empty_like(q)
        for i, cid in enumerate(self.m["clumps"]):
            st = O.bodies[cid].state
            p, w = st.pos, st.vel
            q[i] = p[0], p[1], self.theta0[i] + clumps.quat_angle_z(st.ori, self.ori0[i])
            v[i] = w[0], w[1], st.angVel[2]
        return q, v

    def row(self, q, first=False):
        t = O.time - self.t0
        d = O.bodies[self.D].state
        xd = d.pos[0]
        # the control volume's right edge keeps its distance from D's face (as incore's)
        cv = dict(self.cv, xmax=self.cv["xmax"] + (xd - self.x0))
        phi = self.poly.area_in(q, cv) / ((cv["xmax"] - cv["xmin"]) * (cv["ymax"] - cv["ymin"]))
        if first:
            fg = ffl = fli = float("nan")
        else:
            # mean f_g over the k steps since the last row, from D's momentum:
            # m (v_j−½ − v_j−k−½) = dt Σ (f_g,n − f_n), f_n the (linear) table of the drive
            i = len(self.rows) - 1
            f1, f2 = self.f_nodes[i], self.f_nodes[i + 1]
            f_mean = f1 + (f2 - f1) * (self.k - 1) / (2.0 * self.k)
            fg = self.run["wall_mass"] * (d.vel[0] - self.v_last) / self.rec_dt + f_mean
            ffl = -O.forces.f(self.floor)[1]     # instantaneous, at t_j
            fli = O.forces.f(self.lid)[1]
        self.v_last = d.vel[0]
        return [t, xd - self.x0, d.vel[0], drive_force(self.run, t), fg, phi,
                self.poly.areas.sum() / (xd * self.lid_y), O.interactions.countReal(), ffl, fli]

    def snapshot(self, q, v):
        mg, wi = self.m["member_grain"], self.m["wall_index"]
        pairs = {}
        for I in O.interactions:
            if not I.isReal:
                continue
            a = wi.get(I.id1, mg.get(I.id1))
            b = wi.get(I.id2, mg.get(I.id2))
            n = np.array([I.geom.normal[0], I.geom.normal[1]])
            F = np.array([I.phys.normalForce[0] + I.phys.shearForce[0],
                          I.phys.normalForce[1] + I.phys.shearForce[1]])   # force on id2
            fn = float(I.phys.normalForce.norm())
            p = np.array([I.geom.contactPoint[0], I.geom.contactPoint[1]])
            fs = float(I.phys.shearForce.norm())
            slide = fs >= (1.0 - 1e-6) * fn * I.phys.tangensOfFrictionAngle
            if (b >= len(q) and a < len(q)) or (a < len(q) and b < len(q) and b < a):
                a, b, n, F = b, a, -n, -F          # a wall is always a; else a < b
            e = pairs.setdefault((a, b), [np.zeros(2), np.zeros(2), np.zeros(2), 0.0, True, 0])
            e[0] += F
            e[1] += fn * n
            e[2] += fn * p
            e[3] += fn
            e[4] = e[4] and slide
            e[5] += 1
        c = {k: [] for k in ("a", "b", "px", "py", "nx", "ny", "fn", "ft", "status")}
        for (a, b), (F, fnn, fp, fsum, slide, cnt) in sorted(pairs.items()):
            nrm = np.linalg.norm(fnn)
            n = fnn / nrm if nrm > 0 else np.array([1.0, 0.0])
            p = fp / fsum if fsum > 0 else np.array([np.nan, np.nan])
            c["a"].append(a), c["b"].append(b), c["px"].append(p[0]), c["py"].append(p[1])
            c["nx"].append(n[0]), c["ny"].append(n[1])
            c["fn"].append(float(F @ n)), c["ft"].append(float(F @ np.array([-n[1], n[0]])))
            c["status"].append(0 if fsum <= 0 else (2 if slide else 1))
        self.snaps.append({"t": O.time - self.t0, "q": q, "v": v,
                           "wall_x": O.bodies[self.D].state.pos[0], "contacts": c})

    def execute(self, progress_every=5000):
        self.newton = next(e for e in O.engines if isinstance(e, NewtonIntegrator))
        self.progress_every = progress_every
        self.progress_rec = max(1, progress_every // self.k)
        self.n_settle = int(round(float(self.opt["settle_time"]) / self.dt))
        t_wall, t_cpu = time.perf_counter(), time.process_time()
        self.settle()
        settle_wall = time.perf_counter() - t_wall
        settle_cpu = time.process_time() - t_cpu
        q, v = self.grain_state()
        self.rows.append(self.row(q, first=True))
        self.snapshot(q, v)
        self.next_snap = self.snap_dt
        t_drive, t_cpu = time.perf_counter(), time.process_time()
        O.run(self.n_steps, True)     # one call: O.run(n, True) polls, so never call it per record
        self.record()                 # the last row, at t = n_steps·dt
        wall = time.perf_counter() - t_drive
        cpu = time.process_time() - t_cpu
        self.write(wall, settle_wall, cpu, settle_cpu)

    def write(self, wall, settle_wall, cpu, settle_cpu):
        def csv(fh):
            fh.write(",".join(COLUMNS) + "\n")
            for r in self.rows:
                fh.write(",".join(str(int(x)) if k == "n_contacts" else repr(float(x))
                                  for x, k in zip(r, COLUMNS)) + "\n")
        atomic_write(os.path.join(self.dir, "timeseries.csv"), csv)

        def npz(fh):
            snaps = self.snaps
            off = np.concatenate([[0], np.cumsum([len(s["contacts"]["a"]) for s in snaps])]).astype(np.int64)
            cat = lambda k, dt: np.concatenate([np.asarray(s["contacts"][k], dt) for s in snaps])
            np.savez(fh, t=np.array([s["t"] for s in snaps]), q=np.array([s["q"] for s in snaps]),
                     v=np.array([s["v"] for s in snaps]), wall_x=np.array([s["wall_x"] for s in snaps]),
                     contact_offset=off, a=cat("a", np.int64), b=cat("b", np.int64),
                     px=cat("px", float), py=cat("py", float), nx=cat("nx", float),
                     ny=cat("ny", float), fn=cat("fn", float), ft=cat("ft", float),
                     status=cat("status", np.int8))
        atomic_write(os.path.join(self.dir, "snapshots.npz"), npz, mode="wb")
        info = {"engine": "yade", "version": self.version, "steps": self.n_steps, "wall_time_s": wall,
                "settle_wall_time_s": settle_wall, "cpu_time_s": cpu, "settle_cpu_time_s": settle_cpu,
                "settle_steps": self.n_settle, "dt": self.dt, "steps_per_record": self.k,
                "kn": self.m["kn"], "ks": self.m["kn"] * float(self.opt["ks_ratio"]), "cn": self.m["cn"],
                "sphere_radius": self.m["r"], "n_spheres": self.m["n_spheres"],
                "mu_contact_gg": self.m["mu_contact_gg"], "unconverged_steps": 0,
                "phi_sample": solid_fraction(self.sample, None),
                "resumed": False, "snapshots": len(self.snaps), "yade": dict(self.opt)}
        write_json(os.path.join(self.dir, "run.json"), info)
        atomic_write(os.path.join(self.dir, "DONE"), lambda fh: fh.write(time.strftime("%Y-%m-%dT%H:%M:%S\n")))


def options(record):
    opt = dict(DEFAULTS)
    extra = record.get("yade") or {}
    unknown = set(extra) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"unknown yade settings: {sorted(unknown)}")
    opt.update(extra)
    return opt


def main(argv):
    if len(argv) != 2:
        print("usage: yade -n -x confined_box.py RUNDIR", file=sys.stderr)
        return 2
    rundir = argv[1]
    try:
        with open(os.path.join(rundir, "params.json")) as fh:
            record = json.load(fh)
        with open(os.path.join(rundir, "sample.json")) as fh:
            sample = json.load(fh)
        opt = options(record)
    except (OSError, ValueError) as e:
        print(f"confined_box: error: {e}", file=sys.stderr)
        return 2
    run = Run(rundir, sample, record, opt)
    global step_hook, settle_progress
    step_hook = run.step_hook
    settle_progress = run.settle_progress
    run.execute()
    return 0


if True:   # run as a script by `yade -x` (its __name__ is not "__main__" there)
    try:
        code = main(sys.argv)
    except Exception as e:   # one line, non-zero exit: the caller reports it
        import traceback
        traceback.print_exc()
        print(f"confined_box: error: {type(e).__name__}: {e}", file=sys.stderr)
        code = 1
    sys.stdout.flush()
    os._exit(code)
