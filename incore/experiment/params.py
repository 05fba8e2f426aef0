"""The parameters of a driven run (`RunParams`): what params.json records, SI units."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ..mechanics.system import Friction, SolverParams

# The paper's wall height: the lid of the packaged 95-grain sample (incore/data/paper_box_seed0.json),
# the height of wall D that its fmax, fmin and wall_mass are for.
PAPER_WALL_HEIGHT = 0.2248547485629503     # m
DRIVE_SCALINGS = ("force", "stress")


# Fields added after runs were made whose default changes nothing (output only): a params.json
# without them means the default, and a run key leaves them out at their default, so the keys
# and folders of earlier runs stay what they were.
LATER_FIELDS = {"fclib_every": 0.0, "nlgs_order": "sequential", "nlgs_strips": 2, "anderson": 0,
                "res_tol": 0.0}


def with_later_defaults(params: dict) -> dict:
    """params (as params.json holds them) with the LATER_FIELDS it lacks at their defaults."""
    return {**LATER_FIELDS, **params}


def without_later_defaults(params: dict) -> dict:
    """params without the LATER_FIELDS that are at their defaults (what a run key hashes)."""
    return {k: v for k, v in params.items() if not (k in LATER_FIELDS and v == LATER_FIELDS[k])}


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
    min_iter: int = 200          # NLGS sweeps before the first convergence check
    error_tol: float = 1.0e-4    # NLGS also needs the natural-map error ≤ this; 0: Quad alone
    res_tol: float = 0.0         # and the accuracy measure (e_rms / (9.81 m/s² · dt)) ≤ this; 0: none
    relax: float = 1.0           # NLGS over-relaxation ω in (0, 2)
    anderson: int = 0            # depth of Anderson acceleration of NLGS (0: plain NLGS)
    margin: float = 1.0e-3       # m
    beta: float = 0.05           # fraction of an overlap removed per step
    slop: float = 0.0            # m, overlaps below this are not corrected
    nlgs_order: str = "sequential"   # NLGS sweep order: sequential or coloured (SolverParams)
    nlgs_strips: int = 2         # strips of the coloured order (its bits depend on it)
    stride: int = 1              # record every stride-th step
    snapshot_every: float = 0.0  # s between snapshots; 0 means 1/(20 ν)
    fclib_every: float = 0.0     # s between FCLIB files of a step's local problem; 0: none
    # What fmax, fmin and wall_mass mean in a box of another size: "force" (as given, whatever
    # the box) or "stress" (given for the paper's wall height, and multiplied by the sample's
    # wall height / PAPER_WALL_HEIGHT: the same stress on D and the same wall per unit height)
    drive_scaling: str = "force"

    def validate(self):
        def pos(name):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be a positive finite number, got {val!r}")
        for name in ("nu", "duration", "wall_mass", "dt", "tol", "margin"):
            pos(name)
        for name in ("fmax", "fmin", "g", "mu_gg", "mu_hwall", "mu_vwall", "snapshot_every",
                     "beta", "slop", "error_tol", "res_tol", "fclib_every"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {val!r}")
        if self.duration < self.dt:
            raise ValueError(f"duration ({self.duration} s) is shorter than one time step ({self.dt} s)")
        if self.drive_scaling not in DRIVE_SCALINGS:
            raise ValueError(f"drive_scaling must be one of {', '.join(DRIVE_SCALINGS)}, "
                             f"got {self.drive_scaling!r}")
        if self.fmin > self.fmax:
            raise ValueError(f"fmin ({self.fmin}) must not exceed fmax ({self.fmax})")
        for name in ("stride", "max_iter", "min_iter", "seed", "nlgs_strips", "anderson"):
            val = getattr(self, name)
            if not isinstance(val, int) or isinstance(val, bool) or val < (0 if name in ("seed", "anderson") else 1):
                low = 0 if name in ("seed", "anderson") else 1
                raise ValueError(f"{name} must be an integer >= {low}, got {val!r}")
        self.solver().validate()
        self.friction().table()
        return self

    def for_sample(self, sample: dict) -> tuple["RunParams", dict]:
        """The run as applied to this sample's box, and how it was derived (params.json's
        `drive`). "force": unchanged. "stress": fmax, fmin and wall_mass multiplied by the wall
        height (the sample's lid height) over PAPER_WALL_HEIGHT; the run returned says "force",
        since its values are now the forces applied (so it is applied once, and re-running
        params.json's `params` gives the same run)."""
        height = float(sample["box"]["height"])
        factor = height / PAPER_WALL_HEIGHT if self.drive_scaling == "stress" else 1.0
        run = self if self.drive_scaling == "force" else dataclasses.replace(
            self, fmax=self.fmax * factor, fmin=self.fmin * factor,
            wall_mass=self.wall_mass * factor, drive_scaling="force")
        drive = {"scaling": self.drive_scaling, "factor": factor, "wall_height": height,
                 "paper_wall_height": PAPER_WALL_HEIGHT,
                 "given": {"fmax": self.fmax, "fmin": self.fmin, "wall_mass": self.wall_mass},
                 "applied": {"fmax": run.fmax, "fmin": run.fmin, "wall_mass": run.wall_mass},
                 "stress_fmax": run.fmax / height, "stress_fmin": run.fmin / height}
        return run, drive

    def solver(self) -> SolverParams:
        return SolverParams(dt=self.dt, theta=self.theta, tol=self.tol, max_iter=self.max_iter,
                            min_iter=self.min_iter, error_tol=self.error_tol,
                            res_tol=self.res_tol,
                            relax=self.relax, nlgs_order=self.nlgs_order,
                            nlgs_strips=self.nlgs_strips, anderson=self.anderson,
                            margin=self.margin, beta=self.beta, slop=self.slop)

    def friction(self) -> Friction:
        return Friction(self.mu_gg, self.mu_hwall, self.mu_vwall)

    @property
    def snapshot_interval(self) -> float:
        return self.snapshot_every if self.snapshot_every > 0 else 1.0 / (20.0 * self.nu)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))
