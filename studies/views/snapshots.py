"""Reading a run's snapshots: grain states and contact forces at chosen instants, for any engine.

Pure reading with json and numpy (no solver import): a run directory written by incore or by the
YADE scripts has the same files (../shared/DESIGN.md), so everything built on `Frames` works on
both.

`snapshots.npz` (S snapshots, N grains, C contacts in all):

    t               (S,)      s, time since the drive started
    q, v            (S, N, 3) grain x, y [m], θ [rad]; vx, vy [m/s], ω [rad/s]
    wall_x          (S,)      m, absolute x of wall D's (the right wall's) inner face
    contact_offset  (S+1,)    CSR: snapshot i's contacts are [offset[i], offset[i+1])
    a, b            (C,)      body indices, 0..N−1 grains, N+k the k-th wall of sample["walls"];
                              when one body is a wall it is `a`
    px, py          (C,)      m, contact point
    nx, ny          (C,)      unit normal from a to b; the tangent is t = (−ny, nx)
    fn, ft          (C,)      N, normal and tangential force over the step (per metre of thickness)
    status          (C,)      0 open, 1 stick, 2 slide

`sample.json` gives the grains' body-frame polygons (CCW, centred on the centroid), their
positions at the start of the drive, and the walls (name, point on the face, inward normal).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np

# The paper's grain diameters (circumscribed circle) [m]; the same as
# incore.geometry.PAPER_DIAMETERS (a test checks it), repeated so that reading needs no solver.
DIAMETERS = (0.025, 0.0375, 0.05)
STATUS_NAMES = ("open", "stick", "slide")
CONTACT_KEYS = ("a", "b", "px", "py", "nx", "ny", "fn", "ft", "status")
NPZ_KEYS = ("t", "q", "v", "wall_x", "contact_offset") + CONTACT_KEYS
WALL_NAMES = ("floor", "left", "right", "lid")


class SnapshotError(ValueError):
    """A run directory whose snapshots cannot be read (missing, damaged, inconsistent)."""


class OutputError(ValueError):
    """An output (picture, animation, VTK series) that cannot be written as asked."""


@dataclass(frozen=True)
class Frames:
    """The snapshots of one run.

    t (S,), q (S, N, 3), v (S, N, 3), wall_x (S,): as in snapshots.npz.
    polygons: N body-frame vertex arrays (k, 2), CCW, centroid at the origin [m].
    q0 (N, 3): grain positions at the start of the drive (sample.json) [m, m, rad].
    diameter (N,): circumscribed diameter [m]; size_class (N,): index into `classes` (nearest
    in ratio), classes the class diameters [m].
    walls: sample["walls"] (name, point, normal, material); box: sample["box"] (width, height).
    """
    run_dir: Path
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    wall_x: np.ndarray
    polygons: tuple
    q0: np.ndarray
    diameter: np.ndarray
    size_class: np.ndarray
    classes: tuple
    walls: tuple
    box: dict
    _offset: np.ndarray
    _contacts: dict

    @property
    def n_grains(self) -> int:
        return self.q.shape[1]

    def __len__(self) -> int:
        return len(self.t)

    def contacts(self, i: int) -> dict:
        """Snapshot i's contacts (grain–grain and grain–wall) as arrays keyed as in the npz
        (a, b, px, py, nx, ny, fn, ft, status) plus `wall` (bool: a is a wall)."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"snapshot {i} out of range (0..{len(self) - 1})")
        i %= len(self)
        lo, hi = self._offset[i], self._offset[i + 1]
        c = {k: v[lo:hi] for k, v in self._contacts.items()}
        c["wall"] = c["a"] >= self.n_grains
        return c

    def wall_points(self, i: int) -> dict:
        """name -> (point on the face, inward unit normal) of every wall at snapshot i: as in
        sample.json, with wall D (right) at x = wall_x[i]."""
        out = {}
        for w in self.walls:
            p = np.asarray(w["point"], float).copy()
            n = np.asarray(w["normal"], float)
            if w["name"] == "right":
                p[0] = self.wall_x[i]
            out[w["name"]] = (p, n / np.linalg.norm(n))
        return out


def _fail(msg):
    raise SnapshotError(msg)


def circumscribed_diameter(verts: np.ndarray) -> float:
    """Diameter of the smallest circle holding the polygon [m] (exact, by enumeration of the
    circles through two or three vertices; a polygon has at most 8 here).

    incore.geometry puts a grain's vertices on a circle of the class diameter with every angular
    gap below π, so that circle is the smallest enclosing one. Twice the largest vertex radius
    about the centroid is not: the centroid is off the circle's centre (up to ~15 % too large)."""
    return float(circumscribed_diameters([verts])[0])


def circumscribed_diameters(polygons) -> np.ndarray:
    """circumscribed_diameter of every polygon, (N,) [m]: the polygons of one vertex count at
    once, as arrays (9,500 grains in 0.1 s rather than 13 s one by one)."""
    polys = [np.asarray(p, float) for p in polygons]
    out = np.empty(len(polys))
    counts = np.array([len(p) for p in polys])
    for k in np.unique(counts):
        sel = np.flatnonzero(counts == k)
        p = np.stack([polys[j] for j in sel])                         # (G, k, 2)
        i, j = np.array(list(combinations(range(k), 2))).T
        centres = [0.5 * (p[:, i] + p[:, j])]
        radii = [0.5 * np.sqrt(((p[:, i] - p[:, j]) ** 2).sum(-1))]
        if k >= 3:
            ia, ib, ic = np.array(list(combinations(range(k), 3))).T
            (ax, ay), (bx, by), (cx, cy) = (np.moveaxis(p[:, m], -1, 0) for m in (ia, ib, ic))
            d = 2.0 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
            ok = np.abs(d) >= 1e-300
            d = np.where(ok, d, 1.0)
            sa, sb, sc = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
            o = np.stack([sa * (by - cy) + sb * (cy - ay) + sc * (ay - by),
                          sa * (cx - bx) + sb * (ax - cx) + sc * (bx - ax)], axis=-1) / d[..., None]
            centres.append(o)
            radii.append(np.where(ok, np.sqrt(((p[:, ia] - o) ** 2).sum(-1)), np.inf))
        o, r = np.concatenate(centres, axis=1), np.concatenate(radii, axis=1)   # (G, C, .)
        dist = np.sqrt(((p[:, None, :, :] - o[:, :, None, :]) ** 2).sum(-1))    # (G, C, k)
        inside = np.all(dist <= (r * (1 + 1e-9) + 1e-15)[..., None], axis=-1)
        out[sel] = 2.0 * np.where(inside, r, np.inf).min(axis=1)
    return out


def size_classes(diameter: np.ndarray, classes=DIAMETERS) -> np.ndarray:
    """Index of the nearest class diameter in ratio (|log d/d_k| smallest), (N,) int."""
    d = np.asarray(diameter, float)
    return np.argmin(np.abs(np.log(d[:, None] / np.asarray(classes)[None, :])), axis=1)


def _read_sample(path: Path) -> dict:
    try:
        s = json.loads(path.read_text())
    except FileNotFoundError:
        _fail(f"{path.parent} has no sample.json: not a run directory")
    except (json.JSONDecodeError, UnicodeDecodeError):
        _fail(f"{path} is not valid JSON")
    if not isinstance(s, dict) or not isinstance(s.get("grains"), list) or not s["grains"]:
        _fail(f"{path} holds no grains")
    if not isinstance(s.get("walls"), list) or not isinstance(s.get("box"), dict):
        _fail(f"{path} holds no walls or box")
    names = sorted(w.get("name") for w in s["walls"] if isinstance(w, dict))
    if names != sorted(WALL_NAMES):
        _fail(f"{path}: walls must be {', '.join(WALL_NAMES)}")
    return s


def load_frames(run_dir) -> Frames:
    """Read RUN_DIR/sample.json and RUN_DIR/snapshots.npz; SnapshotError with one message if
    the folder is missing, holds no snapshots, or its arrays disagree in shape."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        _fail(f"run directory not found: {run_dir}")
    sample = _read_sample(run_dir / "sample.json")
    npz = run_dir / "snapshots.npz"
    if not npz.exists():
        _fail(f"{run_dir} has no snapshots.npz (an unfinished run?)")
    try:
        with np.load(npz, allow_pickle=False) as z:
            missing = [k for k in NPZ_KEYS if k not in z.files]
            if missing:
                _fail(f"{npz} lacks {', '.join(missing)}")
            arr = {k: np.asarray(z[k]) for k in NPZ_KEYS}
    except SnapshotError:
        raise
    except Exception as e:   # zip/pickle/format errors of a damaged file
        _fail(f"{npz} cannot be read ({type(e).__name__}: {e})")
    try:
        polys = tuple(np.asarray(g["vertices"], float) for g in sample["grains"])
        q0 = np.array([[g["x"], g["y"], g["theta"]] for g in sample["grains"]], float)
    except (KeyError, TypeError, ValueError):
        _fail(f"{run_dir / 'sample.json'}: every grain needs vertices, x, y, theta")
    n = len(polys)
    t, q, v, wall_x, off = (arr[k] for k in ("t", "q", "v", "wall_x", "contact_offset"))
    s = len(t)
    if s == 0 or t.ndim != 1:
        _fail(f"{npz} holds no snapshots")
    if q.shape != (s, n, 3) or v.shape != (s, n, 3):
        _fail(f"{npz}: q and v must have shape ({s}, {n}, 3) for {n} grains, got {q.shape}, {v.shape}")
    if wall_x.shape != (s,):
        _fail(f"{npz}: wall_x must have shape ({s},), got {wall_x.shape}")
    nc = len(arr["a"])
    if (off.shape != (s + 1,) or off[0] != 0 or off[-1] != nc or np.any(np.diff(off) < 0)):
        _fail(f"{npz}: contact_offset must rise from 0 to {nc} over {s + 1} entries")
    for k in CONTACT_KEYS:
        if arr[k].shape != (nc,):
            _fail(f"{npz}: contact array {k} must have shape ({nc},), got {arr[k].shape}")
    nb = n + len(sample["walls"])
    if nc and (arr["a"].min() < 0 or arr["b"].min() < 0 or max(arr["a"].max(), arr["b"].max()) >= nb):
        _fail(f"{npz}: contact body indices must lie in 0..{nb - 1}")
    if nc and arr["b"].max() >= n:
        _fail(f"{npz}: a contact with a wall must have the wall as body a (b < {n})")
    if nc and not np.isin(arr["status"], (0, 1, 2)).all():
        _fail(f"{npz}: contact status must be 0 (open), 1 (stick) or 2 (slide)")
    if np.any(np.diff(t) <= 0):
        _fail(f"{npz}: snapshot times must increase")
    diam = circumscribed_diameters(polys)
    contacts = {k: arr[k] for k in CONTACT_KEYS}
    return Frames(run_dir=run_dir, t=t.astype(float), q=q.astype(float), v=v.astype(float),
                  wall_x=wall_x.astype(float), polygons=polys, q0=q0, diameter=diam,
                  size_class=size_classes(diam), classes=DIAMETERS,
                  walls=tuple(sample["walls"]), box=dict(sample["box"]),
                  _offset=off.astype(np.int64), _contacts=contacts)


def nearest(frames: Frames, t: float) -> int:
    """Index of the snapshot nearest to time t [s] (the earlier one on a tie)."""
    return int(np.argmin(np.abs(frames.t - float(t))))


def check_time(frames: Frames, t: float) -> int:
    """nearest(frames, t), or SnapshotError if t lies outside the recorded snapshots by more
    than half the largest interval between two of them."""
    tt = frames.t
    slack = 0.5 * float(np.diff(tt).max()) if len(tt) > 1 else 1e-9
    if not np.isfinite(t) or t < tt[0] - slack or t > tt[-1] + slack:
        _fail(f"t = {t:g} s lies outside the run's snapshots ({tt[0]:g} to {tt[-1]:g} s)")
    return nearest(frames, t)


def world_vertices(frames: Frames, i: int) -> np.ndarray:
    """Every grain's vertices at snapshot i in the world frame, concatenated in grain order:
    (sum of the vertex counts, 2) [m]; grain g's are rows vertex_offsets(frames)[g:g + 2].
    x_world = q[:2] + R(θ) x_body, i.e. q[:2] + vb @ [[c, s], [−s, c]]."""
    body, owner, _ = _body_vertices(frames)
    x, y, th = frames.q[i, owner].T
    c, s = np.cos(th), np.sin(th)
    return np.column_stack([x + body[:, 0] * c - body[:, 1] * s,
                            y + body[:, 0] * s + body[:, 1] * c])


def vertex_offsets(frames: Frames) -> np.ndarray:
    """(N + 1,) start of each grain's vertices in world_vertices, and their total last."""
    return _body_vertices(frames)[2]


def _body_vertices(frames: Frames):
    cache = frames.__dict__.setdefault("_body_cache", {})   # Frames is frozen: its own dict
    if not cache:
        counts = np.array([len(p) for p in frames.polygons])
        cache["v"] = (np.concatenate(frames.polygons), np.repeat(np.arange(len(counts)), counts),
                      np.concatenate([[0], np.cumsum(counts)]))
    return cache["v"]


def world_polygons(frames: Frames, i: int) -> list:
    """Grain outlines at snapshot i in the world frame: N arrays (k, 2) [m], CCW (the rows of
    world_vertices, grain by grain)."""
    return np.split(world_vertices(frames, i), vertex_offsets(frames)[1:-1])


def displacement(frames: Frames, i: int) -> np.ndarray:
    """(N, 3) change of x, y [m] and θ [rad] since the start of the drive (sample.json)."""
    return frames.q[i] - frames.q0


def wall_polygons(frames: Frames, i: int, thickness: float = 0.02) -> dict:
    """name -> (4, 2) rectangle of each wall at snapshot i [m]: the band of `thickness` behind
    its face, long enough to close the corners of the box."""
    walls = frames.wall_points(i)
    x0, x1 = walls["left"][0][0], walls["right"][0][0]
    y0, y1 = walls["floor"][0][1], walls["lid"][0][1]
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    out = {}
    for name, (p, n) in walls.items():
        tan = np.array([-n[1], n[0]])
        s = (corners - p) @ tan
        lo, hi = s.min() - thickness, s.max() + thickness
        a, b = p + lo * tan, p + hi * tan
        out[name] = np.array([a, b, b - thickness * n, a - thickness * n])
    return out


def load_series(run_dir) -> dict:
    """Columns t, x, f, f_g of RUN_DIR/timeseries.csv as float arrays (SnapshotError if absent)."""
    path = Path(run_dir) / "timeseries.csv"
    try:
        with open(path) as fh:
            header = fh.readline().strip().split(",")
            data = np.loadtxt(fh, delimiter=",", ndmin=2)
    except FileNotFoundError:
        _fail(f"{Path(run_dir)} has no timeseries.csv")
    except ValueError as e:
        _fail(f"{path} cannot be read ({e})")
    need = ("t", "x", "f", "f_g")
    if any(k not in header for k in need) or data.shape[1] != len(header) or len(data) == 0:
        _fail(f"{path} needs the columns {', '.join(need)} and at least one row")
    return {k: data[:, header.index(k)] for k in need}
