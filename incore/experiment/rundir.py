"""One driven run written as a run directory (the contract in ../shared/DESIGN.md).

    params.json      every resolved parameter (SI), engine, version, seed
    sample.json      the prepared packing the run started from
    timeseries.csv   one row per recorded step (columns: recorder.COLUMNS)
    snapshots.npz    grain states and contact forces at chosen instants
    run.json         what the run cost: wall time, steps, unconverged steps
    DONE             written last
    progress.json    while the run goes: {"t", "duration", "steps", "n_steps", "fraction",
                     "wall_s"} (simulated s done, of duration; steps done, of n_steps; wall s
                     since this start), refreshed every PROGRESS_EVERY wall s and at every
                     checkpoint, first at the start (a resumed run: the checkpoint's time);
                     removed once DONE is written. It never touches the physics.
    fclib/           with run.fclib_every > 0: step_NNNNNNN.hdf5, the local problem (W, q, μ) of
                     the first step at or after every multiple of fclib_every and incore's
                     answer, in FCLIB's HDF5 layout (fclib.py); kept across a resume

Every file is written to a temporary name and renamed, so no file is ever half-written. While
the run goes, `checkpoint.npz` (the whole state: positions, velocities, warm-start impulses,
rows so far) is refreshed every `checkpoint_every` wall-clock seconds; a run started again on a
folder with a checkpoint of the same parameters continues from it and gives the same numbers
as an uninterrupted run.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import warnings
import re
import tempfile
import time
from pathlib import Path

import numpy as np
from numba import njit

from .. import __version__
from .box import build_run
from .params import RunParams, check_resolution, with_later_defaults
from .recorder import COLUMNS, COLUMN_DOC, Recorder

ENGINE = "incore"


class RunDirError(ValueError):
    """The output folder cannot take this run."""


class RunawayError(RuntimeError):
    """The run's state went non-finite or left the box: stopped (no DONE), its last checkpoint kept."""


# Wall-clock seconds between two checkpoints: execute's checkpoint_every, else this environment
# variable, else 30 s. It changes when the state is saved, never the run's numbers or its key.
CHECKPOINT_ENV = "VIBRO_CHECKPOINT_EVERY"
CHECKPOINT_EVERY = 30.0


def checkpoint_interval(value=None) -> float:
    """checkpoint_every as given, else $VIBRO_CHECKPOINT_EVERY, else CHECKPOINT_EVERY (s >= 0)."""
    if value is None:
        text = os.environ.get(CHECKPOINT_ENV, "").strip()
        try:
            value = float(text) if text else CHECKPOINT_EVERY
        except ValueError:
            value = -1.0
        if not (math.isfinite(value) and value >= 0):
            raise RunDirError(f"{CHECKPOINT_ENV} must be a number of seconds >= 0, got {text!r}")
    return float(value)


@njit(cache=True)
def _unsound(q, v, radius, ng, index, normal, start, width):
    """The first thing `runaway` reports, as (what, body, wall, value): what 0 none, 1 body has a
    non-finite q or v, 2 wall (its row in index) moved `value` m, 3 grain `body` is beyond the
    wall by more than its circumradius. The order runaway states: all bodies, then wall by wall."""
    for i in range(q.shape[0]):
        for k in range(3):
            if not (math.isfinite(q[i, k]) and math.isfinite(v[i, k])):
                return 1, i, -1, 0.0
    for j in range(index.shape[0]):
        w = index[j]
        dx = q[w, 0] - start[j, 0]
        dy = q[w, 1] - start[j, 1]
        moved = math.hypot(dx, dy)
        if moved > width:
            return 2, -1, j, moved
        worst, at = -np.inf, -1
        for i in range(ng):
            over = -((q[i, 0] - q[w, 0]) * normal[j, 0] + (q[i, 1] - q[w, 1]) * normal[j, 1]) \
                - radius[i]
            if over > worst:
                worst, at = over, i
        if worst > 0.0:
            return 3, at, j, worst
    return 0, -1, -1, 0.0


def wall_arrays(walls):
    """(index, normal, start) arrays of runaway's walls, made once per run."""
    return (np.array([w[1] for w in walls], np.int64),
            np.array([w[2] for w in walls], float).reshape(-1, 2),
            np.array([w[3] for w in walls], float).reshape(-1, 2))


def runaway(sim, walls, width: float, arrays=None) -> str | None:
    """Why the state cannot go on (non-finite, a grain beyond a wall by more than its own
    circumradius, or a wall moved more than the box's width), naming the grain; None if sound.
    walls: [(name, body index, normal, initial position)], arrays: their wall_arrays. Checked
    after every step, compiled (`_unsound`: numpy's version cost 0.13 ms a step, 12 % of a
    paper-box run)."""
    index, normal, start = arrays if arrays is not None else wall_arrays(walls)
    what, i, j, value = _unsound(sim.q, sim.v, sim.radius, sim.n_grains, index, normal, start,
                                 float(width))
    if what == 1:
        name = f"grain {i}" if i < sim.n_grains else f"wall {next(w[0] for w in walls if w[1] == i)}"
        return f"{name} has a non-finite position or velocity"
    if what == 2:
        return f"wall {walls[j][0]} moved {value:.3g} m, more than the box's width"
    if what == 3:
        return (f"grain {i} at ({sim.q[i, 0]:.4g}, {sim.q[i, 1]:.4g}) m has left the box "
                f"through wall {walls[j][0]}")
    return None


def atomic_path(path: Path, fill):
    """Make a file through a temporary sibling and os.replace (atomic on POSIX): fill(tmp)
    writes the whole file at the path tmp; it is then synced to disk and renamed to path."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name + ".", suffix=".tmp")
    os.close(fd)
    try:
        fill(tmp)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)       # mkstemp makes 0600 files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write(path: Path, write, mode="w"):
    """Write a file through a file handle, atomically (atomic_path): write(fh)."""
    def fill(tmp):
        with open(tmp, mode) as fh:
            write(fh)
    atomic_path(path, fill)


RUN_FILES = ("params.json", "sample.json", "timeseries.csv", "snapshots.npz", "run.json", "DONE",
             "checkpoint.npz", "progress.json")
PROGRESS_EVERY = 2.0     # wall s between two writes of a running run's progress.json
_LEFTOVER = re.compile(r"\.(%s)\.[A-Za-z0-9_]{8}\.tmp" % "|".join(re.escape(f) for f in RUN_FILES))


def is_leftover(path: Path) -> bool:
    """A temporary file of atomic_write for one of the run's own files (".params.json.XXXXXXXX.tmp",
    mkstemp's 8 characters) that a killed process left behind."""
    path = Path(path)
    return path.is_file() and _LEFTOVER.fullmatch(path.name) is not None


def write_json(path, obj):
    atomic_write(path, lambda fh: json.dump(obj, fh, indent=1, sort_keys=True))


def params_record(run: RunParams, sample: dict, sample_path=None, engine: str = ENGINE) -> dict:
    """params.json: `params` holds the run as applied to this sample (with drive_scaling
    "stress", fmax, fmin and wall_mass scaled to its wall height), `drive` how they were derived."""
    applied, drive = run.for_sample(sample)
    return {"engine": engine, "version": __version__, "seed": run.seed,
            "params": dataclasses.asdict(applied), "drive": drive, "n_grains": len(sample["grains"]),
            "total_mass": float(sum(g["mass"] for g in sample["grains"])),
            "box_width": float(sample["box"]["width"]), "lid_y": float(sample["box"]["height"]),
            "sample_source": str(sample_path) if sample_path else f"prepared, seed {sample.get('seed')}",
            "columns": COLUMN_DOC, "units": "SI; forces per metre of thickness"}


def check_parent(out: Path):
    """RunDirError if `out` cannot be created because an existing ancestor is not a directory."""
    anc = next((p for p in Path(out).absolute().parents if p.exists()), None)
    if anc is not None and not anc.is_dir():
        raise RunDirError(f"output path {out} lies under {anc}, which is not a directory")


def check_out(out: Path, record: dict, engine: str = ENGINE) -> str:
    """'new', 'resume' or 'done' for this output folder, or RunDirError: a folder holding a run
    of another engine or other parameters is refused."""
    if out.exists() and not out.is_dir():
        raise RunDirError(f"output path exists and is not a directory: {out}")
    if not out.exists():
        check_parent(out)
        return "new"
    if not any(not is_leftover(e) for e in out.iterdir()):
        return "new"    # empty, or only what a run killed inside atomic_write left (harmless)
    p = out / "params.json"
    if not p.exists():
        raise RunDirError(f"output folder {out} is not empty and holds no run")
    try:
        old = json.loads(p.read_text())
    except json.JSONDecodeError:
        raise RunDirError(f"output folder {out} has an unreadable params.json") from None
    if (with_later_defaults(old.get("params") or {}) != with_later_defaults(record["params"])
            or old.get("engine") != engine):
        raise RunDirError(f"output folder {out} holds a run with other parameters")
    return "done" if (out / "DONE").exists() else "resume"


def _save_snapshots(path, snaps):
    def write(fh):
        counts = [len(s["contacts"]["a"]) for s in snaps]
        off = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        cat = lambda k: (np.concatenate([s["contacts"][k] for s in snaps]) if snaps else np.zeros(0))
        dt = snaps[0]["dt"] if snaps else 1.0
        np.savez(fh, t=np.array([s["t"] for s in snaps]),
                 q=np.array([s["q"] for s in snaps]), v=np.array([s["v"] for s in snaps]),
                 wall_x=np.array([s["wall_x"] for s in snaps]), contact_offset=off,
                 a=cat("a"), b=cat("b"), px=cat("px"), py=cat("py"), nx=cat("nx"),
                 ny=cat("ny"), fn=cat("rn") / dt, ft=cat("rt") / dt, status=cat("status"))
    atomic_write(path, write, mode="wb")


def execute(sample: dict, run: RunParams, out, sample_path=None, progress=None,
            checkpoint_every: float | None = None, backend: str = "numba") -> dict:
    """Run the driven box and write the run directory `out`. Returns run.json's content.

    progress: optional callable(steps_done, steps_total) called every 50 steps.
    checkpoint_every: wall s between checkpoints (checkpoint_interval: default $VIBRO_CHECKPOINT_EVERY
    or 30). Raises RunParamsError (a step that cannot resolve the run: params.check_resolution;
    its warnings go to `warnings`) before anything is written, and RunawayError when the state
    goes non-finite or leaves the box (the last checkpoint kept, no DONE)."""
    out = Path(out)
    run.validate()
    for text in check_resolution(run, sample):
        warnings.warn(text, stacklevel=2)
    checkpoint_every = checkpoint_interval(checkpoint_every)
    record = params_record(run, sample, sample_path)
    state = check_out(out, record)
    if state == "done":
        return json.loads((out / "run.json").read_text())
    run = run.for_sample(sample)[0]      # fmax, fmin, wall_mass as applied (drive_scaling)
    sim = build_run(sample, run, backend=backend)
    rec = Recorder(sim, sample, run)
    rows, snaps = [], []
    snap_dt = run.snapshot_interval
    n_steps = run.n_steps
    ckpt = out / "checkpoint.npz"
    resumed = False
    if state == "resume" and ckpt.exists():
        with np.load(ckpt, allow_pickle=False) as z:
            sim.q[:], sim.v[:] = z["q"], z["v"]
            sim.par[:len(z["par"])] = z["par"]    # a checkpoint from before P_ANDERSON: plain
            sim.set_impulse_memory(z["wkeys"], z["wr"])
            sim.steps, sim.unconverged_steps = int(z["steps"]), int(z["unconverged"])
            rows = [list(r) for r in z["rows"]]
            snaps = json.loads(str(z["snaps"]))
            for s in snaps:
                s["q"], s["v"] = np.asarray(s["q"]), np.asarray(s["v"])
                # the integer columns stay integers (an empty list would come back float64,
                # and so would their concatenation in snapshots.npz)
                s["contacts"] = {k: np.asarray(v, dtype=np.int64 if k in INT_CONTACT_KEYS else float)
                                 for k, v in s["contacts"].items()}
        resumed = True
    else:
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "params.json", record)
        write_json(out / "sample.json", sample)
        rows.append(_initial_row(rec))
        snaps.append(_snap(rec, sim))
    fclib_dir = out / "fclib"
    if run.fclib_every > 0:
        from . import fclib
        if fclib_dir.exists():
            fclib.remove_leftovers(fclib_dir)
    t_wall = time.perf_counter()
    last_ckpt = last_prog = t_wall
    _progress(out, sim, run, 0.0)
    next_snap = (len(snaps)) * snap_dt
    walls = [(w["name"], sim.wall_index[w["name"]], np.asarray(w["normal"], float)
              / np.hypot(*w["normal"]), sim.q[sim.wall_index[w["name"]], :2].copy())
             for w in sample["walls"]]
    arrays = wall_arrays(walls)
    while sim.steps < n_steps:
        t0 = sim.t
        sim.step()
        why = runaway(sim, walls, float(sample["box"]["width"]), arrays)
        if why:
            kept = f"its checkpoint of step {_checkpoint_steps(ckpt)} kept" if ckpt.exists() else "no checkpoint"
            raise RunawayError(f"run {out} stopped at step {sim.steps} (t = {sim.t:.6g} s): {why}; "
                               f"{kept}, no DONE written")
        if run.fclib_every > 0 and fclib.due(t0, sim.t, run.fclib_every, sim.dt):
            fclib.write_step(fclib_dir, sim, run, key=out.name)
        if sim.steps % run.stride == 0 or sim.steps == n_steps:
            rows.append(rec.row())
        if sim.t >= next_snap - 0.5 * sim.dt:
            snaps.append(_snap(rec, sim))
            next_snap += snap_dt
        if progress and sim.steps % 50 == 0:
            progress(sim.steps, n_steps)
        now = time.perf_counter()
        if now - last_ckpt > checkpoint_every:
            _checkpoint(ckpt, sim, rows, snaps)
            last_ckpt = last_prog = time.perf_counter()
            _progress(out, sim, run, now - t_wall)
        elif now - last_prog > PROGRESS_EVERY:
            _progress(out, sim, run, now - t_wall)
            last_prog = time.perf_counter()
    wall = time.perf_counter() - t_wall
    atomic_write(out / "timeseries.csv", lambda fh: _write_csv(fh, rows))
    _save_snapshots(out / "snapshots.npz", snaps)
    info = {"engine": ENGINE, "version": __version__, "steps": sim.steps,
            "unconverged_steps": sim.unconverged_steps, "wall_time_s": wall,
            "resumed": resumed, "snapshots": len(snaps)}
    if run.fclib_every > 0:
        info["fclib_files"] = len(list(fclib_dir.glob("step_*.hdf5")))
    write_json(out / "run.json", info)
    atomic_write(out / "DONE", lambda fh: fh.write(time.strftime("%Y-%m-%dT%H:%M:%S\n")))
    for f in (ckpt, out / "progress.json"):
        if f.exists():
            f.unlink()
    return info


def _progress(out, sim, run, wall_s):
    """progress.json of a running run (read by the study runner; see the module docstring)."""
    write_json(out / "progress.json", {"t": float(sim.t), "duration": float(run.duration),
                                       "steps": int(sim.steps), "n_steps": int(run.n_steps),
                                       "fraction": min(1.0, sim.steps / run.n_steps),
                                       "wall_s": round(float(wall_s), 3)})


def checkpoint_fraction(out) -> float:
    """The fraction of its steps an unfinished run in folder `out` will resume from (its
    checkpoint's steps over its n_steps); 0.0 without a readable checkpoint (never raises)."""
    out = Path(out)
    try:
        p = json.loads((out / "params.json").read_text())["params"]
        with np.load(out / "checkpoint.npz", allow_pickle=False) as z:
            steps = int(z["steps"])
        return min(1.0, max(0.0, steps / int(round(p["duration"] / p["dt"]))))
    except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError):
        return 0.0


def read_progress(out) -> float | None:
    """The fraction done (0..1) of the run in folder `out` from its progress.json; 1.0 once DONE
    is there; None when it has not started or the file is unreadable (never raises)."""
    out = Path(out)
    try:
        if (out / "DONE").exists():
            return 1.0
        rec = json.loads((out / "progress.json").read_text())
        f = rec["fraction"] if "fraction" in rec else rec["t"] / rec["duration"]
        f = float(f)
    except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError):
        return None
    return min(1.0, max(0.0, f)) if f == f else None


def _initial_row(rec: Recorder) -> list:
    """The row at t = 0, before the first step: the forces over a step are not known yet (NaN)."""
    row = rec.row()
    for k in ("f_g", "p", "f_floor", "f_lid", "error"):
        row[COLUMNS.index(k)] = float("nan")
    return row


def _snap(rec, sim):
    s = rec.snapshot()
    s["dt"] = sim.dt
    return s


INT_COLUMNS = {"n_contacts", "n_active", "iterations", "converged"}
INT_CONTACT_KEYS = {"a", "b", "fid", "status"}     # Simulation.contacts()'s integer arrays


def _write_csv(fh, rows):
    """Floats with repr (shortest round-trip), counts as integers."""
    is_int = [c in INT_COLUMNS for c in COLUMNS]
    fh.write(",".join(COLUMNS) + "\n")
    for r in rows:
        fh.write(",".join(str(int(x)) if k else repr(float(x)) for x, k in zip(r, is_int)) + "\n")


def _checkpoint_steps(path) -> int:
    with np.load(path, allow_pickle=False) as z:
        return int(z["steps"])


def _checkpoint(path, sim, rows, snaps):
    wkeys, wr = sim.impulse_memory()
    js = json.dumps([{"t": s["t"], "q": s["q"].tolist(), "v": s["v"].tolist(), "dt": s["dt"],
                      "wall_x": s["wall_x"],
                      "contacts": {k: v.tolist() for k, v in s["contacts"].items()}} for s in snaps])
    atomic_write(path, lambda fh: np.savez(fh, q=sim.q, v=sim.v, par=sim.par,
                                           wkeys=wkeys, wr=wr,
                                           steps=sim.steps, unconverged=sim.unconverged_steps,
                                           rows=np.array(rows, float), snaps=np.array(js)),
                 mode="wb")
