"""The paper's confined box: its walls, the control volume of φ, and a driven run built on a sample.

Box (per metre of thickness): floor y = 0, left wall x = 0, right wall D at x = width, lid C on
top. Friction 0.4 grain–grain and grain–floor/lid, 0 on the vertical walls. In a run, wall D is
free in x under the drive f(t); everything else is fixed.
"""
from __future__ import annotations

import numpy as np

from ..mechanics.geometry import PAPER_DIAMETERS, solid_fraction
from ..mechanics.system import (FIXED, FREE, MAT_HWALL, MAT_VWALL, Drive, Grain, Simulation, Wall)
from .params import RunParams
from .sample import WALL_MATERIALS, load_impulses


def box_walls(width: float, lid_y: float) -> list[Wall]:
    """The four walls, all fixed: floor, left, right (D), lid (C)."""
    return [Wall("floor", (0.0, 0.0), (0.0, 1.0), MAT_HWALL),
            Wall("left", (0.0, 0.0), (1.0, 0.0), MAT_VWALL),
            Wall("right", (width, 0.0), (-1.0, 0.0), MAT_VWALL),
            Wall("lid", (0.0, lid_y), (0.0, -1.0), MAT_HWALL)]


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
                     params=run.for_grains(len(grains)).solver(), backend=backend)
    sim.set_drive(Drive(body=sim.wall_index["right"], fmax=run.fmax, fmin=run.fmin, nu=run.nu))
    if "impulses" in sample:
        load_impulses(sim, sample["impulses"])
    return sim
