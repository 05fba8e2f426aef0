"""The sample file (sample.json): a prepared packing, its format, validation and loading.

Per grain its body-frame vertices (CCW), centroid position, angle, mass and moment of inertia;
the four walls; the box; the control volume of φ; and the contact impulses of the settled packing
(`impulses`), so that a run starts warm from the force network it was prepared with.
"""
from __future__ import annotations

import json
import math

import numpy as np

from ..mechanics.layout import GRAIN, contact_key, split_key
from ..mechanics.system import MAT_HWALL, MAT_VWALL, Simulation

SAMPLE_FORMAT = "vibro-sample-1"
WALL_MATERIALS = {"hwall": MAT_HWALL, "vwall": MAT_VWALL}


class SampleError(ValueError):
    """A sample file that cannot be used (missing, malformed, inconsistent)."""


# The feature ids of polygon–polygon contacts in `impulses` (detect.collide_polygons):
# "edge-vertex" = reference edge·8 + incident vertex. A record without "features" was written
# with the earlier ids, (reference edge·8 + incident edge)·2 + clip end; load_impulses converts
# them, so packings prepared before still start warm.
FEATURES = "edge-vertex"


def impulses_record(sim: Simulation) -> dict:
    """The packing's force network at the end of preparation: contact impulses (N·s over one
    step) by body pair and feature id, so that a run starts warm from the settled state."""
    keys, r = sim.impulse_memory()
    a, b, fid = split_key(keys, sim.q.shape[0])
    return {"a": a.tolist(), "b": b.tolist(), "fid": fid.tolist(),
            "rn": r[:, 0].tolist(), "rt": r[:, 1].tolist(), "dt": sim.dt, "features": FEATURES}


def edge_vertex_fids(a, b, fid, kind, voff):
    """Earlier polygon–polygon feature ids, (ref edge·8 + incident edge e)·2 + end, as today's
    ref edge·8 + incident vertex: the lower clip end (0) comes from e's second vertex, the upper
    (1) from its first; B is the incident polygon. Wall contacts (A a wall) are unchanged."""
    fid = fid.copy()
    poly = kind[a] == GRAIN
    nv = (voff[b + 1] - voff[b])[poly]
    old = fid[poly]
    eref, einc, end = old // 16, (old // 2) % 8, old % 2
    fid[poly] = eref * 8 + np.where(end == 0, (einc + 1) % nv, einc)
    return fid


def load_impulses(sim: Simulation, rec: dict):
    """Warm-start memory from impulses_record (rescaled to this time step)."""
    a, b = np.asarray(rec["a"], np.int64), np.asarray(rec["b"], np.int64)
    fid = np.asarray(rec["fid"], np.int64)
    if rec.get("features") != FEATURES:
        fid = edge_vertex_fids(a, b, fid, sim.kind, sim.voff)
    keys = contact_key(a, b, fid, sim.q.shape[0])
    scale = sim.dt / float(rec.get("dt", sim.dt))
    sim.set_impulse_memory(keys, np.column_stack([rec["rn"], rec["rt"]]) * scale)


# --------------------------------------------------------------------------- validation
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
    _check_shapes(s["grains"])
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
    _need(cv["xmin"] < cv["xmax"] and cv["ymin"] < cv["ymax"], "sample: phi's control volume is empty "
          "(the packing's top is below 1.5 d_max: too few grains for the box)")
    try:
        width, height = float(s["box"]["width"]), float(s["box"].get("height", math.inf))
    except (TypeError, ValueError):
        raise SampleError("sample: box width and height must be numbers") from None
    for i, g in enumerate(s["grains"]):
        _need(0.0 < g["x"] < width and 0.0 < g["y"] < height,
              f"sample: grain {i} lies outside the box ({g['x']:.4g}, {g['y']:.4g}) m")
    return s


# Bounds of a grain that the solver can take (the packaged packings: area / d² 0.30-0.66,
# I / (m d²) 0.056-0.107, sizes within a factor 2.3, one density): a sliver, an inertia no body
# inside its circumscribed circle can have, a grain 20 times smaller than the largest, or a
# density ten times off the packing's median give a huge inverse mass or a contact the step
# cannot resolve.
MIN_AREA_OVER_D2 = 0.05
MIN_INERTIA_OVER_MD2 = 0.01        # I ≤ m (d/2)² for any body inside its circle of diameter d
MAX_SIZE_RATIO = 20.0
MAX_DENSITY_RATIO = 10.0


def _check_shapes(grains):
    """SampleError for a degenerate grain (MIN_AREA_OVER_D2 and the bounds beside it)."""
    d, area, dens = [], [], []
    for g in grains:
        v = np.asarray(g["vertices"], float)
        x, y = v[:, 0], v[:, 1]
        area.append(0.5 * (x * np.roll(y, -1) - np.roll(x, -1) * y).sum())
        d.append(2.0 * float(np.hypot(x, y).max()))      # body frame: centroid at 0
        dens.append(float(g["mass"]) / area[-1])
    d_max, rho = max(d), float(np.median(dens))
    for i, g in enumerate(grains):
        why = None
        if area[i] < MIN_AREA_OVER_D2 * d[i] ** 2:
            why = f"a sliver (area {area[i]:.3g} m² for a size of {d[i]:.3g} m)"
        elif d[i] < d_max / MAX_SIZE_RATIO:
            why = f"{d[i]:.3g} m across, more than {MAX_SIZE_RATIO:g} times below the largest ({d_max:.3g} m)"
        elif not 1.0 / MAX_DENSITY_RATIO <= dens[i] / rho <= MAX_DENSITY_RATIO:
            why = f"of density {dens[i]:.3g} kg/m³ (mass / area), the packing's median {rho:.3g}"
        elif not MIN_INERTIA_OVER_MD2 <= g["inertia"] / (g["mass"] * d[i] ** 2) <= 0.25 * (1 + 1e-9):
            why = f"of inertia {g['inertia']:.3g} kg·m², impossible for its mass and size"
        _need(why is None, f"sample: grain {i} is degenerate: {why}")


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
