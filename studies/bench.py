"""`vibro bench`: the solver's speed on a prepared packing (default the packaged paper box;
ν = 5 Hz, fmax = 2e4 N as a force whatever the box), as figures.

One size, NLGS order and thread count per call: a row of the README's scale table. A packing
bigger than any prepared one is made by tiling a sample (`tile`, incore/experiment/tile.py: the
packaged box tiled 10 × 10 is 9,500 grains). `threads` is numba's thread count for the run (a
runtime setting: the same bits with any value; only the coloured order uses more than one).

Times are wall-clock per step (perf_counter_ns around each step; medians, since a shared
machine is noisy). `ns_per_contact_sweep` divides the whole step time by the contact updates
(contacts × sweeps) of the step, so it also carries detection and bookkeeping: an upper bound
of the cost of one local solve.

`stages` splits the step: the run goes on for `stage_steps` more steps taken stage by stage
(`staged_step`: the kernels the step calls, called one by one from Python, so the same bits as
`Simulation.step`), each stage timed in process CPU time and wall time: STAGES below.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from importlib import resources

import numba
import numpy as np

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.experiment.sample import validate_sample
from incore.experiment.tile import tile_sample
from incore.mechanics.layout import (ST_CONV, ST_COULOMB, ST_ERROR, ST_ITER, ST_NACT, ST_NC, ST_RES,
                                     ST_RES_MAX, ST_THREADED)

# The step's stages as `stages` reports them: detection (prediction, world vertices, broad and
# narrow phase), the local problem (lever arms, W blocks, v_free, q), the warm start, NLGS, the
# impulse memory (store_impulses), and the rest of the step's end (natural-map error, q⁺,
# reactions, statistics)
STAGES = ("detection", "local_problem", "warm_start", "nlgs", "memory", "rest")

# Solver settings `vibro bench` takes (the flags of `vibro run`)
SOLVER_FIELDS = ("tol", "min_iter", "max_iter", "error_tol", "res_tol", "relax", "anderson",
                 "chebyshev", "nlgs_order", "nlgs_strips")


def solver_overrides(options: dict) -> dict:
    """The SOLVER_FIELDS given (not None) in options, validated as RunParams (ValueError)."""
    given = {f: options[f] for f in SOLVER_FIELDS if options.get(f) is not None}
    RunParams(**given).validate()
    return given


FIRST_STEP = """
import json, sys, time
t0 = time.perf_counter()
from importlib import resources
from incore.experiment.box import build_run
from incore.experiment.params import RunParams
sample = json.loads(resources.files("incore").joinpath("data/paper_box_seed0.json").read_text())
sim = build_run(sample, RunParams())
sim.step()
print(time.perf_counter() - t0)
"""


def packaged_sample() -> dict:
    text = resources.files("incore").joinpath("data/paper_box_seed0.json").read_text()
    return validate_sample(json.loads(text))


def first_step_seconds() -> float:
    """Wall time of a fresh process from start of import to the end of its first step."""
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", FIRST_STEP], capture_output=True, text=True,
                         check=True)
    inner = float(out.stdout.strip().splitlines()[-1])
    return inner, time.perf_counter() - t0


def _timed(stage, kernel, *args):
    """kernel(*args) and its (process CPU, wall) time in ns."""
    c0, w0 = time.process_time_ns(), time.perf_counter_ns()
    out = kernel(*args)
    return out, (time.process_time_ns() - c0, time.perf_counter_ns() - w0)


def staged_step(sim, call=_timed) -> dict:
    """One step of sim taken stage by stage: the kernels `kernels.step` (or `step_threaded`, as
    `Simulation.step` chooses) calls, in its order, each through call(stage, kernel, *args) →
    (result, cost tuple); returns {stage: summed cost} (STAGES) and leaves sim as `sim.step()`
    would."""
    from incore.mechanics import coloured, detect, kernels, layout as L, rows, solve
    p = sim.par
    threaded = sim.n_grains >= detect.DETECT_PAR_MIN or sim.params.nlgs_order != "sequential"
    if threaded:
        p[L.P_THREADS] = numba.get_num_threads()
    nthreads = int(p[L.P_THREADS])
    cost = {"memory": (0, 0)}

    def run(stage, kernel, *args):
        out, c = call(stage, kernel, *args)
        cost[stage] = c if stage not in cost else tuple(a + b for a, b in zip(cost[stage], c))
        return out

    h, theta = p[L.P_H], p[L.P_THETA]
    run("detection", kernels.predict_positions, sim.q, sim.v, h, theta, sim.qm)
    if threaded:
        edges, inner = np.empty((sim.vworld.shape[0], 3)), np.empty(sim.qm.shape[0])
        run("detection", rows.vertices_and_edges, sim.qm, sim.kind, sim.voff, sim.vbody,
            sim.vworld, edges, inner, nthreads)
    else:
        run("detection", detect.transform_vertices, sim.qm, sim.kind, sim.voff, sim.vbody,
            sim.vworld)
    while True:
        rest = (sim.radius, sim.wnorm, sim.mat, sim.mutab, p[L.P_MARGIN], sim.cint, sim.cflt)
        nc = (run("detection", rows.detect_contacts_threaded, sim.qm, sim.kind, sim.voff,
                  sim.vworld, edges, inner, *rest, nthreads) if threaded else
              run("detection", detect.detect_contacts, sim.qm, sim.kind, sim.voff, sim.vworld,
                  *rest))
        if nc <= sim.cint.shape[0]:
            break
        sim._alloc(2 * max(nc, sim.cint.shape[0]))
    fdrive = -kernels.drive_force(p[L.P_T] + theta * h, p[L.P_FMEAN], p[L.P_FAMP], p[L.P_OMEGA])
    if threaded:       # kernels._local_problem_threaded: one pass over the rows, then the pushes
        run("local_problem", kernels.free_velocity, sim.v, sim.invm, sim.fext, h,
            int(p[L.P_DRIVEN]), fdrive)
        found = run("local_problem", rows.contact_rows, sim.qm, sim.invm, sim.v, sim.cint,
                    sim.cflt, nc, h, theta, p[L.P_BETA], p[L.P_SLOP], sim.wkeys, sim.wr,
                    sim.wcount[0], nthreads)
        run("warm_start", solve.warm_start_matched, sim.v, sim.invm, sim.cint, sim.cflt, nc,
            sim.wkeys, sim.wr, sim.wcount[0], found)
    else:
        run("local_problem", solve.build_local_problem, sim.qm, sim.invm, sim.cint, sim.cflt, nc)
        run("local_problem", kernels.free_velocity, sim.v, sim.invm, sim.fext, h,
            int(p[L.P_DRIVEN]), fdrive)
        run("local_problem", solve.free_local_velocity, sim.v, sim.cint, sim.cflt, nc, h, theta,
            p[L.P_BETA], p[L.P_SLOP])
        run("warm_start", solve.warm_start, sim.v, sim.invm, sim.cint, sim.cflt, nc, sim.wkeys,
            sim.wr, sim.wcount[0])
    if threaded and int(p[L.P_ORDER]) == L.ORDER_COLOURED:
        run("nlgs", coloured.nlgs_coloured, sim.v, sim.invm, sim.kind, sim.qm, sim.cint, sim.cflt,
            nc, p[L.P_TOL], int(p[L.P_MINIT]), int(p[L.P_MAXIT]), p[L.P_ETOL],
            kernels.res_tol_velocity(p), p[L.P_RELAX],
            int(p[L.P_STRIPS]), int(p[L.P_THREADS]), sim.stats, p[L.P_CHEB])
    else:
        run("nlgs", kernels._sequential_nlgs, sim.v, sim.invm, sim.cint, sim.cflt, nc, p,
            sim.stats)
        sim.stats[ST_THREADED] = 0.0
    if threaded:       # the memory is stored in the same pass as the rest's rows: in "rest"
        run("rest", kernels._finish_threaded, sim.q, sim.v, p, sim.qm, sim.cint, sim.cflt, nc,
            sim.wkeys, sim.wr, sim.wcount, sim.react, sim.stats, nthreads)
    else:
        run("rest", kernels._finish, sim.q, sim.v, p, sim.qm, sim.cint, sim.cflt, nc,
            sim.wkeys, sim.wr, sim.wcount, sim.react, sim.stats)
        # _finish stored the impulses; storing them again gives the same memory, at the same cost
        run("memory", solve.store_impulses, sim.cint, sim.cflt, nc, sim.q.shape[0], sim.wkeys,
            sim.wr)
        cost["rest"] = tuple(a - b for a, b in zip(cost["rest"], cost["memory"]))
    sim.nc = nc
    sim.steps += 1
    if sim.stats[ST_CONV] == 0.0:
        sim.unconverged_steps += 1
    return cost


def stage_table(sim, steps: int) -> dict:
    """`steps` staged steps of sim: per stage the mean process CPU time and the median wall time
    of a step [ms], and the CPU time per contact [ns] (NLGS: per contact update, contacts ×
    sweeps)."""
    costs, nc, upd = [], [], []
    for _ in range(steps):
        costs.append(staged_step(sim))
        nc.append(float(sim.nc))
        upd.append(float(sim.nc) * sim.stats[ST_ITER])
    out = {}
    for stage in STAGES:
        cpu = np.array([c[stage][0] for c in costs], float)
        wall = np.array([c[stage][1] for c in costs], float)
        per = sum(upd) if stage == "nlgs" else sum(nc)
        out[stage] = {"cpu_ms": float(cpu.mean() / 1e6),
                      "wall_ms_median": float(np.median(wall) / 1e6),
                      "cpu_ns_per_contact": float(cpu.sum() / max(per, 1.0))}
    return out


def local_problem(sim):
    """The local problem of sim's next step, undriven and without a warm start, on copies of its
    arrays: (qm, cint, cflt, nc, v_free) with the contacts detected, W and the free term built."""
    from incore.mechanics import detect, kernels, layout as L, solve
    p = sim.par
    qm, vworld = sim.qm.copy(), sim.vworld.copy()
    cint, cflt = sim.cint.copy(), sim.cflt.copy()
    kernels.predict_positions(sim.q, sim.v, p[L.P_H], p[L.P_THETA], qm)
    detect.transform_vertices(qm, sim.kind, sim.voff, sim.vbody, vworld)
    nc = detect.detect_contacts(qm, sim.kind, sim.voff, vworld, sim.radius, sim.wnorm, sim.mat,
                                sim.mutab, p[L.P_MARGIN], cint, cflt)
    solve.build_local_problem(qm, sim.invm, cint, cflt, nc)
    v0 = sim.v.copy()
    kernels.free_velocity(v0, sim.invm, sim.fext, p[L.P_H], -1, 0.0)
    solve.free_local_velocity(v0, cint, cflt, nc, p[L.P_H], p[L.P_THETA], p[L.P_BETA], p[L.P_SLOP])
    return qm, cint, cflt, nc, v0


def nlgs_ns_per_contact_sweep(sim, sweeps: int = 500, repeats: int = 5) -> float:
    """Cost of one local solve alone: the NLGS kernel on the box's current local problem, cold
    started and run for exactly `sweeps` sweeps (median over `repeats`), per contact and sweep,
    with the Chebyshev pass of the run's settings (CHEB_SWEEPS of them): what a sweep costs."""
    from incore.mechanics import layout as L, solve
    qm, cint, cflt, nc, v0 = local_problem(sim)
    stats = np.zeros_like(sim.stats)
    rho = 0.0 if sim.params.anderson > 0 else sim.params.chebyshev   # as the step runs it
    if sim.params.nlgs_order == "coloured":
        from incore.mechanics.coloured import nlgs_coloured
        nthreads, strips = numba.get_num_threads(), sim.params.nlgs_strips
        sweep = lambda v: nlgs_coloured(v, sim.invm, sim.kind, qm, cint, cflt, nc, 1e-300, sweeps,
                                        sweeps, 0.0, 0.0, 1.0, strips, nthreads, stats, rho)
    else:
        sweep = lambda v: solve.nlgs(v, sim.invm, cint, cflt, nc, 1e-300, sweeps, sweeps, 0.0,
                                     0.0, 1.0, stats, rho)
    times = []
    for _ in range(repeats + 1):          # the first call may compile
        v = v0.copy()
        cflt[:nc, L.RN] = 0.0
        cflt[:nc, L.RT] = 0.0
        t0 = time.perf_counter_ns()
        sweep(v)
        times.append(time.perf_counter_ns() - t0)
    return float(np.median(times[1:]) / (nc * sweeps))


def bench(sample: dict | None = None, duration: float = 1.0, nu: float = 5.0,
          fmax: float = 2.0e4, threads: int | None = None, tile: tuple[int, int] = (1, 1),
          ab_steps: int = 100, stage_steps: int = 100, **solver) -> dict:
    """solver: RunParams overrides of the solver's settings (tol, min_iter, anderson,
    nlgs_order, nlgs_strips, ...)."""
    sample = sample or packaged_sample()
    n_sample = len(sample["grains"])
    if tuple(tile) != (1, 1):
        sample = tile_sample(sample, *tile)
    run = RunParams(nu=nu, fmax=fmax, duration=duration, **solver).validate()
    if threads is not None and not 1 <= threads <= numba.config.NUMBA_NUM_THREADS:
        raise ValueError(f"threads must lie in [1, NUMBA_NUM_THREADS = "
                         f"{numba.config.NUMBA_NUM_THREADS}], got {threads}")
    first_inner, first_total = first_step_seconds()   # also fills the compilation cache
    if threads is not None:
        numba.set_num_threads(threads)
    sim = build_run(sample, run)
    sim.adapt_threads = False             # the bench measures the count it was given
    n = run.n_steps
    t_ns = np.zeros(n)
    nc = np.zeros(n)
    nact = np.zeros(n)
    it = np.zeros(n)
    conv = np.zeros(n)
    err = np.zeros(n)
    res = np.zeros((n, 3))
    threaded = np.zeros(n)
    cpu0 = time.process_time()
    for k in range(n):
        t0 = time.perf_counter_ns()
        st = sim.step()
        t_ns[k] = time.perf_counter_ns() - t0
        nc[k], it[k], conv[k], err[k] = st[ST_NC], st[ST_ITER], st[ST_CONV], st[ST_ERROR]
        nact[k] = st[ST_NACT]
        threaded[k] = st[ST_THREADED]
        res[k] = st[ST_RES], st[ST_RES_MAX], st[ST_COULOMB]
    cpu_s = time.process_time() - cpu0
    updates = nc * it
    nlgs_ns = nlgs_ns_per_contact_sweep(sim)
    stages = stage_table(sim, stage_steps) if stage_steps > 0 else None
    threads_now = numba.get_num_threads()
    ab = (thread_ab(sim, min(n, ab_steps), threads_now)
          if sim.params.nlgs_order == "coloured" and threads_now > 1 and ab_steps > 0 else None)
    return {
        "n_grains": len(sample["grains"]),
        "tiled_from": {"n_grains": n_sample, "tiles": list(tile)} if tuple(tile) != (1, 1) else None,
        "nlgs_order": sim.params.nlgs_order,
        "nlgs_strips": run.nlgs_strips,
        "threads": threads_now,
        "threads_ab": ab,
        "threading_layer": _threading_layer(),
        "steps": n,
        "ms_per_step": float(np.median(t_ns) / 1e6),
        "ms_per_step_mean": float(t_ns.mean() / 1e6),
        "cpu_ms_per_step_mean": float(cpu_s / n * 1e3),   # process CPU: less noisy when shared
        "sweeps_per_step": float(it.mean()),
        "sweeps_per_step_max": int(it.max()),
        "threaded_phases_per_sweep": float(threaded.sum() / max(it.sum(), 1.0)),
        "contacts": float(nc.mean()),
        "contacts_max": int(nc.max()),
        # the share of them that carry force (r_n > 0): an open one costs a branch of the local
        # solve, a closed one all of it, so boxes compare per contact only at similar shares
        "closed_fraction": float(nact.sum() / max(nc.sum(), 1.0)),
        "ns_per_contact_sweep": float(t_ns.sum() / max(updates.sum(), 1.0)),
        "ns_per_contact_sweep_median": float(np.median(t_ns[updates > 0] / updates[updates > 0])),
        "nlgs_ns_per_contact_sweep": nlgs_ns,
        "stage_steps": stage_steps,
        "stages": stages,
        "converged_fraction": float(conv.mean()),
        "unconverged_steps": int(n - conv.sum()),
        "cpu_ns_per_contact_sweep": float(cpu_s * 1e9 / max(updates.sum(), 1.0)),
        "error_median": float(np.median(err)),
        "error_max": float(err.max()),
        "res_median": float(np.median(res[:, 0])),       # the size-free measure (column res)
        "res_max": float(res[:, 0].max()),
        "res_velocity_max": float(res[:, 1].max()),      # m/s, the largest residual velocity
        "coulomb_excess_max": float(res[:, 2].max()),
        "first_step_s": float(first_inner),
        "first_process_s": float(first_total),
        "tol": run.tol, "max_iter": run.max_iter, "min_iter": run.min_iter,
        "error_tol": run.error_tol, "res_tol": run.res_tol, "relax": run.relax, "anderson": run.anderson,
        "chebyshev": run.chebyshev, "beta": run.beta, "slop": run.slop,
        "dt": run.dt,
    }


def thread_ab(sim, steps: int, threads: int) -> dict:
    """Speed-up of `threads` threads over one, measured on a shared machine: the run goes on for
    `steps` steps alternating 1 and `threads` threads step by step (same bits either way), so both
    see the same load; per pair of steps, the ratio of their wall times per contact-sweep. CPU
    time is per process (all threads), so only wall time can show a speed-up."""
    per = {1: [], threads: []}
    for k in range(steps):
        n = 1 if k % 2 == 0 else threads
        numba.set_num_threads(n)
        t0 = time.perf_counter_ns()
        st = sim.step()
        per[n].append((time.perf_counter_ns() - t0) / max(st[ST_NC] * st[ST_ITER], 1.0))
    numba.set_num_threads(threads)
    one, many = np.array(per[1]), np.array(per[threads])
    m = min(len(one), len(many))
    return {"pairs": m, "ns_per_contact_sweep_1": float(np.median(one)),
            f"ns_per_contact_sweep_{threads}": float(np.median(many)),
            "speedup_median": float(np.median(one[:m] / many[:m])),
            "speedup_quartiles": [float(x) for x in np.percentile(one[:m] / many[:m], [25, 75])]}


def add_bench_options(pb, run_options, positive_count):
    """`vibro bench`'s options for size and threads (its solver flags, SOLVER_FIELDS, are `vibro
    run`'s)."""
    for flag, field, typ, text in (o for o in run_options if o[1] in SOLVER_FIELDS):
        pb.add_argument(flag, dest=field, type=typ, default=None, help=text)
    pb.add_argument("--tile", nargs=2, metavar=("NX", "NY"), type=positive_count, default=(1, 1),
                    help="NX × NY copies of the sample (10 10: the paper box as 9,500 grains)")
    pb.add_argument("--threads", type=positive_count, default=None, help="numba threads, fixed "
                    "for the bench (default NUMBA_NUM_THREADS; a run picks its own by timing its "
                    "steps); changes no bits")


def _threading_layer() -> str:
    """numba's threading layer once a parallel region has run ("none" before: the sequential
    order never starts one)."""
    try:
        return numba.threading_layer()
    except ValueError:
        return "none"
