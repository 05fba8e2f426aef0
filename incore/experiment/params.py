"""The parameters of a driven run (`RunParams`): what params.json records, SI units."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ..mechanics.layout import NLGS_ORDERS
from ..mechanics.system import Friction, SolverParams, nlgs_order_for

# The paper's wall height: the lid of the packaged 95-grain sample (incore/data/paper_box_seed0.json),
# the height of wall D that its fmax, fmin and wall_mass are for.
PAPER_WALL_HEIGHT = 0.2248547485629503     # m
DRIVE_SCALINGS = ("force", "stress")
NLGS_AUTO = "auto"       # RunParams.nlgs_order: the order system.nlgs_order_for gives the box


# Fields added after runs were made whose default changes nothing (output only): a params.json
# without them means the default, and a run key leaves them out at their default, so the keys
# and folders of earlier runs stay what they were.
LATER_FIELDS = {"fclib_every": 0.0, "nlgs_order": "sequential", "nlgs_strips": 2, "anderson": 0,
                "res_tol": 0.0, "chebyshev": 0.0}


def with_later_defaults(params: dict) -> dict:
    """params (as params.json holds them) with the LATER_FIELDS it lacks at their defaults."""
    return {**LATER_FIELDS, **params}


def without_later_defaults(params: dict) -> dict:
    """params without the LATER_FIELDS that are at their defaults (what a run key hashes)."""
    return {k: v for k, v in params.items() if not (k in LATER_FIELDS and v == LATER_FIELDS[k])}


class RunParamsError(ValueError):
    """Parameters that cannot make a run of this sample (one line: the CLI prints it, exit 2)."""


# What the time step must resolve (check_resolution). The drive: at least ALIAS_STEPS steps a
# period, or the sampled force is another frequency's; fewer than COARSE_STEPS draw each period
# as a polygon (a warning: the defaults give 800 at 5 Hz, 67 at 60 Hz). A grain's size: the
# fastest body may cross at most TUNNEL_FRACTION of the smallest grain in a step (beyond it one
# grain can pass through another between two detections), and a warning above COARSE_FRACTION.
# The run's speeds are bounded before it starts by a grain falling the box's height, √(2 g H),
# plus wall D driven by fmax over the lid gap the packing can give, √(2 fmax/m_D · gap): 7.3
# m/s for the paper's box (measured: D's impact 0.7 m/s, the grains below 0.3 m/s), so the
# defaults move at most 1.8 mm a step against the smallest grain's 25 mm.
ALIAS_STEPS = 2
COARSE_STEPS = 20
TUNNEL_FRACTION = 0.5
COARSE_FRACTION = 0.1


def speed_bound(run: "RunParams", sample: dict) -> float:
    """m/s, the fastest a body is expected to move in this run of this sample (see above)."""
    height = float(sample["box"]["height"])
    gap = max(height - float(sample.get("top", height - 0.01)), 0.0)
    applied = run.for_sample(sample)[0]
    return math.sqrt(2.0 * run.g * height) + math.sqrt(2.0 * applied.fmax / applied.wall_mass * gap)


def check_resolution(run: "RunParams", sample: dict) -> list[str]:
    """RunParamsError when the step cannot resolve the drive or a grain's size at the run's
    speeds; the warnings (one line each) where it resolves them coarsely."""
    run.validate()       # also refuses a step that aliases the drive
    steps = 1.0 / (run.nu * run.dt)
    warnings = []
    if steps < COARSE_STEPS:
        warnings.append(f"dt = {run.dt:g} s gives only {steps:.3g} steps per drive period at "
                        f"nu = {run.nu:g} Hz (at least {COARSE_STEPS} resolve it)")
    d_min = min(2.0 * max(math.hypot(x, y) for x, y in g["vertices"]) for g in sample["grains"])
    v = speed_bound(run, sample)
    travel = v * run.dt
    if travel > TUNNEL_FRACTION * d_min:
        raise RunParamsError(f"dt = {run.dt:g} s does not resolve the smallest grain ({d_min:.3g} m) "
                             f"at this run's speeds (up to {v:.2g} m/s: {travel:.3g} m a step; "
                             f"dt <= {TUNNEL_FRACTION * d_min / v:.2g} s)")
    if travel > COARSE_FRACTION * d_min:
        warnings.append(f"dt = {run.dt:g} s lets a body at this run's speeds (up to {v:.2g} m/s) "
                        f"cross {travel / d_min:.0%} of the smallest grain in a step")
    return warnings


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
    min_iter: int = 80           # NLGS sweeps before the first convergence check (200 without chebyshev)
    error_tol: float = 1.0e-4    # NLGS also needs the natural-map error ≤ this; 0: Quad alone
    res_tol: float = 0.0         # and the accuracy measure (e_rms / (9.81 m/s² · dt)) ≤ this; 0: none
    relax: float = 1.0           # NLGS over-relaxation ω in (0, 2)
    anderson: int = 0            # depth of Anderson acceleration of NLGS (0: plain NLGS)
    chebyshev: float = 0.95      # ρ of the Chebyshev semi-iteration of NLGS, [0, 1) (0: plain sweeps)
    margin: float = 1.0e-3       # m
    beta: float = 0.05           # fraction of an overlap removed per step
    slop: float = 0.0            # m, overlaps below this are not corrected
    nlgs_order: str = NLGS_AUTO  # NLGS sweep order: sequential, coloured, or auto (coloured from
                                 # system.COLOURED_MIN_GRAINS grains: for_sample resolves it)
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
                     "beta", "slop", "error_tol", "res_tol", "fclib_every", "chebyshev"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {val!r}")
        if self.nu * self.dt > 1.0 / ALIAS_STEPS:
            raise RunParamsError(f"dt = {self.dt:g} s gives {1 / (self.nu * self.dt):.3g} steps per "
                                 f"drive period at nu = {self.nu:g} Hz: the step aliases the drive "
                                 f"(at least {ALIAS_STEPS}: dt <= {1 / (ALIAS_STEPS * self.nu):.3g} s)")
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
        if self.nlgs_order != NLGS_AUTO and self.nlgs_order not in NLGS_ORDERS:
            raise ValueError(f"nlgs_order must be one of {', '.join(NLGS_ORDERS + (NLGS_AUTO,))}, "
                             f"got {self.nlgs_order!r}")
        self.for_grains(1).solver().validate()
        self.friction().table()
        return self

    def for_grains(self, n_grains: int) -> "RunParams":
        """The run with nlgs_order "auto" resolved for a box of n_grains grains
        (system.nlgs_order_for; the sequential order with Anderson, which runs in no other); a
        run that names its order is returned as it is."""
        if self.nlgs_order != NLGS_AUTO:
            return self
        order = "sequential" if self.anderson > 0 else nlgs_order_for(int(n_grains))
        return dataclasses.replace(self, nlgs_order=order)

    def for_sample(self, sample: dict) -> tuple["RunParams", dict]:
        """The run as applied to this sample's box, and how it was derived (params.json's
        `drive`). "force": unchanged. "stress": fmax, fmin and wall_mass multiplied by the wall
        height (the sample's lid height) over PAPER_WALL_HEIGHT; the run returned says "force",
        since its values are now the forces applied (so it is applied once, and re-running
        params.json's `params` gives the same run). nlgs_order "auto" comes back resolved for the
        sample's grains (for_grains)."""
        height = float(sample["box"]["height"])
        factor = height / PAPER_WALL_HEIGHT if self.drive_scaling == "stress" else 1.0
        run = self.for_grains(len(sample["grains"]))
        if self.drive_scaling == "stress":
            run = dataclasses.replace(run, fmax=self.fmax * factor, fmin=self.fmin * factor,
                                      wall_mass=self.wall_mass * factor, drive_scaling="force")
        drive = {"scaling": self.drive_scaling, "factor": factor, "wall_height": height,
                 "paper_wall_height": PAPER_WALL_HEIGHT,
                 "given": {"fmax": self.fmax, "fmin": self.fmin, "wall_mass": self.wall_mass},
                 "applied": {"fmax": run.fmax, "fmin": run.fmin, "wall_mass": run.wall_mass},
                 "stress_fmax": run.fmax / height, "stress_fmin": run.fmin / height}
        return run, drive

    def solver(self) -> SolverParams:
        """The solver's settings; nlgs_order must be resolved first (for_grains, for_sample)."""
        if self.nlgs_order == NLGS_AUTO:
            raise ValueError('nlgs_order "auto" is resolved for a box: RunParams.for_grains')
        return SolverParams(dt=self.dt, theta=self.theta, tol=self.tol, max_iter=self.max_iter,
                            min_iter=self.min_iter, error_tol=self.error_tol,
                            res_tol=self.res_tol,
                            relax=self.relax, nlgs_order=self.nlgs_order,
                            nlgs_strips=self.nlgs_strips, anderson=self.anderson,
                            chebyshev=self.chebyshev,
                            margin=self.margin, beta=self.beta, slop=self.slop)

    def friction(self) -> Friction:
        return Friction(self.mu_gg, self.mu_hwall, self.mu_vwall)

    @property
    def snapshot_interval(self) -> float:
        return self.snapshot_every if self.snapshot_every > 0 else 1.0 / (20.0 * self.nu)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))
