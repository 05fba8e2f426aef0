"""Siconos on incore's FCLIB files: `siconos_scripts/solve_fclib.py` run by Debian's python3
(python3-siconos 4.4) in a subprocess, and the comparison of its answers with incore's.

    siconos_available() -> bool
    solve_fclib(files, out_json=None, tol=1e-12, max_iter=100000, solvers=..., timeout=...) -> dict
    compare(problem, entry, solver="nsgs") -> dict
    check_run(run_dir, ...) -> list of comparisons, also RUN_DIR/fclib/siconos.json
    python -m studies.running.siconos_engine [RUN_DIR]

This module imports neither Siconos nor anything that needs it (Siconos lives in Debian's
python3, not in the venv): a machine without it can import it and is told how to install it.
"""
from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from incore.mechanics.problem import res_measure, residual_velocities

INSTALL_HINT = "apt-get install -y python3-siconos"
MISSING = f"Siconos is not installed for Debian's python3 ({INSTALL_HINT} python3-h5py)"
SCRIPT = Path(__file__).resolve().parents[2] / "siconos_scripts" / "solve_fclib.py"
WALL_STATUS = ("open", "stick", "slide")


class SiconosError(RuntimeError):
    """Siconos is missing or the Siconos script failed."""


def siconos_python() -> str | None:
    """The interpreter that has Siconos: $VIBRO_SICONOS_PYTHON, else Debian's /usr/bin/python3."""
    exe = os.environ.get("VIBRO_SICONOS_PYTHON") or "/usr/bin/python3"
    return exe if os.access(exe, os.X_OK) else shutil.which("python3")


@functools.lru_cache(maxsize=None)
def _probe(exe: str | None) -> bool:
    if not exe or not SCRIPT.exists():
        return False
    try:
        proc = subprocess.run([exe, "-c", "import siconos.numerics, h5py, numpy"],
                              capture_output=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return proc.returncode == 0


def siconos_available() -> bool:
    """True when that interpreter imports siconos.numerics, h5py and numpy."""
    return _probe(siconos_python())


def solve_fclib(files, out_json=None, tol: float = 1e-12, max_iter: int = 100000,
                solvers=("nsgs", "lemke", "enum"), lemke_max_contacts: int = 400,
                enum_max_contacts: int = 8, timeout: float = 600.0) -> dict:
    """Solve FCLIB files with Siconos (see the script's docstring); the script's JSON as a dict.
    solvers=(): only Siconos's error of the answer stored in each file.

    Raises SiconosError (one line) if Siconos is missing, the script fails or times out."""
    if not siconos_available():
        raise SiconosError(MISSING)
    tmp = None
    if out_json is None:
        fd, tmp = tempfile.mkstemp(suffix=".json", prefix="siconos_")
        os.close(fd)
        out_json = tmp
    cmd = [siconos_python(), str(SCRIPT), str(out_json), *map(str, files), "--tol", repr(tol),
           "--max-iter", str(max_iter), "--solvers", ",".join(solvers),
           "--lemke-max-contacts", str(lemke_max_contacts),
           "--enum-max-contacts", str(enum_max_contacts)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                              env=dict(os.environ, OMP_NUM_THREADS="1"))
        if proc.returncode != 0:
            tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
            raise SiconosError(f"Siconos script failed (exit {proc.returncode}): {tail}")
        return json.loads(Path(out_json).read_text())
    except subprocess.TimeoutExpired:
        raise SiconosError(f"Siconos script timed out after {timeout:g} s") from None
    finally:
        if tmp and os.path.exists(tmp):
            os.unlink(tmp)


# ----------------------------------------------------------------------------- comparison
def statuses(r, u, mu, rtol=1e-9, vtol=1e-6) -> np.ndarray:
    """0 open (r_n ≤ rtol·max r_n), 2 slide (|u_t| > vtol m/s), else 1 stick, per contact."""
    rn, ut = r[0::2], u[1::2]
    out = np.where(np.abs(ut) > vtol, 2, 1)
    return np.where(rn <= rtol * max(rn.max(initial=0.0), 1e-300), 0, out)


def wall_sums(r, contacts) -> dict:
    """Σ r_n [N·s] per wall (contacts whose body a is that wall)."""
    a, ng = np.asarray(contacts["a"]), int(contacts["n_grains"])
    return {name: float(r[0::2][a == ng + k].sum()) for k, name in enumerate(contacts["walls"])}


def compare(problem: dict, entry: dict, solver: str = "nsgs") -> dict:
    """incore's answer (problem: incore.experiment.fclib.read_problem) against a Siconos solver's
    (entry: one of solve_fclib's problems): errors, |Δu|, Σ r_n per wall, contact statuses."""
    s = entry["solvers"][solver]
    r_i, u_i, mu = problem["r"], problem["u"], problem["mu"]
    r_s, u_s = np.asarray(s["r"]), np.asarray(s["u"])
    active = (r_i[0::2] > 0) | (r_s[0::2] > 0)
    act2 = np.repeat(active, 2)
    du = np.abs(u_i - u_s)
    st_i, st_s = statuses(r_i, u_i, mu), statuses(r_s, u_s, mu)
    walls_i, walls_s = wall_sums(r_i, problem["contacts"]), wall_sums(r_s, problem["contacts"])
    inc = entry.get("incore", {})
    table = np.zeros((3, 3), int)
    np.add.at(table, (st_i, st_s), 1)
    err_i = float(problem["info"].get("error", np.nan))
    err_s = inc.get("error_incore_norm")
    info = problem["info"]
    h = float(info["t"]) - float(info["t_start"]) if "t_start" in info else np.nan
    res = {who: res_measure(problem["W"], problem["q"], mu, r, h) for who, r in (("incore", r_i),
                                                                                 ("solver", r_s))}
    e_i = residual_velocities(problem["W"], problem["q"], mu, r_i)
    e_s = residual_velocities(problem["W"], problem["q"], mu, r_s)
    return {
        "t": problem["info"].get("t"), "step": problem["info"].get("step"), "nc": len(mu),
        "n_active": int(active.sum()),
        "incore_error": err_i, "siconos_error_of_incore": err_s,
        "error_rel_diff": abs(err_s - err_i) / err_i if err_s is not None and err_i > 0 else None,
        "siconos_error_of_incore_siconos_norm": inc.get("error"),
        "solver": solver, "solver_status": s["status"], "solver_iterations": s["iterations"],
        "solver_time_s": s["time_s"], "solver_error": s.get("error"),
        "solver_error_incore_norm": s.get("error_incore_norm"),
        # the size-free measure (layout.ST_RES) and the largest residual velocity [m/s] of both
        "incore_res": res["incore"], "solver_res": res["solver"],
        "incore_res_max": float(e_i.max(initial=0.0)), "solver_res_max": float(e_s.max(initial=0.0)),
        "max_du_active": float(du[act2].max(initial=0.0)),
        "max_du_all": float(du.max(initial=0.0)),
        "max_du_n_active": float(du[0::2][active].max(initial=0.0)),
        "sum_rn_walls_incore": walls_i, "sum_rn_walls_siconos": walls_s,
        "sum_rn_incore": float(r_i[0::2].sum()), "sum_rn_siconos": float(r_s[0::2].sum()),
        "status_counts_incore": dict(zip(WALL_STATUS, np.bincount(st_i, minlength=3).tolist())),
        "status_counts_siconos": dict(zip(WALL_STATUS, np.bincount(st_s, minlength=3).tolist())),
        "status_agreement": float((st_i == st_s).mean()) if len(mu) else 1.0,
        "status_table": table.tolist(),     # rows incore, columns Siconos: open, stick, slide
    }


def check_run(run_dir, **solve_options) -> list[dict]:
    """Siconos's NSGS (and Lemke) on every FCLIB file of a run directory, compared with incore's
    answers; also written to RUN_DIR/fclib/siconos.json (the script's JSON beside it)."""
    from incore.experiment.fclib import read_problem
    from incore.experiment.rundir import write_json
    folder = Path(run_dir) / "fclib"
    files = sorted(folder.glob("step_*.hdf5"))
    if not files:
        raise SiconosError(f"no FCLIB files in {folder} (run with --fclib-every S)")
    solve_options.setdefault("solvers", ("nsgs", "lemke"))
    res = solve_fclib(files, out_json=folder / "siconos_raw.json", **solve_options)
    rows = []
    for entry in res["problems"]:
        prob = read_problem(entry["file"])
        rows.append({s: compare(prob, entry, s) for s, v in entry["solvers"].items()
                     if "skipped" not in v})
    write_json(folder / "siconos.json", {"siconos": res.get("siconos"), "comparisons": rows})
    return rows


def main(argv=None) -> int:
    """python -m studies.running.siconos_engine [RUN_DIR [--max-iter N]]: is Siconos usable
    here; with RUN_DIR, check_run on it and one line per file."""
    import argparse
    import sys
    ap = argparse.ArgumentParser(prog="python -m studies.running.siconos_engine",
                                 description=main.__doc__)
    ap.add_argument("run_dir", nargs="?")
    ap.add_argument("--max-iter", type=int, default=20000)
    ap.add_argument("--tol", type=float, default=1e-12)
    a = ap.parse_args(argv)
    if not siconos_available():
        print(MISSING, file=sys.stderr)
        return 2
    if not a.run_dir:
        print("siconos available")
        return 0
    try:
        rows = check_run(a.run_dir, tol=a.tol, max_iter=a.max_iter)
    except SiconosError as e:
        print(f"siconos: error: {e}", file=sys.stderr)
        return 2
    for row in rows:
        c = row["nsgs"]
        print(f"t {c['t']:.4f} s  nc {c['nc']}  incore error {c['incore_error']:.2e} "
              f"(Siconos: {c['siconos_error_of_incore']:.2e})  NSGS {c['solver_iterations']} "
              f"sweeps {c['solver_error']:.1e}  res incore {c['incore_res']:.2e} NSGS "
              f"{c['solver_res']:.2e}  max|du| active {c['max_du_active']:.2e} m/s  "
              f"statuses agree {100 * c['status_agreement']:.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
