"""Siconos on incore's FCLIB files: solve each local 2D problem with Siconos's fc2d solvers and
measure, with Siconos's own error function, incore's answer stored in the file.

    /usr/bin/python3 siconos_scripts/solve_fclib.py OUT.json FILE.hdf5 [FILE.hdf5 ...]
        [--tol 1e-12] [--max-iter 100000] [--solvers nsgs,lemke,enum]
        [--lemke-max-contacts 400] [--enum-max-contacts 8]

Runs under Debian's python3 with python3-siconos 4.4 (`apt-get install -y python3-siconos
python3-h5py`): it imports only the standard library, numpy, h5py and siconos. That Siconos
build has no FCLIB reader, so the file's arrays are read with h5py (FCLIB's layout: W in any of
its three forms, q, mu, /solution/r and u) and handed to sn.FrictionContactProblem(2, nc, W, q,
mu) as a dense W (the binding also takes scipy.sparse, but fc2d_driver accepts only dense or
sparse-block storage).

Solvers (fc2d_driver, from r = 0: in 4.4 it does not start from the r it is given, measured:
the same answer to the last digit from incore's r as from zero): NSGS
(SICONOS_FRICTION_2D_NSGS) to --tol (Siconos's error, normalised by max(‖r‖, ‖w‖, ‖q‖)); Lemke
(SICONOS_FRICTION_2D_LEMKE, an LCP reformulation) for nc ≤ --lemke-max-contacts; enumeration
(SICONOS_FRICTION_2D_ENUM, 2^(size) cases) for nc ≤ --enum-max-contacts.

Errors. fc2d_compute_error(problem, z, w, tol, norm, &error) is in libsiconos_numerics but not
in the Python binding; it is called through ctypes on the problem's pointer. In Siconos 4.4 it
returns sqrt(Σ_α |r_α − proj_K(r_α − w̃_α)|²) / max(‖r‖, ‖w‖, norm), w = W r + q, w̃ the De
Saxcé velocity (NSGS passes norm = ‖q‖); incore divides the same sum by ‖q‖ + 1. Called with
norm = 2^200 (above ‖r‖ and ‖w‖) and multiplied back, it gives the absolute residual exactly, so
both normalisations come from Siconos's code: `error` (Siconos's, norm ‖q‖), `error_abs` and
`error_incore_norm` (absolute / (‖q‖ + 1), comparable with incore's `error`).

OUT.json: {"siconos": version, "problems": [{file, nc, info, incore: {...}, solvers: {name: {r,
u, error, error_abs, error_incore_norm, residu, iterations, status, time_s} or {skipped}}}]}.
"""
import argparse
import ctypes
import ctypes.util
import json
import sys
import time

import h5py
import numpy as np
import siconos.numerics as sn

BIG = 2.0 ** 200          # a norm above ‖r‖, ‖w‖: error·BIG is the absolute residual, exactly
SOLVERS = {"nsgs": "SICONOS_FRICTION_2D_NSGS", "lemke": "SICONOS_FRICTION_2D_LEMKE",
           "enum": "SICONOS_FRICTION_2D_ENUM"}


def dense_matrix(g):
    """FCLIB matrix group (nz ≥ 0 triplets, −1 CSC, −2 CSR) as a dense numpy array."""
    m, n, nz, nzmax = (int(g[k][0]) for k in ("m", "n", "nz", "nzmax"))
    p, i, x = g["p"][()].astype(np.int64), g["i"][()].astype(np.int64), g["x"][()]
    W = np.zeros((m, n))
    if nz >= 0:
        np.add.at(W, (p[:nz], i[:nz]), x[:nz])
    elif nz in (-1, -2):
        major = np.repeat(np.arange(len(p) - 1), np.diff(p))
        rows, cols = (i[:nzmax], major) if nz == -1 else (major, i[:nzmax])
        W[rows, cols] = x[:nzmax]
    else:
        raise ValueError(f"unknown FCLIB matrix type nz = {nz}")
    return W


def read(path):
    with h5py.File(path, "r") as f:
        loc = f["fclib_local"]
        if int(loc["spacedim"][0]) != 2:
            raise ValueError(f"{path}: not a 2D problem")
        W = dense_matrix(loc["W"])
        q, mu = loc["vectors/q"][()], loc["vectors/mu"][()]
        info = {}
        if "info" in loc:
            for k, v in loc["info"].attrs.items():
                info[k] = v.decode() if isinstance(v, bytes) else v.item()
        r = f["solution/r"][()] if "solution/r" in f else None
        u = f["solution/u"][()] if "solution/u" in f else None
    return W, q, mu, r, u, info


def error_function():
    """fc2d_compute_error from libsiconos_numerics via ctypes, or None when it cannot be found."""
    for name in (ctypes.util.find_library("siconos_numerics"), "libsiconos_numerics.so.7",
                 "libsiconos_numerics.so"):
        if not name:
            continue
        try:
            fn = ctypes.CDLL(name).fc2d_compute_error
        except (OSError, AttributeError):
            continue
        dp = ctypes.POINTER(ctypes.c_double)
        fn.argtypes = [ctypes.c_void_p, dp, dp, ctypes.c_double, ctypes.c_double, dp]
        fn.restype = ctypes.c_int
        return fn
    return None


FC2D_ERROR = error_function()


def siconos_errors(prob, q, r):
    """Siconos's fc2d_compute_error of r: (as NSGS normalises it, absolute, incore's normalisation)."""
    if FC2D_ERROR is None:
        return None
    dp = ctypes.POINTER(ctypes.c_double)
    z = np.ascontiguousarray(r, dtype=np.float64).copy()
    w = np.zeros_like(z)
    out = {}
    for key, norm in (("error", float(np.linalg.norm(q))), ("error_abs", BIG)):
        e = ctypes.c_double()
        FC2D_ERROR(int(prob.this), z.ctypes.data_as(dp), w.ctypes.data_as(dp), 1e-300, norm,
                   ctypes.byref(e))
        out[key] = e.value
    out["error_abs"] *= BIG
    out["error_incore_norm"] = out["error_abs"] / (float(np.linalg.norm(q)) + 1.0)
    return out


def solve(prob, W, q, nc, solver, tol, max_iter):
    opt = sn.SolverOptions(getattr(sn, SOLVERS[solver]))
    opt.dparam[sn.SICONOS_DPARAM_TOL] = tol
    opt.iparam[sn.SICONOS_IPARAM_MAX_ITER] = max_iter
    r, u = np.zeros(2 * nc), np.zeros(2 * nc)
    t0 = time.perf_counter()
    status = sn.fc2d_driver(prob, r, u, opt)
    res = {"time_s": time.perf_counter() - t0, "status": int(status),
           "iterations": int(opt.iparam[sn.SICONOS_IPARAM_ITER_DONE]),
           "residu": float(opt.dparam[sn.SICONOS_DPARAM_RESIDU]),
           "u_minus_Wr_q": float(np.abs(u - (W @ r + q)).max()) if nc else 0.0,
           "r": r.tolist(), "u": u.tolist()}
    res.update(siconos_errors(prob, q, r) or {"error": None})
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("files", nargs="+")
    ap.add_argument("--tol", type=float, default=1e-12)
    ap.add_argument("--max-iter", type=int, default=100000)
    ap.add_argument("--solvers", default="nsgs,lemke,enum",
                    help="comma-separated; empty: only Siconos's error of incore's answer")
    ap.add_argument("--lemke-max-contacts", type=int, default=400)
    ap.add_argument("--enum-max-contacts", type=int, default=8)
    a = ap.parse_args(argv)
    solvers = [s for s in a.solvers.split(",") if s]
    unknown = set(solvers) - set(SOLVERS)
    if unknown:
        ap.error(f"unknown solvers {sorted(unknown)} (choose from {', '.join(SOLVERS)})")
    limit = {"nsgs": None, "lemke": a.lemke_max_contacts, "enum": a.enum_max_contacts}
    problems = []
    for path in a.files:
        W, q, mu, r_in, u_in, info = read(path)
        nc = len(mu)
        prob = sn.FrictionContactProblem(2, nc, W, q, mu)
        entry = {"file": str(path), "nc": nc, "info": info, "solvers": {},
                 "fc2d_compute_error": "ctypes" if FC2D_ERROR else "missing"}
        if r_in is not None:
            inc = siconos_errors(prob, q, r_in) or {}
            inc["u_minus_Wr_q"] = float(np.abs(u_in - (W @ r_in + q)).max()) if nc else 0.0
            entry["incore"] = inc
        for s in solvers:
            if limit[s] is not None and nc > limit[s]:
                entry["solvers"][s] = {"skipped": f"nc = {nc} > {limit[s]} contacts"}
                continue
            entry["solvers"][s] = solve(prob, W, q, nc, s, a.tol, a.max_iter)
        problems.append(entry)
        print(f"solved {path}", file=sys.stderr, flush=True)
    version = getattr(sn, "__version__", None)
    try:
        import siconos
        version = version or getattr(siconos, "__version__", None)
    except ImportError:
        pass
    with open(a.out, "w") as fh:
        json.dump({"siconos": version, "tol": a.tol, "max_iter": a.max_iter,
                   "problems": problems}, fh)


if __name__ == "__main__":
    main()
