"""A step's local frictional contact problem as an FCLIB HDF5 file, and its reader.

FCLIB (https://github.com/FrictionalContactLibrary/fclib, src/fclib.h: write_matrix,
write_local_vectors, write_problem_info, write_solution) stores a local problem u = W r + q,
C*_μ ∋ û ⊥ r ∈ C_μ (û the De Saxcé modified velocity) as

    /fclib_local/spacedim          int32 (1,)           2 here
    /fclib_local/W/{m,n,nz,nzmax}  int32 (1,) each      nz = −1: compressed columns (CSC),
    /fclib_local/W/p               int32 (n+1,)         column pointers
    /fclib_local/W/i               int32 (nzmax,)       row indices
    /fclib_local/W/x               float64 (nzmax,)     values
    /fclib_local/vectors/q         float64 (2nc,)       per contact: normal, then tangential
    /fclib_local/vectors/mu        float64 (nc,)
    /fclib_local/info/{title,description,math_info}   scalar NUL-terminated ASCII strings
    /solution/u, /solution/r       float64 (2nc,)       (v and l belong to global problems)

(nz ≥ 0 would mean nz triplets, p holding row and i column indices; −2 compressed rows.) W is
symmetric, so its CSC arrays are also its CSR arrays. FCLIB's own `fclib_create_int_attributes_in_info`
puts integers as attributes of the info group; we add there run (the run's key, the run
folder's name), t [s] and step, with incore's error and sweeps, and in a group `/vibro` (not
FCLIB's; its readers ignore it) what identifies the contacts: bodies a, b (a is the wall of a
grain–wall contact), incore's status (0 open, 1 stick, 2 slide), n_grains and the wall names.

Files are written to a temporary sibling and renamed (as rundir.atomic_write): never half-written.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.sparse as sp

from .rundir import atomic_path

TITLE = "vibro: rigid polygons in a box with a driven wall, one Moreau-Jean step"
DESCRIPTION = (
    "Local 2D frictional contact problem of one time step of vibro's incore solver (nonsmooth "
    "contact dynamics, Moreau-Jean theta-method, theta = {theta}, h = {dt} s, nonlinear Gauss-"
    "Seidel on the exact Signorini-Coulomb law): {n_grains} rigid convex polygons (per metre of "
    "thickness, 2700 kg/m3, pentagons to heptagons of 2.5 to 5 cm) in a box under gravity, the right wall D free in "
    "x and pushed by f(t) = (fmax+fmin)/2 - (fmax-fmin)/2 sin(2 pi nu t) (nu = {nu} Hz, fmax = "
    "{fmax} N, fmin = {fmin} N), the other walls fixed; dense packings, jammed (wall at rest) or "
    "unjamming (wall moving out), or an impact (the first steps). Units SI: r is the contact "
    "impulse over the step (N s), u the relative velocity at the end of the step (m/s), W = H "
    "M^-1 H^T (1/kg), mu the Coulomb coefficients (0.4 grain-grain and grain-floor/lid, 0 on the "
    "vertical walls). Per contact the normal component comes first, then the tangential one, "
    "t = (-n_y, n_x) for the normal n from body a to body b. q = H^T v_free + (s(g)/(theta h), 0) "
    "holds the free velocity (the velocity without contact impulses, under gravity and the drive) "
    "and, in the normal component, the gap term: s(g) = g for an open gap g > 0 (a speculative "
    "contact, detected up to 1 mm), 0 for an overlap below the slop {slop} m, beta (g + slop) "
    "beyond it (beta = {beta}). /solution is incore's answer (its error is info/error, the natural "
    "map residual ||r - proj_K(r - w~)|| / (||q|| + 1)). Contacts: /vibro/a, /vibro/b (bodies >= "
    "n_grains are walls, named in /vibro/walls; a is the wall of a grain-wall contact).")
MATH_INFO = (
    "W symmetric positive semi-definite; singular when the packing is hyperstatic (more contact "
    "unknowns than the grains' degrees of freedom): a jammed packing's impulses r need not be "
    "unique. Friction coefficient 0 on the contacts with the vertical walls. Solutions exist "
    "(the free velocity of the walls' fixed dofs is zero); uniqueness is not known.")


def _group(parent, name):
    """A group without modification times (HDF5 stamps groups by default), so the same problem
    gives the same bytes whenever it is written."""
    import h5py
    gcpl = h5py.h5p.create(h5py.h5p.GROUP_CREATE)
    gcpl.set_obj_track_times(False)
    h5py.h5g.create(parent.id, name.encode(), gcpl=gcpl)
    return parent[name]


def _data(group, name, data):
    group.create_dataset(name, data=data, track_times=False)


def _string(group, name, text):
    """A scalar fixed-length NUL-terminated ASCII string, as H5LTmake_dataset_string writes."""
    import h5py
    data = text.encode("ascii")
    tid = h5py.h5t.C_S1.copy()
    tid.set_size(len(data) + 1)
    tid.set_strpad(h5py.h5t.STR_NULLTERM)
    sid = h5py.h5s.create(h5py.h5s.SCALAR)
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_obj_track_times(False)
    did = h5py.h5d.create(group.id, name.encode(), tid, sid, dcpl=dcpl)
    did.write(h5py.h5s.ALL, h5py.h5s.ALL, np.array(data, dtype=f"S{len(data) + 1}"))
    did.close()


def _int(group, name, value):
    _data(group, name, np.array([value], np.int32))


def write_matrix(group, W):
    """FCLIB's write_matrix for a compressed-column matrix (nz = −1)."""
    W = sp.csc_matrix(W)
    W.sort_indices()
    m, n = W.shape
    for name, val in (("nzmax", W.nnz), ("m", m), ("n", n), ("nz", -1)):
        _int(group, name, val)
    _data(group, "p", W.indptr.astype(np.int32))
    _data(group, "i", W.indices.astype(np.int32))
    _data(group, "x", np.asarray(W.data, np.float64))


def read_matrix(group) -> sp.spmatrix:
    """A matrix group in any of FCLIB's three forms, as scipy.sparse (CSC, CSR or COO)."""
    m, n, nz, nzmax = (int(group[k][0]) for k in ("m", "n", "nz", "nzmax"))
    p, i, x = group["p"][()], group["i"][()], group["x"][()]
    if nz >= 0:
        return sp.coo_matrix((x[:nz], (p[:nz], i[:nz])), shape=(m, n))
    if nz == -1:
        return sp.csc_matrix((x[:nzmax], i[:nzmax], p), shape=(m, n))
    if nz == -2:
        return sp.csr_matrix((x[:nzmax], i[:nzmax], p), shape=(m, n))
    raise ValueError(f"unknown FCLIB matrix type nz = {nz}")


def atomic_h5(path: Path, fill):
    """Write an HDF5 file atomically (rundir.atomic_path): fill(f) on the open h5py.File."""
    import h5py

    def make(tmp):
        with h5py.File(tmp, "w", libver="earliest", track_order=False) as f:
            fill(f)
    atomic_path(path, make)


def write_problem(path, prob, info: dict, run=None, wall_names=()):
    """Write a mechanics.problem.LocalProblem and incore's answer as an FCLIB local problem.

    info: attributes of /fclib_local/info (run, t, step, error, iterations, ...); run: the
    RunParams whose values fill the description."""
    values = dict(theta="?", dt="?", nu="?", fmax="?", fmin="?", slop="?", beta="?",
                  n_grains=prob.n_grains)
    if run is not None:
        values.update({k: getattr(run, k) for k in ("theta", "dt", "nu", "fmax", "fmin", "slop",
                                                      "beta")})

    def fill(f):
        loc = _group(f, "fclib_local")
        _int(loc, "spacedim", 2)
        write_matrix(_group(loc, "W"), prob.W)
        vec = _group(loc, "vectors")
        _data(vec, "q", np.asarray(prob.q, np.float64))
        _data(vec, "mu", np.asarray(prob.mu, np.float64))
        inf = _group(loc, "info")
        _string(inf, "title", TITLE)
        _string(inf, "description", DESCRIPTION.format(**values))
        _string(inf, "math_info", MATH_INFO)
        for k, v in info.items():
            if isinstance(v, str):
                inf.attrs.create(k, np.bytes_(v.encode("ascii")))
            elif isinstance(v, (bool, int, np.integer)):
                inf.attrs.create(k, np.int32(v))
            else:
                inf.attrs.create(k, np.float64(v))
        sol = _group(f, "solution")
        _data(sol, "u", np.asarray(prob.u, np.float64))
        _data(sol, "r", np.asarray(prob.r, np.float64))
        vib = _group(f, "vibro")
        _data(vib, "a", np.asarray(prob.a, np.int32))
        _data(vib, "b", np.asarray(prob.b, np.int32))
        _data(vib, "status", np.asarray(prob.status, np.int32))
        _int(vib, "n_grains", prob.n_grains)
        _data(vib, "walls", np.array([w.encode("ascii") for w in wall_names], dtype="S16"))
    atomic_h5(path, fill)


def _text(ds) -> str:
    return ds[()].decode("ascii").rstrip("\0")


def read_problem(path) -> dict:
    """An FCLIB local problem file: {W (scipy.sparse), q, mu, r, u, info} (r, u None when there
    is no /solution), info holding title, description, math_info and the group's attributes;
    `contacts` holds /vibro's arrays when present."""
    import h5py
    with h5py.File(path, "r") as f:
        loc = f["fclib_local"]
        spacedim = int(loc["spacedim"][0])
        if spacedim != 2:
            raise ValueError(f"{path}: spacedim {spacedim}, this reader is for 2D problems")
        W = read_matrix(loc["W"])
        q, mu = loc["vectors/q"][()], loc["vectors/mu"][()]
        info = {}
        if "info" in loc:
            g = loc["info"]
            info = {k: _text(g[k]) for k in ("title", "description", "math_info") if k in g}
            for k, v in g.attrs.items():
                info[k] = v.decode("ascii") if isinstance(v, bytes) else v.item()
        sol = f.get("solution")
        r = sol["r"][()] if sol is not None and "r" in sol else None
        u = sol["u"][()] if sol is not None and "u" in sol else None
        contacts = {}
        if "vibro" in f:
            contacts = {k: f["vibro"][k][()] for k in ("a", "b", "status")}
            contacts["n_grains"] = int(f["vibro/n_grains"][0])
            contacts["walls"] = [w.decode("ascii") for w in f["vibro/walls"][()]]
    return {"W": W, "q": q, "mu": mu, "r": r, "u": u, "info": info, "contacts": contacts}


# ----------------------------------------------------------------------------- in a run
FOLDER = "fclib"


def due(t0: float, t1: float, every: float, h: float) -> bool:
    """Is the step from t0 to t1 the first at or after a multiple k·every (k = 0, 1, …) of the
    simulated time? (Its end t1 reaches k·every, up to 1e-6 h of round-off.) A function of the
    step's times only, so a resumed run writes the same steps as an uninterrupted one."""
    eps = 1e-6 * h
    return t0 < eps or np.floor((t1 + eps) / every) > np.floor((t0 + eps) / every)


def step_path(folder, step: int) -> Path:
    return Path(folder) / f"step_{step:07d}.hdf5"


def write_step(folder, sim, run=None, key: str = "") -> Path:
    """RUN_DIR/fclib/step_NNNNNNN.hdf5 of the step `sim` has just made (NNNNNNN = sim.steps)."""
    from ..mechanics.layout import (ST_CONV, ST_ERROR, ST_ITER, ST_MDVOR, ST_QDV, ST_QDVR, ST_RES,
                                    ST_RES_MAX)
    from ..mechanics.problem import local_problem
    folder = Path(folder)
    folder.mkdir(exist_ok=True)
    st = sim.stats
    info = {"run": key, "t": sim.t, "t_start": sim.t - sim.dt, "step": sim.steps,
            "n_contacts": sim.nc, "error": float(st[ST_ERROR]), "iterations": int(st[ST_ITER]),
            "converged": int(st[ST_CONV]),
            "residual": float(max(st[ST_QDV], st[ST_QDVR], st[ST_MDVOR])),
            "res": float(st[ST_RES]), "res_max": float(st[ST_RES_MAX])}
    path = step_path(folder, sim.steps)
    write_problem(path, local_problem(sim), info, run, [w.name for w in sim.walls])
    return path


def remove_leftovers(folder):
    """Temporary files of write_problem that a killed run left in `folder`."""
    for p in Path(folder).glob(".step_*.hdf5.*.tmp"):
        p.unlink()
