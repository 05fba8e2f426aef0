"""Preparation of a packing (Azéma et al.), written as the content of sample.json.

Grains on a square network, compressed at zero gravity by the lid moving down at `lid_speed`
until jammed; then gravity on, the lid raised by `lid_gap` and fixed, and the packing settled to
rest; finally the lid is placed exactly `lid_gap` above the highest grain (the settling lowers
the top slightly).

Jamming stop criterion (sustained, not a single spike): the lid's contact force stays above
the stop force for `stop_steps` consecutive steps. An overlap of more than MAX_OVERLAP_PITCH of
the pitch while compressing means the lid went past the jam: PrepError.

The protocol scales with the box (`scaled`, the default): `lid_speed`, `stop_force` and
`max_compress_time` are the paper box's values (95 grains, 8 × 12 network sites, lid from 0.60 m
at 0.05 m/s) and are resolved for a box of n grains whose network is H high (s = H / H_paper,
H_paper = 12 sites):

    lid speed       v = lid_speed · s                 (same strain rate, same compression time)
    stop force      F = stop_force · (n / 95) · s     (∝ M v / dt, M ∝ n the packing's mass)
    time limit      T = max_compress_time             (v ∝ H: the lid may travel the same share of H)

For the paper's box s = 1 and n / 95 = 1 exactly, so its packings are those of the fixed
protocol. Why M v / dt: at zero gravity the loose packing's lid force comes from collisions, and
the most one step can take is setting the whole packing (mass M) in motion at the lid speed, M
v / dt (measured on the 95-, 300- and 950-grain boxes: loose spikes stay below about 1.05 M v / dt
and never exceed 0.5 M v / dt for 40 steps). A jammed packing pushed at the imposed speed
answers with a force that grows every step, to 100 M v / dt within 0.1 s. The paper's 5e4 N is
1.4 M v / dt for its 176 kg at 0.05 m/s; 40 steps of it carry 57 times the momentum M v, which a
loose packing cannot absorb. `sample.json` records the resolved values in `prep.resolved`.

Boxes with more grains than the paper's compress the loose packing with a cheaper solver
(`FAST_COMPRESS`: twice the step, at most 10 sweeps) until it starts to resist, then jam and
settle with `PREP_SOLVER`; `prep.resolved` holds the fast compression's settings and `log` the
time of the switch (`compress_precise_from`). The paper's box keeps `PREP_SOLVER` throughout.
Their settle sweeps at least SETTLE_SWEEPS_PER_ROW times per network row (`settle_min_iter`), with
the Chebyshev semi-iteration (`settle_chebyshev`).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .. import __version__
from ..mechanics.geometry import DEFAULT_DENSITY, make_grains, mass_properties
from ..mechanics.system import (FIXED, IMPOSED, MAT_HWALL, Friction, Grain, Simulation,
                                SolverParams, nlgs_order_for)
from .params import without_later_defaults
from .box import box_walls, control_volume, cv_fraction, highest_point
from .sample import SAMPLE_FORMAT, impulses_record
from ..mechanics.layout import (NLGS_ORDERS, P_CHEB, P_H, P_MAXIT, P_MINIT, P_ORDER, P_STRIPS,
                                ST_ITER, ST_OVERLAP)

PAPER_N_GRAINS = 95        # the paper's box: 95 grains on 8 columns × 12 rows of network sites
PAPER_COLUMNS = 8
PAPER_ROWS = 12
# The fewest network columns and rows a box can be prepared with: φ's control volume stops one
# d_max short of D and 1.5 d_max below the top, so one column or a pile of one or two rows
# leaves it empty (`vibro prepare --n-grains 3` ended in a ZeroDivisionError after 40 s). Three
# rows may still settle below the 1.5 d_max = 0.075 m it needs (12 grains in 4 × 3 sites: 0.064
# m); the library prepares such a pile (a cheap packing for tests) and `vibro prepare` refuses
# to write it (validate_sample).
MIN_COLUMNS, MIN_ROWS = 2, 3


class PrepError(RuntimeError):
    """The preparation failed: the packing did not jam, or did not come to rest, in time."""


@dataclass(frozen=True)
class PrepConfig:
    """How a packing is prepared (all SI)."""
    n_grains: int = 95
    width: float = 0.40          # m, inner width of the box (not in the paper; see README)
    pitch: float = 0.05          # m, square network pitch (= d_max, so circles never overlap)
    density: float = DEFAULT_DENSITY   # kg/m³
    lid_speed: float = 0.05      # m/s, zero-g compression by the lid (paper box; see `scaled`)
    stop_force: float = 5.0e4    # N, lid force that counts as jammed (paper box) ...
    stop_steps: int = 40         # ... when sustained over this many consecutive steps
    max_compress_time: float = 20.0   # s, give up (PrepError) if never jammed (paper box)
    g: float = 9.81              # m/s², gravity switched on after the compression
    lid_gap: float = 0.01        # m, lid raised by this and finally placed this far above the top
    rest_speed: float = 1.0e-4   # m/s, the packing is at rest when every grain is slower ...
    rest_time: float = 0.05      # s, ... over this long
    min_settle: float = 0.2      # s, settle at least this long under gravity
    max_settle: float = 5.0      # s, and at most this long
    scaled: bool = True          # lid speed, stop force, time limit scaled with the box (above)


def paper_aspect_width(n_grains: int, pitch: float = 0.05) -> float:
    """The width that keeps the paper's box aspect: 8 network columns for 95 grains, growing as
    √n, rounded to whole sites (0.40 m for 95 grains, 0.70 m for 300, 1.25 m for 950, 4.0 m
    for 9,500)."""
    cols = max(1, int(round(PAPER_COLUMNS * math.sqrt(n_grains / PAPER_N_GRAINS))))
    return cols * pitch


# The preparation's own solver settings: it needs a jammed packing brought to rest, not the
# converged wall velocity of a driven run, so it keeps the settings it was made with before the
# run defaults changed (issue 11: min_iter 200 and error_tol 1e-4 cost it 4x the sweeps; with
# slop 0 a 300-grain pile kept jittering at 0.11 mm/s, above the rest criterion, for 5 s). A
# run (slop 0) removes the sub-µm overlaps left below this slop in its first steps, inside the
# initial contraction. sample.json records the settings under "solver". Plain sweeps (chebyshev
# 0): the packings stay the ones prepared before the runs' NLGS took the Chebyshev semi-iteration.
PREP_SOLVER = SolverParams(min_iter=50, error_tol=0.0, slop=5.0e-7, chebyshev=0.0)

# Boxes with more grains than the paper's compress with a cheaper solver while the packing is
# loose (README, "Bigger boxes"): a zero-g packing hit by the lid is a gas of collisions, which no
# step needs resolved to 50+ sweeps. Twice the step, and at most 10 sweeps (no minimum), until
# the packing starts to resist: the lid force passes `switch_force` of the stop force, or a step
# leaves an overlap above `switch_overlap` times the lid's travel in a step (a loose packing's
# collisions leave at most about 1.3 times it; measured on 950 grains). From then on, through
# the jamming and the settle, PREP_SOLVER. The paper's box (and smaller) keeps PREP_SOLVER
# throughout, so its packings do not change.
FAST_COMPRESS = {"dt_factor": 2, "min_iter": 1, "max_iter": 10, "switch_force": 0.05,
                 "switch_overlap": 4.0}

# The settle's sweeps follow the pile's depth. Gauss–Seidel carries the weight of the rows above
# a contact down by about one contact per sweep, so a step of a tall pile swept too few times
# leaves its lower contacts short of impulse and the pile keeps sagging: a narrow box 119 rows
# deep (952 grains) was still moving at 0.02–0.1 m/s after 1.9 s with 50 plain sweeps, and came
# to rest after 1.13 s with 200 (README, "Bigger boxes"). Boxes bigger than the paper's settle
# with the Chebyshev semi-iteration over the sweeps (ρ SETTLE_CHEBYSHEV, chebyshev.py), which
# carries the weight down faster, and at least SETTLE_SWEEPS_PER_ROW sweeps per row of the
# network: 50 (PREP_SOLVER's) up to 50 rows, 119 for 9,500 grains. Measured on 9,500 grains,
# seed 0 (docs/performance/preparation.md): plain sweeps at 2 per row (238) came to rest after
# 0.96 s of settling, the semi-iteration at 1 per row (119) after 0.98 s and, under the local
# solve's later last bits, 1.45 s, at half a row (60) after 2.04 s; on 950 grains (38 rows) 0.82 s
# plain at 76 sweeps, 0.70 s with the semi-iteration at 50.
SETTLE_SWEEPS_PER_ROW = 1
SETTLE_CHEBYSHEV = 0.95
# And in the order a run of the box would take (system.nlgs_order_for: the coloured one from
# COLOURED_MIN_GRAINS grains), its sweeps then on both cores; the compression keeps the solver's
# order, since its stop at the jam is fragile to any change of the last bits (below).

# The compression stops on the lid force, and past the jam that force measures the sweeps as
# much as the packing: jammed rigid grains under a lid of imposed speed have no solution, so
# the impulses grow with the sweeps, and a 9,500-grain compression whose force happened to dip
# below the stop force now and then went 20 cm past the jam, with overlaps of 9 mm and grains
# flung at 34 m/s in the settle (docs/performance/preparation.md). The preparations measured
# overlap at most 0.19 mm (95 grains, seeds 0–6), 0.22 (380, 0–2), 0.51 (950, 0–2) and 1.2
# (9,500, 0) while compressing: an overlap of a tenth of the pitch means the lid is past the
# jam, and the preparation stops there (PrepError) instead of settling a crushed packing.
MAX_OVERLAP_PITCH = 0.1


def resolve_protocol(cfg: PrepConfig, height: float, solver: SolverParams = PREP_SOLVER) -> dict:
    """The compression's lid speed, stop force, sustain, time limit and solver for a network
    `height` high (see the module's doc); the fixed protocol when cfg.scaled is False."""
    if not cfg.scaled:
        res = {"height_scale": 1.0, "lid_speed": cfg.lid_speed, "stop_force": cfg.stop_force,
               "max_compress_time": cfg.max_compress_time}
    else:
        s = height / (PAPER_ROWS * cfg.pitch)      # the same product as square_network's height
        res = {"height_scale": s, "lid_speed": cfg.lid_speed * s,
               "stop_force": cfg.stop_force * (cfg.n_grains / PAPER_N_GRAINS) * s,
               "max_compress_time": cfg.max_compress_time}   # v ∝ H: the same share of H
    res["stop_steps"] = cfg.stop_steps        # steps of solver.dt (a fast step counts as 2)
    if cfg.scaled and cfg.n_grains > PAPER_N_GRAINS:
        # (absent: the whole compression and the settle ran with `solver`, as in the paper's box)
        rows = int(round(height / cfg.pitch))
        res["settle_min_iter"] = max(int(solver.min_iter), SETTLE_SWEEPS_PER_ROW * rows)
        res["settle_max_iter"] = max(int(solver.max_iter), res["settle_min_iter"])
        res["settle_chebyshev"] = SETTLE_CHEBYSHEV
        res.update(settle_order(cfg.n_grains, solver))
        dt = FAST_COMPRESS["dt_factor"] * solver.dt
        res.update(compress_solver="fast", compress_dt=dt,
                   compress_min_iter=FAST_COMPRESS["min_iter"],
                   compress_max_iter=FAST_COMPRESS["max_iter"],
                   switch_force=FAST_COMPRESS["switch_force"] * res["stop_force"],
                   switch_overlap=FAST_COMPRESS["switch_overlap"] * res["lid_speed"] * dt)
    return res


def settle_order(n_grains: int, solver: SolverParams = PREP_SOLVER) -> dict:
    """prep.resolved's keys for the settle's NLGS order where it is not the solver's own: the
    coloured order (and its strips, on which its bits depend) from COLOURED_MIN_GRAINS grains
    (system.nlgs_order_for); {} below, and with Anderson, which runs in the sequential order
    alone."""
    order = nlgs_order_for(n_grains)
    if order == solver.nlgs_order or solver.anderson > 0:
        return {}
    return {"settle_nlgs_order": order, "settle_nlgs_strips": int(solver.nlgs_strips)}


def solver_record(solver: SolverParams) -> dict:
    """The solver settings as sample.json records them: the fields added after packings were
    made (params.LATER_FIELDS) only when changed, so a packing prepared as before has the same
    bytes as before."""
    return without_later_defaults(dataclasses.asdict(solver))


def _use_solver(sim: Simulation, dt: float, min_iter: int, max_iter: int,
                chebyshev: float | None = None, order: str | None = None):
    """Change the step and the sweeps (and ρ of the Chebyshev semi-iteration and the NLGS
    order, when given) of a running simulation; the warm-start impulses (N·s over one step) are
    rescaled to the new step."""
    n = int(sim.wcount[0])
    sim.wr[:n] *= dt / sim.dt
    sim.par[P_H] = dt
    sim.par[P_MINIT] = min_iter
    sim.par[P_MAXIT] = max_iter
    if chebyshev is not None:
        sim.par[P_CHEB] = chebyshev
    if order is not None:
        sim.params = dataclasses.replace(sim.params, nlgs_order=order)
        sim.par[P_ORDER] = NLGS_ORDERS.index(order)
        sim.par[P_STRIPS] = sim.params.nlgs_strips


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
    if cols < MIN_COLUMNS or rows < MIN_ROWS:
        raise ValueError(f"too few grains for the box: {cfg.n_grains} grains in {cfg.width:g} m "
                         f"fill {cols} column(s) × {rows} row(s) of network sites, and phi's "
                         f"control volume needs at least {MIN_COLUMNS} × {MIN_ROWS} "
                         f"(at least {MIN_COLUMNS * MIN_ROWS} grains in a box of "
                         f"{MIN_COLUMNS * cfg.pitch:g} m or wider)")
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


def prepare(seed: int = 0, cfg: PrepConfig = PrepConfig(), solver: SolverParams = PREP_SOLVER,
            friction: Friction = Friction(), progress=None) -> dict:
    """Prepare one packing and return its sample dictionary (the content of sample.json).

    progress: optional callable(phase: str, t: float, info: dict) called every 200 steps."""
    grains, d, height = square_network(cfg, seed)
    lid_y0 = height
    sim = Simulation(grains, box_walls(cfg.width, lid_y0), gravity=(0.0, 0.0),
                     friction=friction, params=solver)
    res = resolve_protocol(cfg, height, solver)
    fast = res.get("compress_solver") == "fast"
    if fast:
        _use_solver(sim, res["compress_dt"], res["compress_min_iter"], res["compress_max_iter"])
    report = progress or (lambda *a: None)
    log = {}
    mass = float(sim.mass[: sim.n_grains].sum())
    res["stop_force_over_Mv_dt"] = res["stop_force"] / (mass * res["lid_speed"] / solver.dt)
    # 1. zero-g compression by the lid at constant speed, until the lid force is sustained
    sim.set_wall_control("lid", 1, IMPOSED, velocity=-res["lid_speed"])
    above = 0        # steps of solver.dt with the lid force above the stop force
    units = FAST_COMPRESS["dt_factor"] if fast else 1
    while above < res["stop_steps"]:
        sim.step()
        f_lid = sim.wall_force("lid")[1]         # compressive: the grains push the lid up
        above = above + units if f_lid > res["stop_force"] else 0
        if units > 1 and (f_lid > res["switch_force"]
                          or sim.stats[ST_OVERLAP] > res["switch_overlap"]):
            _use_solver(sim, solver.dt, solver.min_iter, solver.max_iter)   # jamming: precise
            units = 1
            log["compress_precise_from"] = sim.t
            log["compress_fast_steps"] = sim.steps
        if sim.stats[ST_OVERLAP] > MAX_OVERLAP_PITCH * cfg.pitch:
            raise PrepError(f"the compression went past the jam: an overlap of "
                            f"{1e3 * sim.stats[ST_OVERLAP]:.3g} mm (over {MAX_OVERLAP_PITCH:g} "
                            f"of the {cfg.pitch:g}-m pitch) at t = {sim.t:.3f} s, lid at "
                            f"{sim.q[sim.wall_index['lid'], 1]:.3f} m, the lid force not above "
                            f"{res['stop_force']:.3g} N for {res['stop_steps']} steps in a row")
        if sim.steps % 200 == 0:
            report("compress", sim.t, {"lid_y": sim.q[sim.wall_index["lid"], 1], "f_lid": f_lid,
                                       "contacts": sim.nc, "sweeps": sim.stats[ST_ITER]})
        if sim.t > res["max_compress_time"]:
            raise PrepError(f"the packing did not jam within {res['max_compress_time']:g} s of "
                            f"compression (lid at {sim.q[sim.wall_index['lid'], 1]:.3f} m, "
                            f"{res['lid_speed']:.3g} m/s, stop force {res['stop_force']:.3g} N "
                            f"over {res['stop_steps']} steps)")
    lid = sim.wall_index["lid"]
    log["compress_time"] = sim.t
    log["lid_y_jammed"] = float(sim.q[lid, 1])
    log["compress_unconverged_steps"] = sim.unconverged_steps
    # 2. lid stopped, gravity on, lid raised by lid_gap and fixed
    sim.set_wall_control("lid", 1, FIXED)
    sim.q[lid, 1] += cfg.lid_gap
    sim.v[:] = 0.0
    sim.set_gravity((0.0, -cfg.g))
    # 3. settle to rest at the solver's step (also after a jam within the fast compression);
    #    a bigger box with sweeps that follow the depth (SETTLE_SWEEPS_PER_ROW), accelerated
    _use_solver(sim, solver.dt, res.get("settle_min_iter", solver.min_iter),
                res.get("settle_max_iter", solver.max_iter),
                res.get("settle_chebyshev", solver.chebyshev), res.get("settle_nlgs_order"))
    t0 = sim.t
    rest = 0.0
    while True:
        sim.step()
        rest = rest + sim.dt if sim.grain_speed().max() < cfg.rest_speed else 0.0
        if sim.steps % 200 == 0:
            report("settle", sim.t - t0, {"max_speed": float(sim.grain_speed().max()),
                                          "contacts": sim.nc, "sweeps": sim.stats[ST_ITER]})
        if sim.t - t0 >= cfg.min_settle and rest >= cfg.rest_time:
            break
        if sim.t - t0 > cfg.max_settle:
            raise PrepError(f"the packing did not come to rest within {cfg.max_settle:g} s of "
                            f"settling (fastest grain {sim.grain_speed().max():.3g} m/s, rest "
                            f"below {cfg.rest_speed:g} m/s)")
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
        "prep": dict(dataclasses.asdict(cfg), resolved=res),
        "solver": solver_record(solver),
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
