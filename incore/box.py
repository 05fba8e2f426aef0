"""The paper's confined box: preparation of a packing, the driven wall D, and the recorded run.

Box (per metre of thickness): floor y = 0, left wall x = 0, right wall D at x = width, lid C on
top. Friction 0.4 grain–grain and grain–floor/lid, 0 on the vertical walls.

Preparation (Azéma et al.): grains on a square network, compressed at zero gravity by the lid
moving down at `lid_speed` until jammed; then gravity on, the lid raised by `lid_gap` and fixed,
and the packing settled to rest; finally the lid is placed exactly `lid_gap` above the highest
grain (the settling lowers the top slightly).

Jamming stop criterion (sustained, not a single spike): the lid's contact force stays above
`stop_force` for `stop_steps` consecutive steps. Collision spikes of the loose packing reach about
2e4 N for a step or two; a jammed packing pushed at an imposed speed answers with more than 1e5 N
at every step.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field

import numpy as np

from . import __version__
from .geometry import (DEFAULT_DENSITY, PAPER_DIAMETERS, make_grains, mass_properties,
                       polygon_area_centroid, solid_fraction)
from .kernels import contact_key, split_key
from .layout import ST_CONV, ST_ITER, ST_NC, ST_OVERLAP, ST_QDV, ST_QDVR, ST_MDVOR
from .system import (FIXED, FREE, IMPOSED, MAT_GRAIN, MAT_HWALL, MAT_VWALL, Drive, Friction,
                     Grain, Simulation, SolverParams, Wall)

SAMPLE_FORMAT = "vibro-sample-1"
WALL_MATERIALS = {"hwall": MAT_HWALL, "vwall": MAT_VWALL}


class SampleError(ValueError):
    """A sample file that cannot be used (missing, malformed, inconsistent)."""


@dataclass(frozen=True)
class PrepConfig:
    """How a packing is prepared (all SI)."""
    n_grains: int = 95
    width: float = 0.40          # m, inner width of the box (not in the paper; see README)
    pitch: float = 0.05          # m, square network pitch (= d_max, so circles never overlap)
    density: float = DEFAULT_DENSITY   # kg/m³
    lid_speed: float = 0.05      # m/s, zero-g compression by the lid
    stop_force: float = 5.0e4    # N, lid force that counts as jammed ...
    stop_steps: int = 40         # ... when sustained over this many consecutive steps
    max_compress_time: float = 20.0   # s, give up (error) if never jammed
    g: float = 9.81              # m/s², gravity switched on after the compression
    lid_gap: float = 0.01        # m, lid raised by this and finally placed this far above the top
    rest_speed: float = 1.0e-4   # m/s, the packing is at rest when every grain is slower ...
    rest_time: float = 0.05      # s, ... over this long
    min_settle: float = 0.2      # s, settle at least this long under gravity
    max_settle: float = 5.0      # s, and at most this long


@dataclass(frozen=True)
class RunParams:
    """Every parameter of a driven run, SI units; the defaults are the paper's."""
    nu: float = 5.0              # Hz, drive frequency ν
    fmax: float = 2.0e4          # N, largest compressive force on D
    fmin: float = 0.0            # N, smallest compressive force on D
    g: float = 9.81              # m/s²
    duration: float = 1.0        # s
    seed: int = 0                # seed of the prepared packing
    wall_mass: float = 15.0      # kg, wall D (2 cm × 0.28 m × 2700 kg/m³ per metre of depth)
    mu_gg: float = 0.4           # grain–grain friction
    mu_hwall: float = 0.4        # grain–floor and grain–lid friction
    mu_vwall: float = 0.0        # grain–vertical-wall friction
    dt: float = 2.5e-4           # s
    theta: float = 0.5
    tol: float = 1.666e-4
    max_iter: int = 2000
    min_iter: int = 50           # NLGS sweeps before the first convergence check
    margin: float = 1.0e-3       # m
    beta: float = 0.05           # fraction of an overlap removed per step
    slop: float = 5.0e-7         # m, overlaps below this are not corrected
    stride: int = 1              # record every stride-th step
    snapshot_every: float = 0.0  # s between snapshots; 0 means 1/(20 ν)

    def validate(self):
        def pos(name):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be a positive finite number, got {val!r}")
        for name in ("nu", "duration", "wall_mass", "dt", "tol", "margin"):
            pos(name)
        for name in ("fmax", "fmin", "g", "mu_gg", "mu_hwall", "mu_vwall", "snapshot_every",
                     "beta", "slop"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {val!r}")
        if self.duration < self.dt:
            raise ValueError(f"duration ({self.duration} s) is shorter than one time step ({self.dt} s)")
        if self.fmin > self.fmax:
            raise ValueError(f"fmin ({self.fmin}) must not exceed fmax ({self.fmax})")
        for name in ("stride", "max_iter", "min_iter", "seed"):
            val = getattr(self, name)
            if not isinstance(val, int) or isinstance(val, bool) or val < (0 if name == "seed" else 1):
                raise ValueError(f"{name} must be an integer >= {0 if name == 'seed' else 1}, got {val!r}")
        self.solver().validate()
        self.friction().table()
        return self

    def solver(self) -> SolverParams:
        return SolverParams(dt=self.dt, theta=self.theta, tol=self.tol, max_iter=self.max_iter,
                            min_iter=self.min_iter,
                            margin=self.margin, beta=self.beta, slop=self.slop)

    def friction(self) -> Friction:
        return Friction(self.mu_gg, self.mu_hwall, self.mu_vwall)

    @property
    def snapshot_interval(self) -> float:
        return self.snapshot_every if self.snapshot_every > 0 else 1.0 / (20.0 * self.nu)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))


# --------------------------------------------------------------------------- building blocks
def box_walls(width: float, lid_y: float) -> list[Wall]:
    """The four walls, all fixed: floor, left, right (D), lid (C)."""
    return [Wall("floor", (0.0, 0.0), (0.0, 1.0), MAT_HWALL),
            Wall("left", (0.0, 0.0), (1.0, 0.0), MAT_VWALL),
            Wall("right", (width, 0.0), (-1.0, 0.0), MAT_VWALL),
            Wall("lid", (0.0, lid_y), (0.0, -1.0), MAT_HWALL)]


def square_network(cfg: PrepConfig, seed: int) -> tuple[list[Grain], np.ndarray, float]:
    """Grains of the paper's mix on a square network (random order, random orientation, one per
    site, sites filled row by row from the floor with the leftover sites of the top row picked at
    random). Returns (grains, diameters, box height)."""
    rng = np.random.default_rng(seed)
    polys, d, offset = make_grains(cfg.n_grains, rng)
    if d.max() > cfg.pitch * (1 + 1e-12):
        raise ValueError("the network pitch must be at least the largest grain diameter")
    cols = int(math.floor(cfg.width / cfg.pitch + 1e-9))
    if cols < 1:
        raise ValueError("the box is narrower than one network site")
    rows = -(-cfg.n_grains // cols)
    sites = [(i, j) for j in range(rows) for i in range(cols)]
    last = sites[(rows - 1) * cols:]
    keep = sites[: (rows - 1) * cols] + [last[k] for k in
                                         sorted(rng.choice(len(last), cfg.n_grains - (rows - 1) * cols,
                                                           replace=False))]
    x0 = 0.5 * (cfg.width - cols * cfg.pitch)
    grains = []
    for (i, j), verts, off in zip(keep, polys, offset):
        th = rng.uniform(0, 2 * np.pi)
        c, s = math.cos(th), math.sin(th)
        # the circumscribed circle is centred on the site; the centroid is `off` from it
        cx = x0 + (i + 0.5) * cfg.pitch + c * off[0] - s * off[1]
        cy = (j + 0.5) * cfg.pitch + s * off[0] + c * off[1]
        m, inertia = mass_properties(verts, cfg.density)
        grains.append(Grain(verts, cx, cy, th, m, inertia))
    return grains, d, rows * cfg.pitch


def highest_point(sim: Simulation) -> float:
    return max(sim.world_vertices(i)[:, 1].max() for i in range(sim.n_grains))


def control_volume(width: float, top: float, d_max: float = PAPER_DIAMETERS[-1]) -> dict:
    """The control volume of φ at preparation: from the left wall and the floor up to one d_max
    short of wall D and 1.5 d_max below the highest grain (so the top gap and the free surface,
    which sinks as the packing compacts, stay outside). During a run its right edge keeps that
    distance from D's face (see `cv_at`): D moves in by several centimetres in the initial
    contraction, and a fixed edge would then count the space behind the wall as void."""
    return {"xmin": 0.0, "xmax": width - d_max, "ymin": 0.0, "ymax": top - 1.5 * d_max}


def cv_at(cv: dict, wall_x0: float, wall_x: float) -> dict:
    """The control volume when D's face is at wall_x (it was at wall_x0 when cv was set)."""
    return dict(cv, xmax=cv["xmax"] + (wall_x - wall_x0))


def cv_fraction(sim: Simulation, cv: dict) -> float:
    return float(solid_fraction(sim.q, sim.voff, sim.vbody, sim.n_grains,
                                cv["xmin"], cv["xmax"], cv["ymin"], cv["ymax"]))


# --------------------------------------------------------------------------- preparation
def prepare(seed: int = 0, cfg: PrepConfig = PrepConfig(), solver: SolverParams = SolverParams(),
            friction: Friction = Friction(), progress=None) -> dict:
    """Prepare one packing and return its sample dictionary (the content of sample.json).

    progress: optional callable(phase: str, t: float, info: dict) called every 200 steps."""
    grains, d, height = square_network(cfg, seed)
    lid_y0 = height
    sim = Simulation(grains, box_walls(cfg.width, lid_y0), gravity=(0.0, 0.0),
                     friction=friction, params=solver)
    report = progress or (lambda *a: None)
    log = {}
    # 1. zero-g compression by the lid at constant speed, until the lid force is sustained
    sim.set_wall_control("lid", 1, IMPOSED, velocity=-cfg.lid_speed)
    above = 0
    while above < cfg.stop_steps:
        sim.step()
        f_lid = sim.wall_force("lid")[1]         # compressive: the grains push the lid up
        above = above + 1 if f_lid > cfg.stop_force else 0
        if sim.steps % 200 == 0:
            report("compress", sim.t, {"lid_y": sim.q[sim.wall_index["lid"], 1], "f_lid": f_lid})
        if sim.t > cfg.max_compress_time:
            raise RuntimeError(f"the packing did not jam within {cfg.max_compress_time} s of compression")
    lid = sim.wall_index["lid"]
    log["compress_time"] = sim.t
    log["lid_y_jammed"] = float(sim.q[lid, 1])
    log["compress_unconverged_steps"] = sim.unconverged_steps
    # 2. lid stopped, gravity on, lid raised by lid_gap and fixed
    sim.set_wall_control("lid", 1, FIXED)
    sim.q[lid, 1] += cfg.lid_gap
    sim.v[:] = 0.0
    sim.set_gravity((0.0, -cfg.g))
    # 3. settle to rest
    t0 = sim.t
    rest = 0.0
    while True:
        sim.step()
        rest = rest + sim.dt if sim.grain_speed().max() < cfg.rest_speed else 0.0
        if sim.steps % 200 == 0:
            report("settle", sim.t - t0, {"max_speed": float(sim.grain_speed().max())})
        if sim.t - t0 >= cfg.min_settle and rest >= cfg.rest_time:
            break
        if sim.t - t0 > cfg.max_settle:
            raise RuntimeError(f"the packing did not come to rest within {cfg.max_settle} s")
    log["settle_time"] = sim.t - t0
    # 4. the lid exactly lid_gap above the highest grain
    top = highest_point(sim)
    sim.q[lid, 1] = top + cfg.lid_gap
    sim.v[:] = 0.0
    cv = control_volume(cfg.width, top)
    grain_area = sum(mass_properties(g.verts, 1.0)[0] for g in grains)
    sample = {
        "format": SAMPLE_FORMAT,
        "version": __version__,
        "seed": int(seed),
        "prep": dataclasses.asdict(cfg),
        "solver": dataclasses.asdict(solver),
        "grains": [{"vertices": sim.vbody[sim.voff[i]: sim.voff[i + 1]].tolist(),
                    "x": float(sim.q[i, 0]), "y": float(sim.q[i, 1]),
                    "theta": float(sim.q[i, 2]), "mass": float(sim.mass[i]),
                    "inertia": float(sim.inertia[i]), "d": float(d[i])}
                   for i in range(sim.n_grains)],
        "walls": [{"name": w.name, "point": [float(sim.q[sim.wall_index[w.name], 0]),
                                             float(sim.q[sim.wall_index[w.name], 1])],
                   "normal": list(map(float, w.normal)),
                   "material": "hwall" if w.material == MAT_HWALL else "vwall"}
                  for w in sim.walls],
        "box": {"width": cfg.width, "height": float(sim.q[lid, 1])},
        "control_volume": cv,
        "top": float(top),
        "phi_cv": cv_fraction(sim, cv),
        "phi_top": grain_area / (cfg.width * top),
        "phi_box": grain_area / (cfg.width * float(sim.q[lid, 1])),
        "total_mass": float(sim.mass[: sim.n_grains].sum()),
        "impulses": impulses_record(sim),
        "log": log,
    }
    return sample


def impulses_record(sim: Simulation) -> dict:
    """The packing's force network at the end of preparation: contact impulses (N·s over one
    step) by body pair and feature id, so that a run starts warm from the settled state."""
    keys, r = sim.impulse_memory()
    a, b, fid = split_key(keys, sim.q.shape[0])
    return {"a": a.tolist(), "b": b.tolist(), "fid": fid.tolist(),
            "rn": r[:, 0].tolist(), "rt": r[:, 1].tolist(), "dt": sim.dt}


def load_impulses(sim: Simulation, rec: dict):
    """Warm-start memory from impulses_record (rescaled to this time step)."""
    keys = contact_key(np.asarray(rec["a"], np.int64), np.asarray(rec["b"], np.int64),
                       np.asarray(rec["fid"], np.int64), sim.q.shape[0])
    scale = sim.dt / float(rec.get("dt", sim.dt))
    sim.set_impulse_memory(keys, np.column_stack([rec["rn"], rec["rt"]]) * scale)


# --------------------------------------------------------------------------- samples
def _need(cond, msg):
    if not cond:
        raise SampleError(msg)


def validate_sample(s) -> dict:
    """Check a sample dictionary's structure and values; returns it or raises SampleError."""
    _need(isinstance(s, dict), "sample: the top level must be a JSON object")
    _need(s.get("format") == SAMPLE_FORMAT, f"sample: format must be {SAMPLE_FORMAT!r}")
    for key in ("grains", "walls", "box", "control_volume"):
        _need(key in s, f"sample: missing {key!r}")
    _need(isinstance(s["grains"], list) and len(s["grains"]) > 0, "sample: 'grains' must be a non-empty list")
    for i, g in enumerate(s["grains"]):
        _need(isinstance(g, dict), f"sample: grain {i} must be an object")
        for k in ("vertices", "x", "y", "theta", "mass", "inertia"):
            _need(k in g, f"sample: grain {i} lacks {k!r}")
        try:
            v = np.asarray(g["vertices"], dtype=float)
            vals = [float(g[k]) for k in ("x", "y", "theta", "mass", "inertia")]
        except (TypeError, ValueError):
            raise SampleError(f"sample: grain {i} has non-numeric values") from None
        _need(v.ndim == 2 and v.shape[1] == 2 and 3 <= v.shape[0] <= 8,
              f"sample: grain {i} vertices must be a list of 3 to 8 [x, y]")
        _need(np.isfinite(v).all() and all(math.isfinite(x) for x in vals), f"sample: grain {i} has non-finite values")
        _need(vals[3] > 0 and vals[4] > 0, f"sample: grain {i} mass and inertia must be positive")
        x, y = v[:, 0], v[:, 1]
        _need(0.5 * (x * np.roll(y, -1) - np.roll(x, -1) * y).sum() > 0, f"sample: grain {i} vertices must be counter-clockwise")
    names = [w.get("name") for w in s["walls"] if isinstance(w, dict)]
    _need(sorted(names) == ["floor", "left", "lid", "right"], "sample: walls must be floor, left, right, lid")
    for w in s["walls"]:
        _need(w.get("material") in WALL_MATERIALS, f"sample: wall {w['name']} has an unknown material")
        try:
            p = np.asarray(w["point"], float)
            n = np.asarray(w["normal"], float)
        except (KeyError, TypeError, ValueError):
            raise SampleError(f"sample: wall {w['name']} needs numeric point and normal") from None
        _need(p.shape == (2,) and n.shape == (2,) and np.isfinite(p).all() and np.linalg.norm(n) > 0,
              f"sample: wall {w['name']} needs numeric point and normal")
    try:
        cv = {k: float(s["control_volume"][k]) for k in ("xmin", "xmax", "ymin", "ymax")}
        float(s["box"]["width"])
    except (KeyError, TypeError, ValueError):
        raise SampleError("sample: control_volume needs xmin, xmax, ymin, ymax and box a width") from None
    _need(cv["xmin"] < cv["xmax"] and cv["ymin"] < cv["ymax"], "sample: the control volume is empty")
    return s


def load_sample(path) -> dict:
    try:
        with open(path) as fh:
            s = json.load(fh)
    except FileNotFoundError:
        raise SampleError(f"sample file not found: {path}") from None
    except IsADirectoryError:
        raise SampleError(f"sample path is a directory: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SampleError(f"sample file {path} is not valid JSON ({e})") from None
    return validate_sample(s)


# --------------------------------------------------------------------------- the driven run
COLUMNS = ["t", "x", "v", "f", "f_g", "phi", "phi_box", "p", "n_contacts", "n_active",
           "iterations", "residual", "converged", "max_overlap", "f_floor", "f_lid"]
COLUMN_DOC = {
    "t": "s, time since the drive started",
    "x": "m, displacement of wall D's inner face since t = 0, positive outward (extension)",
    "v": "m/s, velocity of wall D, positive outward",
    "f": "N, applied force on D, positive inward (compressive): f(t) of the drive",
    "f_g": "N, force of the grains on D over the step, positive outward",
    "phi": "solid fraction in the control volume, whose right edge keeps its distance from D (exact clipping)",
    "phi_box": "solid fraction of the whole box (grain area / current inner area)",
    "p": "Pa, mean pressure of the packing, tr(σ)/2 with σ = −(1/A) Σ f ⊗ ℓ (compression > 0)",
    "n_contacts": "contact points detected", "n_active": "contacts with r_n > 0",
    "iterations": "NLGS sweeps of the step", "converged": "1 if NLGS reached 'Quad' tol",
    "residual": "max(QuadDV, QuadDVR, MeanDVoR) at the last sweep (< 1 is converged)",
    "max_overlap": "m, largest overlap at the step's predicted configuration",
    "f_floor": "N, vertical force of the grains on the floor", "f_lid": "N, upward force on the lid",
}


def build_run(sample: dict, run: RunParams, backend: str = "numba") -> Simulation:
    """A Simulation of the sample with wall D free in x (mass run.wall_mass) under the drive."""
    grains = [Grain(np.asarray(g["vertices"], float), g["x"], g["y"], g["theta"], g["mass"],
                    g["inertia"]) for g in sample["grains"]]
    walls = []
    for w in sample["walls"]:
        control = (FREE, FIXED, FIXED) if w["name"] == "right" else (FIXED, FIXED, FIXED)
        walls.append(Wall(w["name"], tuple(w["point"]), tuple(w["normal"]),
                          WALL_MATERIALS[w["material"]], control=control, mass=run.wall_mass))
    sim = Simulation(grains, walls, gravity=(0.0, -run.g), friction=run.friction(),
                     params=run.solver(), backend=backend)
    sim.set_drive(Drive(body=sim.wall_index["right"], fmax=run.fmax, fmin=run.fmin, nu=run.nu))
    if "impulses" in sample:
        load_impulses(sim, sample["impulses"])
    return sim


def mean_pressure(sim: Simulation, area: float) -> float:
    """p = tr(σ)/2, σ = −(1/A) Σ_grains Σ_contacts f ⊗ (x_c − x_grain), over the last step."""
    n = sim.nc
    ci, cf = sim.cint[:n], sim.cflt[:n]
    from .layout import A, B, NX, NY, PX, PY, RN, RT
    fx = (cf[:, NX] * cf[:, RN] - cf[:, NY] * cf[:, RT]) / sim.dt
    fy = (cf[:, NY] * cf[:, RN] + cf[:, NX] * cf[:, RT]) / sim.dt
    tr = 0.0
    for col, sign in ((B, 1.0), (A, -1.0)):
        body = ci[:, col]
        grain = body < sim.n_grains
        lx = cf[grain, PX] - sim.q[body[grain], 0]
        ly = cf[grain, PY] - sim.q[body[grain], 1]
        tr += sign * (fx[grain] * lx + fy[grain] * ly).sum()
    return float(-tr / (2.0 * area))


class Recorder:
    """Turns the simulation state after a step into one row of timeseries.csv."""

    def __init__(self, sim: Simulation, sample: dict, run: RunParams):
        self.sim = sim
        self.run = run
        self.cv = {k: float(v) for k, v in sample["control_volume"].items()}
        self.d = sim.wall_index["right"]
        self.x0 = float(sample["box"]["width"])
        for w in sample["walls"]:
            if w["name"] == "right":
                self.x0 = float(w["point"][0])
            if w["name"] == "lid":
                self.lid_y = float(w["point"][1])
        self.grain_area = float(sum(polygon_area_centroid(np.asarray(g["vertices"], float))[0]
                                    for g in sample["grains"]))
        self.drive = Drive(fmax=run.fmax, fmin=run.fmin, nu=run.nu)

    def row(self) -> list:
        sim, st = self.sim, self.sim.stats
        xd = float(sim.q[self.d, 0])
        area = xd * self.lid_y
        return [sim.t, xd - self.x0, float(sim.v[self.d, 0]), float(self.drive.force(sim.t)),
                float(sim.wall_force("right")[0]), cv_fraction(sim, cv_at(self.cv, self.x0, xd)),
                self.grain_area / area, mean_pressure(sim, area), int(st[ST_NC]),
                int(st[1]), int(st[ST_ITER]), float(max(st[ST_QDV], st[ST_QDVR], st[ST_MDVOR])),
                int(st[ST_CONV]), float(st[ST_OVERLAP]), float(-sim.wall_force("floor")[1]),
                float(sim.wall_force("lid")[1])]

    def snapshot(self) -> dict:
        sim = self.sim
        c = sim.contacts()
        return {"t": sim.t, "q": sim.q[: sim.n_grains].copy(), "v": sim.v[: sim.n_grains].copy(),
                "wall_x": float(sim.q[self.d, 0]), "contacts": c}
