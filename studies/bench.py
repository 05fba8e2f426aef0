"""`vibro bench`: the solver's speed on a prepared packing (default the packaged paper box;
ν = 5 Hz, fmax = 2e4 N as a force whatever the box), as figures.

Times are wall-clock per step (perf_counter_ns around each step; medians, since a shared
machine is noisy). `ns_per_contact_sweep` divides the whole step time by the contact updates
(contacts × sweeps) of the step, so it also carries detection and bookkeeping: an upper bound
of the cost of one local solve.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from importlib import resources

import numpy as np

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.experiment.sample import validate_sample
from incore.mechanics.layout import ST_CONV, ST_ERROR, ST_ITER, ST_NC

# Solver settings `vibro bench` takes (the flags of `vibro run`)
SOLVER_FIELDS = ("tol", "min_iter", "max_iter", "error_tol", "relax", "anderson")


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


def nlgs_ns_per_contact_sweep(sim, sweeps: int = 500, repeats: int = 5) -> float:
    """Cost of one local solve alone: the NLGS kernel on the box's current local problem, cold
    started and run for exactly `sweeps` sweeps (median over `repeats`), per contact and sweep."""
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
    stats = np.zeros_like(sim.stats)
    times = []
    for _ in range(repeats + 1):          # the first call may compile
        v = v0.copy()
        cflt[:nc, L.RN] = 0.0
        cflt[:nc, L.RT] = 0.0
        t0 = time.perf_counter_ns()
        solve.nlgs(v, sim.invm, cint, cflt, nc, 1e-300, sweeps, sweeps, 0.0, 1.0, stats)
        times.append(time.perf_counter_ns() - t0)
    return float(np.median(times[1:]) / (nc * sweeps))


def bench(sample: dict | None = None, duration: float = 1.0, nu: float = 5.0,
          fmax: float = 2.0e4, **solver) -> dict:
    """solver: RunParams overrides of the solver's settings (tol, min_iter, anderson, ...)."""
    sample = sample or packaged_sample()
    run = RunParams(nu=nu, fmax=fmax, duration=duration, **solver)
    first_inner, first_total = first_step_seconds()   # also fills the compilation cache
    sim = build_run(sample, run)
    n = run.n_steps
    t_ns = np.zeros(n)
    nc = np.zeros(n)
    it = np.zeros(n)
    conv = np.zeros(n)
    err = np.zeros(n)
    cpu0 = time.process_time()
    for k in range(n):
        t0 = time.perf_counter_ns()
        st = sim.step()
        t_ns[k] = time.perf_counter_ns() - t0
        nc[k], it[k], conv[k], err[k] = st[ST_NC], st[ST_ITER], st[ST_CONV], st[ST_ERROR]
    cpu_s = time.process_time() - cpu0
    updates = nc * it
    nlgs_ns = nlgs_ns_per_contact_sweep(sim)
    return {
        "n_grains": len(sample["grains"]),
        "steps": n,
        "ms_per_step": float(np.median(t_ns) / 1e6),
        "ms_per_step_mean": float(t_ns.mean() / 1e6),
        "cpu_ms_per_step_mean": float(cpu_s / n * 1e3),   # process CPU: less noisy when shared
        "sweeps_per_step": float(it.mean()),
        "sweeps_per_step_max": int(it.max()),
        "contacts": float(nc.mean()),
        "ns_per_contact_sweep": float(t_ns.sum() / max(updates.sum(), 1.0)),
        "ns_per_contact_sweep_median": float(np.median(t_ns[updates > 0] / updates[updates > 0])),
        "nlgs_ns_per_contact_sweep": nlgs_ns,
        "converged_fraction": float(conv.mean()),
        "unconverged_steps": int(n - conv.sum()),
        "error_median": float(np.median(err)),
        "error_max": float(err.max()),
        "first_step_s": float(first_inner),
        "first_process_s": float(first_total),
        "tol": run.tol, "max_iter": run.max_iter, "min_iter": run.min_iter,
        "error_tol": run.error_tol, "relax": run.relax, "anderson": run.anderson, "beta": run.beta, "slop": run.slop,
        "dt": run.dt,
    }
