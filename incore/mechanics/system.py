"""The mechanical system as flat arrays, and the time stepper that drives the kernels.

Wrapper / kernel / reference (as trackpy does it): `Simulation` validates and preallocates,
`kernels.step` (numba) or `reference.step` (plain numpy + Python) does the work on arrays, and
the same tests run on both backends.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from . import kernels, reference
from .detect import DETECT_PAR_MIN
from .layout import (GRAIN, MAX_VERTICES, NCF, NLGS_ORDERS, NPAR, NSTAT, P_BETA, P_DRIVEN, P_FAMP,
                     P_FMEAN, P_ORDER, P_STRIPS, P_THREADS, P_ANDERSON, P_CHEB,
                     P_H, P_MARGIN, P_MAXIT, P_MINIT, P_ETOL, P_RTOL, P_OMEGA, P_RELAX, P_SLOP, P_T, P_THETA, P_TOL,
                     ST_CONV, ST_ITER, ST_NC, WALL)
from .threads import ThreadGuard

# Materials (index into the friction table).
MAT_GRAIN, MAT_HWALL, MAT_VWALL = 0, 1, 2

MAX_ANDERSON = 20     # deepest Anderson history allowed (each pair costs O(contacts) per sweep)

# The NLGS order a run takes unless it names one ("auto", RunParams.nlgs_order): the coloured one
# from COLOURED_MIN_GRAINS grains, the sequential one below. The rule reads the box alone, never
# the machine, so a seed gives the same bits everywhere; the coloured order's bits do not depend
# on the threads either. Measured on two free cores (`vibro bench`, docs/performance/scale.md), the
# coloured order on 2 threads against the sequential one: 0.75x at 1,900 grains (the packaged
# 950-grain box tiled 2 x 1), 1.01x at 3,800 (2 x 2), 1.09x at 8,550 (3 x 3), 1.3x on the prepared
# 9,500-grain box; on one thread (a study's workers, a loaded machine) it costs 2-4 % more there.
COLOURED_MIN_GRAINS = 5000


def nlgs_order_for(n_grains: int) -> str:
    """The NLGS order of a box of n_grains grains when a run leaves it to the rule ("auto")."""
    return "coloured" if n_grains >= COLOURED_MIN_GRAINS else "sequential"


# Degree-of-freedom controls of a wall.
FIXED, IMPOSED, FREE = "fixed", "imposed", "free"


@dataclass(frozen=True)
class SolverParams:
    """Numerical parameters of the Moreau–Jean / NLGS solver."""
    dt: float = 2.5e-4          # s, time step h (the paper's)
    theta: float = 0.5          # θ of the θ-method, in (0, 1]
    tol: float = 1.666e-4       # 'Quad' tolerance of NLGS (LMGC90's usual value)
    max_iter: int = 2000        # sweeps per step before a step is counted as not converged
    min_iter: int = 80          # sweeps per step before convergence is checked (measured:
                                # docs/performance/chebyshev.md; 200 without the Chebyshev
                                # semi-iteration; LMGC90's gs_it1 is 50)
    margin: float = 1.0e-3      # m, contacts are detected up to this gap (speculative)
    beta: float = 0.05          # fraction of a predicted overlap removed per step, in [0, θ)
    slop: float = 0.0           # m, overlaps below this get no correction velocity
    error_tol: float = 1.0e-4   # NLGS also needs natural-map error ≤ this (0: Quad alone)
    res_tol: float = 0.0        # and the accuracy measure e_rms/(G0 h) ≤ this (0: no bound;
                                # residual.velocity_residual, layout.ST_RES)
    relax: float = 1.0          # NLGS relaxation ω: r ← proj_K(r + ω (r_local − r)), in (0, 2)
    nlgs_order: str = "sequential"   # sweep order: "sequential" (detection order) or "coloured"
                                     # (strips side by side, on numba's threads: coloured.py)
    nlgs_strips: int = 2        # strips of the coloured order (its bits depend on it, never on
                                # the number of threads); 2 keeps 2 cores busy
    anderson: int = 0           # depth of Anderson acceleration of NLGS (accel.py); 0: plain
    chebyshev: float = 0.95     # ρ of the Chebyshev semi-iteration over NLGS's sweeps, in
                                # [0, 1) (chebyshev.py; 0: plain sweeps), either order;
                                # Anderson (anderson > 0) replaces it

    def validate(self):
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {self.dt}")
        if not (0.0 < self.theta <= 1.0):
            raise ValueError(f"theta must lie in (0, 1], got {self.theta}")
        if not (np.isfinite(self.tol) and self.tol > 0):
            raise ValueError(f"tol must be positive, got {self.tol}")
        if not (1 <= int(self.min_iter) <= int(self.max_iter)):
            raise ValueError(f"min_iter must lie in [1, max_iter], got {self.min_iter}")
        if int(self.max_iter) < 1:
            raise ValueError(f"max_iter must be at least 1, got {self.max_iter}")
        if not (0.0 <= self.beta < self.theta):
            raise ValueError(f"beta must lie in [0, theta), got {self.beta}")
        if not (np.isfinite(self.slop) and self.slop >= 0):
            raise ValueError(f"slop must be a length >= 0, got {self.slop}")
        if not (np.isfinite(self.relax) and 0.0 < self.relax < 2.0):
            raise ValueError(f"relax must lie in (0, 2), got {self.relax}")
        if not (0 <= int(self.anderson) <= MAX_ANDERSON):
            raise ValueError(f"anderson must lie in [0, {MAX_ANDERSON}], got {self.anderson}")
        if not (np.isfinite(self.error_tol) and self.error_tol >= 0):
            raise ValueError(f"error_tol must be a number >= 0, got {self.error_tol}")
        if not (np.isfinite(self.res_tol) and self.res_tol >= 0):
            raise ValueError(f"res_tol must be a number >= 0, got {self.res_tol}")
        if not (np.isfinite(self.margin) and self.margin > 0):
            raise ValueError(f"margin must be positive, got {self.margin}")
        if self.nlgs_order not in NLGS_ORDERS:
            raise ValueError(f"nlgs_order must be one of {', '.join(NLGS_ORDERS)}, "
                             f"got {self.nlgs_order!r}")
        if isinstance(self.nlgs_strips, bool) or not isinstance(self.nlgs_strips, (int, np.integer)) \
                or not 1 <= self.nlgs_strips <= 64:
            raise ValueError(f"nlgs_strips must be an integer in [1, 64], got {self.nlgs_strips!r}")
        if int(self.anderson) > 0 and self.nlgs_order != "sequential":
            raise ValueError("anderson acceleration runs in the sequential NLGS order only")
        if not (np.isfinite(self.chebyshev) and 0.0 <= self.chebyshev < 1.0):
            raise ValueError(f"chebyshev must lie in [0, 1), got {self.chebyshev}")



@dataclass(frozen=True)
class Friction:
    """Coulomb coefficients per material pair (the paper's values by default)."""
    grain_grain: float = 0.4
    grain_hwall: float = 0.4    # floor and lid
    grain_vwall: float = 0.0    # left wall and the driven wall D

    def table(self) -> np.ndarray:
        for name, val in vars(self).items():
            if not (np.isfinite(val) and val >= 0):
                raise ValueError(f"friction {name} must be a number >= 0, got {val}")
        t = np.zeros((3, 3))
        t[MAT_GRAIN, MAT_GRAIN] = self.grain_grain
        t[MAT_GRAIN, MAT_HWALL] = t[MAT_HWALL, MAT_GRAIN] = self.grain_hwall
        t[MAT_GRAIN, MAT_VWALL] = t[MAT_VWALL, MAT_GRAIN] = self.grain_vwall
        return t


@dataclass
class Wall:
    """A rigid half-plane: a point on its face, its inward unit normal, and per-DOF control.

    control[k] for k in (x, y, θ) is FIXED, IMPOSED (velocity[k] is kept) or FREE (moves under
    the contacts and applied forces with `mass`)."""
    name: str
    point: tuple
    normal: tuple
    material: int
    control: tuple = (FIXED, FIXED, FIXED)
    velocity: tuple = (0.0, 0.0, 0.0)
    mass: float = np.inf


@dataclass
class Grain:
    verts: np.ndarray        # (n, 2) body frame, CCW, centroid at origin
    x: float
    y: float
    theta: float
    mass: float              # kg (per metre of thickness)
    inertia: float           # kg·m


@dataclass
class Drive:
    """Harmonic compressive force on a wall, pushing it along −x:
    f(t) = (fmax + fmin)/2 − (fmax − fmin)/2 · sin(2π ν t)."""
    body: int = -1
    fmax: float = 0.0
    fmin: float = 0.0
    nu: float = 1.0

    def force(self, t):
        """f(t) [N]; a scalar t goes through libm's sin (as the kernels do), not numpy's, whose
        SIMD variants differ between CPUs in the last bit."""
        phase = 2 * np.pi * self.nu * t
        s = math.sin(phase) if np.isscalar(phase) else np.sin(phase)
        return 0.5 * (self.fmax + self.fmin) - 0.5 * (self.fmax - self.fmin) * s


class Simulation:
    """Grains (indices 0..n_grains−1) then walls, stepped by Moreau–Jean with NLGS.

    State after each `step()`: q, v (body arrays), t, the contacts (`contacts()`), the per-body
    contact impulses `react`, and the step's statistics `stats` (layout.ST_*)."""

    def __init__(self, grains: list[Grain], walls: list[Wall], gravity=(0.0, -9.81),
                 friction: Friction = Friction(), params: SolverParams = SolverParams(),
                 drive: Drive | None = None, backend: str = "numba", t0: float = 0.0):
        params.validate()
        if backend not in ("numba", "reference"):
            raise ValueError(f"unknown backend {backend!r}")
        if backend == "reference" and params.nlgs_order != "sequential":
            raise ValueError("the reference backend sweeps in the sequential order only")
        self.backend = backend
        self._step = kernels.step if backend == "numba" else reference.step
        self.params = params
        self.n_grains = len(grains)
        self.walls = list(walls)
        self.wall_index = {w.name: self.n_grains + k for k, w in enumerate(walls)}
        nb = self.n_grains + len(walls)
        self.q = np.zeros((nb, 3))
        self.v = np.zeros((nb, 3))
        self.invm = np.zeros((nb, 3))
        self.mass = np.zeros(nb)
        self.inertia = np.zeros(nb)
        self.fext = np.zeros((nb, 3))
        self.kind = np.zeros(nb, np.int64)
        self.mat = np.zeros(nb, np.int64)
        self.radius = np.zeros(nb)
        self.wnorm = np.zeros((nb, 2))
        counts = [len(g.verts) for g in grains] + [0] * len(walls)
        self.voff = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.vbody = (np.concatenate([np.asarray(g.verts, float) for g in grains])
                      if grains else np.zeros((0, 2)))
        g = np.asarray(gravity, float)
        for i, gr in enumerate(grains):
            if not 3 <= len(gr.verts) <= MAX_VERTICES:
                raise ValueError(f"grain {i}: a polygon needs 3 to {MAX_VERTICES} vertices")
            if not (gr.mass > 0 and gr.inertia > 0):
                raise ValueError(f"grain {i}: mass and inertia must be positive")
            self.q[i] = (gr.x, gr.y, gr.theta)
            self.kind[i] = GRAIN
            self.mat[i] = MAT_GRAIN
            self.mass[i], self.inertia[i] = gr.mass, gr.inertia
            self.invm[i] = (1 / gr.mass, 1 / gr.mass, 1 / gr.inertia)
            self.fext[i, :2] = gr.mass * g
            self.radius[i] = np.sqrt((np.asarray(gr.verts) ** 2).sum(axis=1)).max()
        for k, w in enumerate(walls):
            i = self.n_grains + k
            n = np.asarray(w.normal, float)
            self.q[i, :2] = w.point
            self.kind[i] = WALL
            self.mat[i] = w.material
            self.wnorm[i] = n / np.linalg.norm(n)
            self.mass[i] = w.mass
            for d in range(3):
                if w.control[d] == FREE:
                    if not (np.isfinite(w.mass) and w.mass > 0):
                        raise ValueError(f"wall {w.name}: a free DOF needs a positive mass")
                    self.invm[i, d] = 1.0 / w.mass
                elif w.control[d] == IMPOSED:
                    self.v[i, d] = w.velocity[d]
                elif w.control[d] != FIXED:
                    raise ValueError(f"wall {w.name}: unknown control {w.control[d]!r}")
        if walls and any(w.control[2] != FIXED for w in walls):
            raise ValueError("walls do not rotate: their θ must be fixed")
        self.mutab = friction.table()
        self.friction = friction
        self.gravity = g
        self.drive = drive or Drive()
        self.par = np.zeros(NPAR)
        self.par[P_H] = params.dt
        self.par[P_THETA] = params.theta
        self.par[P_TOL] = params.tol
        self.par[P_MAXIT] = params.max_iter
        self.par[P_MINIT] = params.min_iter
        self.par[P_ETOL] = params.error_tol
        self.par[P_RTOL] = params.res_tol
        self.par[P_RELAX] = params.relax
        self.par[P_ANDERSON] = params.anderson
        self.par[P_CHEB] = params.chebyshev
        self.par[P_MARGIN] = params.margin
        self.par[P_BETA] = params.beta
        self.par[P_SLOP] = params.slop
        self.par[P_ORDER] = NLGS_ORDERS.index(params.nlgs_order)
        self.par[P_STRIPS] = params.nlgs_strips
        self.par[P_THREADS] = 1
        self.par[P_T] = t0
        self.set_drive(self.drive)
        self.qm = np.zeros_like(self.q)
        self.vworld = np.zeros_like(self.vbody)
        self._alloc(max(64, 8 * nb))
        self.react = np.zeros((nb, 2))
        self.stats = np.zeros(NSTAT)
        self.nc = 0
        self.steps = 0
        self.unconverged_steps = 0
        # the thread count chosen by timing (threads.py) when numba allows more than one: the
        # bits do not depend on it; off for measurements of a fixed count (vibro bench)
        self.adapt_threads = True
        self.thread_guard = None

    # -- set-up -----------------------------------------------------------------------------
    def _alloc(self, cap):
        old = getattr(self, "cint", None)
        self.cint = np.zeros((cap, 4), np.int64)
        self.cflt = np.zeros((cap, NCF))
        wkeys = np.zeros(cap, np.int64)
        wr = np.zeros((cap, 2))
        if old is not None:   # keep the warm-start memory
            n = int(self.wcount[0])
            wkeys[:n] = self.wkeys[:n]
            wr[:n] = self.wr[:n]
        else:
            self.wcount = np.zeros(1, np.int64)
        self.wkeys, self.wr = wkeys, wr

    def set_drive(self, drive: Drive):
        self.drive = drive
        self.par[P_DRIVEN] = drive.body
        self.par[P_FMEAN] = 0.5 * (drive.fmax + drive.fmin)
        self.par[P_FAMP] = 0.5 * (drive.fmax - drive.fmin)
        self.par[P_OMEGA] = 2 * np.pi * drive.nu

    def set_wall_control(self, name, dof, control, velocity=0.0, mass=None):
        """Change one translational degree of freedom (0 = x, 1 = y) of a wall: FIXED, IMPOSED
        (with velocity) or FREE."""
        if dof not in (0, 1):
            raise ValueError("walls do not rotate: only x (0) and y (1) can be controlled")
        i = self.wall_index[name]
        if control == FREE:
            m = self.mass[i] if mass is None else mass
            self.mass[i] = m
            self.invm[i, dof] = 1.0 / m
        else:
            self.invm[i, dof] = 0.0
            self.v[i, dof] = velocity if control == IMPOSED else 0.0

    def set_gravity(self, gravity):
        self.gravity = np.asarray(gravity, float)
        self.fext[: self.n_grains, :2] = self.mass[: self.n_grains, None] * self.gravity

    # -- stepping ---------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return float(self.par[P_T])

    @property
    def dt(self) -> float:
        return float(self.par[P_H])

    def step(self) -> np.ndarray:
        """Advance one time step; returns the statistics array (layout.ST_*)."""
        # numba's thread count, read at every step (numba.set_num_threads may change it; no bits
        # depend on it); with adapt_threads and more than one, the thread guard (threads.py)
        # picks 1 or all of them, starting over when the caller's count changes; a paper-size
        # run in the sequential order never starts the threads
        step = self._step
        guard = None
        if self.backend == "numba" and (self.params.nlgs_order != "sequential"
                                        or self.n_grains >= DETECT_PAR_MIN):
            allowed = numba.get_num_threads()          # the caller's setting, given back below
            if self.adapt_threads and allowed > 1:
                if self.thread_guard is None or self.thread_guard.allowed != allowed:
                    self.thread_guard = ThreadGuard(allowed)   # a new setting: a new guard
                guard = self.thread_guard
                numba.set_num_threads(guard.count())       # 1 or allowed
            self.par[P_THREADS] = numba.get_num_threads()
            step = kernels.step_threaded
        try:
            while True:
                nc = step(self.q, self.v, self.invm, self.fext, self.kind, self.mat, self.voff,
                          self.vbody, self.radius, self.wnorm, self.mutab, self.par, self.qm,
                          self.vworld, self.cint, self.cflt, self.wkeys, self.wr, self.wcount,
                          self.react, self.stats)
                if nc >= 0:
                    break
                self._alloc(2 * max(-nc, self.cint.shape[0]))   # contacts did not fit: retry
        finally:
            if guard is not None:
                numba.set_num_threads(allowed)
        self.nc = nc
        if guard is not None:
            guard.done(self.stats[ST_NC] * self.stats[ST_ITER])
        self.steps += 1
        if self.stats[ST_CONV] == 0.0:
            self.unconverged_steps += 1
        return self.stats

    # -- warm-start memory ------------------------------------------------------------------
    def impulse_memory(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the impulses kept for the next step's warm start: keys (n,) sorted, as
        layout.contact_key, and r (n, 2) = (r_n, r_t) [N·s]."""
        n = int(self.wcount[0])
        order = np.argsort(self.wkeys[:n], kind="stable")   # the step keeps them in contact order
        return self.wkeys[:n][order], self.wr[:n][order]

    def set_impulse_memory(self, keys, r):
        """Replace the warm-start memory (keys as layout.contact_key, any order; r (n, 2))."""
        keys = np.asarray(keys, np.int64)
        order = np.argsort(keys)
        n = len(keys)
        if n > self.cint.shape[0]:
            self._alloc(n)
        self.wkeys[:n] = keys[order]
        self.wr[:n] = np.asarray(r, float).reshape(n, 2)[order]
        self.wcount[0] = n

    # -- views ------------------------------------------------------------------------------
    def contacts(self) -> dict:
        """The current contacts as named arrays (copies)."""
        from . import layout as L
        n = self.nc
        ci, cf = self.cint[:n], self.cflt[:n]
        return {"a": ci[:, L.A].copy(), "b": ci[:, L.B].copy(), "fid": ci[:, L.FID].copy(),
                "status": ci[:, L.STATUS].copy(), "nx": cf[:, L.NX].copy(),
                "ny": cf[:, L.NY].copy(), "gap": cf[:, L.GAP].copy(), "px": cf[:, L.PX].copy(),
                "py": cf[:, L.PY].copy(), "mu": cf[:, L.MU].copy(), "rn": cf[:, L.RN].copy(),
                "rt": cf[:, L.RT].copy(), "un": cf[:, L.UN].copy(), "ut": cf[:, L.UT].copy()}

    def grain_speed(self) -> np.ndarray:
        """Speed of every grain's centre of mass (m/s)."""
        return np.hypot(self.v[: self.n_grains, 0], self.v[: self.n_grains, 1])

    def wall_force(self, name) -> np.ndarray:
        """Mean contact force (x, y) on a wall over the last step [N]."""
        return self.react[self.wall_index[name]] / self.dt

    def world_vertices(self, i) -> np.ndarray:
        c, s = math.cos(self.q[i, 2]), math.sin(self.q[i, 2])   # libm, no BLAS: same bits on any CPU
        vb = self.vbody[self.voff[i]: self.voff[i + 1]]
        return np.column_stack([self.q[i, 0] + c * vb[:, 0] - s * vb[:, 1],
                                self.q[i, 1] + s * vb[:, 0] + c * vb[:, 1]])
