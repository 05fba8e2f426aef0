"""The YADE engine: the same run directory as incore.experiment.rundir.execute, made by
`yade -n -x yade_scripts/confined_box.py RUNDIR` (YADE 2023.02a, Debian's `yade` package).

    execute_yade(sample, run, out, sample_path=None, progress=None, options=None) -> dict
    yade_available() -> bool

This module imports neither YADE nor anything that needs it: the study runner can import it
(and pickle `execute_yade`, a plain module-level function) on a machine without YADE.

The folder is written like incore's: params.json (engine "yade", the same `params` as incore,
plus `yade`: this engine's numerical settings, yade_scripts/defaults.json overridden
by `options`) and sample.json here, then the script writes timeseries.csv, snapshots.npz,
run.json and DONE. While it goes, progress.json holds the fraction of its YADE steps done (the
settle included; no "t": the steps are not simulated time), as incore's, from the script's
`progress` lines. A finished folder (DONE, same params and settings) is skipped; an
interrupted one (no DONE) is run again from the start — YADE runs are not checkpointed.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from incore import __version__
from incore.experiment.params import RunParams
from incore.experiment import rundir
from incore.experiment.rundir import RunDirError, check_out, params_record, write_json

ENGINE = "yade"
INSTALL_HINT = "YADE is not installed (Debian/Ubuntu: apt-get install -y yade)"
SCRIPT = Path(__file__).resolve().parents[2] / "yade_scripts" / "confined_box.py"
OUTPUTS = ("timeseries.csv", "snapshots.npz", "run.json", "DONE", "progress.json")

# The engine's numerical settings (kn, dt_factor, ...; yade_scripts/README.md), shared with the
# scripts; params.json records them resolved, so a folder says how it was made and a folder
# made with other settings is never taken for a finished run of these.
DEFAULT_OPTIONS: dict = json.loads((SCRIPT.parent / "defaults.json").read_text())


class YadeError(RuntimeError):
    """YADE is missing or the YADE run failed."""


def yade_executable() -> str | None:
    return os.environ.get("VIBRO_YADE") or shutil.which("yade")


def yade_available() -> bool:
    """True when the `yade` launcher is on PATH (or VIBRO_YADE names one) and the script exists."""
    exe = yade_executable()
    return bool(exe) and os.access(exe, os.X_OK) and SCRIPT.exists()


def yade_record(run: RunParams, sample: dict, sample_path=None, options=None) -> dict:
    rec = params_record(run, sample, sample_path, engine=ENGINE)
    unknown = set(options or {}) - set(DEFAULT_OPTIONS)
    if unknown:
        raise ValueError(f"unknown YADE settings: {sorted(unknown)}")
    rec["yade"] = dict(DEFAULT_OPTIONS, **(options or {}))
    rec["columns"] = {k: v for k, v in rec["columns"].items() if k in COLUMNS}
    rec["columns"]["n_contacts"] = "sphere–sphere and sphere–wall contacts"
    rec["columns"]["f_floor"] = "N, vertical force of the grains on the floor (at the instant)"
    rec["columns"]["f_lid"] = "N, upward force on the lid (at the instant)"
    rec["columns"]["f_g"] = "N, force of the grains on D, mean over the record interval, outward"
    return rec


COLUMNS = ["t", "x", "v", "f", "f_g", "phi", "phi_box", "n_contacts", "f_floor", "f_lid"]


def execute_yade(sample: dict, run: RunParams, out, sample_path=None, progress=None,
                 options: dict | None = None) -> dict:
    """Run the driven box with YADE and write the run directory `out`. Returns run.json's content.

    options: YADE settings overriding yade_scripts/defaults.json (kn, dt_factor, ...).
    progress: optional callable(steps_done, steps_total) (YADE steps, not incore's; the settle
    before t = 0 included).
    Raises YadeError if YADE is missing or the run fails, RunDirError for a bad folder."""
    out = Path(out)
    run.validate()
    if run.fclib_every > 0:
        raise ValueError("fclib_every needs the incore engine (YADE has no local problem)")
    if not yade_available():
        raise YadeError(INSTALL_HINT)
    record = yade_record(run, sample, sample_path, options)
    state = check_out(out, record, engine=ENGINE)
    if state != "new":
        old = json.loads((out / "params.json").read_text())
        if old.get("yade") != record["yade"]:
            raise RunDirError(f"output folder {out} holds a YADE run with other settings")
    if state == "done":
        return json.loads((out / "run.json").read_text())
    out.mkdir(parents=True, exist_ok=True)
    for name in OUTPUTS:          # an interrupted run starts again from scratch
        if (out / name).exists():
            (out / name).unlink()
    write_json(out / "params.json", record)
    write_json(out / "sample.json", sample)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [yade_executable(), "-n", "-x", str(SCRIPT), str(out)]
    log_path = out / "yade.log"
    t0 = last = time.perf_counter()
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True, env=env,
                                cwd=out)
        for line in proc.stdout:
            if line.startswith("progress "):
                done, total = map(int, line.split()[1:3])
                if progress:
                    progress(done, total)
                if time.perf_counter() - last > rundir.PROGRESS_EVERY and total > 0:
                    last = time.perf_counter()
                    write_json(out / "progress.json", {"steps": done, "n_steps": total,
                                                       "fraction": min(1.0, done / total),
                                                       "wall_s": round(last - t0, 3)})
            else:
                log.write(line)
        code = proc.wait()
    if (out / "progress.json").exists():
        (out / "progress.json").unlink()
    if code != 0 or not (out / "DONE").exists():
        tail = log_path.read_text().strip().splitlines()[-1:] or ["(no output)"]
        raise YadeError(f"YADE run failed (exit {code}): {tail[0]}; see {log_path}")
    info = json.loads((out / "run.json").read_text())
    info.setdefault("version", __version__)
    return info


FRICTION_SCRIPT = SCRIPT.with_name("friction_test.py")


def friction_test(mode: str, out_json, **keys) -> dict:
    """Run yade_scripts/friction_test.py MODE (push | ramp) with KEY=VALUE settings; its result.

    push: block A on block B on the floor, A pushed by push·m_A·g; ramp: the push rising until
    A slides (the effective static friction). See the script's docstring."""
    if not yade_available():
        raise YadeError(INSTALL_HINT)
    cmd = [yade_executable(), "-n", "-x", str(FRICTION_SCRIPT), mode, str(out_json)]
    cmd += [f"{k}={v}" for k, v in keys.items()]
    proc = subprocess.run(cmd, capture_output=True, text=True,
                          env=dict(os.environ, OMP_NUM_THREADS="1"))
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise YadeError(f"friction_test {mode} failed (exit {proc.returncode}): {tail}")
    return json.loads(Path(out_json).read_text())


if __name__ == "__main__":   # python -m studies.running.yade_engine: is YADE usable here?
    print("yade available" if yade_available() else INSTALL_HINT)
    sys.exit(0 if yade_available() else 2)
