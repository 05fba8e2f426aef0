"""The sample file (sample.json): a prepared packing, its format, validation and loading.

Per grain its body-frame vertices (CCW), centroid position, angle, mass and moment of inertia;
the four walls; the box; the control volume of φ; and the contact impulses of the settled packing
(`impulses`), so that a run starts warm from the force network it was prepared with.
"""
from __future__ import annotations

import json
import math

import numpy as np

from ..mechanics.layout import contact_key, split_key
from ..mechanics.system import MAT_HWALL, MAT_VWALL, Simulation

SAMPLE_FORMAT = "vibro-sample-1"
WALL_MATERIALS = {"hwall": MAT_HWALL, "vwall": MAT_VWALL}


class SampleError(ValueError):
    """A sample file that cannot be used (missing, malformed, inconsistent)."""


def impulses_record(sim: Simulation) -> dict:
    """The packing's force network at the end of preparation: contact impulses (N·s over one
    step) by body pair and feature id, so that a run starts warm from the settled state."""
    keys, r = sim.impulse_memory()
    a, b, fid = split_key(keys, sim.q.shape[0])
    return {"a": a.tolist(), "b": b.tolist(), "fid": fid.tolist(),
            "rn": r[:, 0].tolist(), "rt": r[:, 1].tolist(), "dt": sim.dt}


def load_impulses(sim: Simulation, rec: dict):
    """Warm-start memory from impulses_record (rescaled to this time step)."""
    keys = contact_key(np.asarray(rec["a"], np.int64), np.asarray(rec["b"], np.int64),
                       np.asarray(rec["fid"], np.int64), sim.q.shape[0])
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
    _need(cv["xmin"] < cv["xmax"] and cv["ymin"] < cv["ymax"], "sample: the control volume is empty")
    return s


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
