"""What a run records: the columns of timeseries.csv, one row per recorded step, and snapshots."""
from __future__ import annotations

import numpy as np
from numba import njit

from ..mechanics.geometry import polygon_area_centroid
from ..mechanics.layout import (A, B, NX, NY, PX, PY, RN, RT, ST_CONV, ST_ITER, ST_MDVOR, ST_NACT,
                                ST_ERROR, ST_NC, ST_OVERLAP, ST_QDV, ST_QDVR, ST_RES, ST_RES_MAX)
from ..mechanics.system import Drive, Simulation
from .box import cv_at, cv_fraction
from .params import RunParams

COLUMNS = ["t", "x", "v", "f", "f_g", "phi", "phi_box", "p", "n_contacts", "n_active",
           "iterations", "residual", "error", "converged", "max_overlap", "f_floor", "f_lid",
           "res", "res_max"]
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
    "error": "natural-map residual of the step's local problem (W, q, mu) at NLGS's answer, as "
             "Siconos's fc2d error: ||r - proj_K(r - (w_n + mu|w_t|, w_t))|| / (||q|| + 1), "
             "w = W r + q, r in N s and w in m/s (rho = 1); independent of the stopping rule",
    "max_overlap": "m, largest overlap at the step's predicted configuration",
    "res": "the step's accuracy measure: RMS over the closed contacts (r_n > 0) of each contact's "
           "natural-map residual in velocity units (rho = 1/W_nn), over 9.81 m/s^2 * dt; the same "
           "for a packing and copies of it side by side, blind to open contacts",
    "res_max": "m/s, the largest natural-map residual velocity of any contact at the step's answer",
    "f_floor": "N, vertical force of the grains on the floor", "f_lid": "N, upward force on the lid",
}


@njit(cache=True)
def _pressure_terms(cint, cflt, q, nc, n_grains, dt, terms):
    """f · (x_c − x_grain) of every contact side on a grain, over the last step: the B sides'
    terms in terms[0], the A sides' in terms[1], in contact order; returns their counts."""
    counts = np.zeros(2, np.int64)
    for side in range(2):
        col = B if side == 0 else A
        k = 0
        for c in range(nc):
            body = cint[c, col]
            if body < n_grains:
                fx = (cflt[c, NX] * cflt[c, RN] - cflt[c, NY] * cflt[c, RT]) / dt
                fy = (cflt[c, NY] * cflt[c, RN] + cflt[c, NX] * cflt[c, RT]) / dt
                terms[side, k] = fx * (cflt[c, PX] - q[body, 0]) + fy * (cflt[c, PY] - q[body, 1])
                k += 1
        counts[side] = k
    return counts


def mean_pressure(sim: Simulation, area: float) -> float:
    """p = tr(σ)/2, σ = −(1/A) Σ_grains Σ_contacts f ⊗ (x_c − x_grain), over the last step.
    The terms are compiled; their sums stay numpy's (pairwise), so p has mean_pressure_numpy's
    bits."""
    terms = np.empty((2, sim.nc))
    nb, na = _pressure_terms(sim.cint, sim.cflt, sim.q, sim.nc, sim.n_grains, sim.dt, terms)
    tr = 0.0
    tr += 1.0 * terms[0, :nb].sum()
    tr += -1.0 * terms[1, :na].sum()
    return float(-tr / (2.0 * area))


def mean_pressure_numpy(sim: Simulation, area: float) -> float:
    """mean_pressure in numpy: the reference its compiled twin is tested against, bit for bit."""
    n = sim.nc
    ci, cf = sim.cint[:n], sim.cflt[:n]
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
                int(st[ST_NACT]), int(st[ST_ITER]),
                float(max(st[ST_QDV], st[ST_QDVR], st[ST_MDVOR])), float(st[ST_ERROR]),
                int(st[ST_CONV]), float(st[ST_OVERLAP]), float(-sim.wall_force("floor")[1]),
                float(sim.wall_force("lid")[1]), float(st[ST_RES]), float(st[ST_RES_MAX])]

    def snapshot(self) -> dict:
        sim = self.sim
        c = sim.contacts()
        return {"t": sim.t, "q": sim.q[: sim.n_grains].copy(), "v": sim.v[: sim.n_grains].copy(),
                "wall_x": float(sim.q[self.d, 0]), "contacts": c}
