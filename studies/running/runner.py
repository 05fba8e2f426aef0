"""Run a study: prepare its packings, then its runs, in a local process pool or on a Dask cluster.

    OUT/study.json            the expanded study (what was asked)
    OUT/samples/<seed,g[,n][,prep]>.json  the prepared packings every engine starts from (n: the
                              number of grains when it is not the paper's 95; prep: a variant's
                              preparation settings, e.g. -width0.3)
    OUT/runs/<key>/           one run directory per run (DONE last)

A run whose folder holds DONE is skipped, and an unfinished one resumes (from its checkpoint
when it has one), so a killed study started again loses only the runs that were going on and
ends with the same results. A failed task is reported with its key and the others go on.
Tasks are plain module-level functions of plain data, so they pickle to any worker; on a Dask
cluster every worker must see OUT at the same path (a shared file system).
"""
from __future__ import annotations

import importlib
import math
import os
import multiprocessing
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from incore.experiment.prepare import PAPER_N_GRAINS
from incore.experiment.sample import load_sample
from incore.experiment.rundir import checkpoint_fraction, write_json

from . import samples as samples_mod
from . import progress as prog
from .progress import Progress, poll, watching
from .study import RunSpec, Study

EXECUTORS = {"incore": "incore.experiment.rundir:execute", "yade": "studies.running.yade_engine:execute_yade"}
# Rough wall seconds per simulated second on one free core for the paper's 95 grains (this
# machine: incore 5, i.e. 4000 steps of ~1.3 ms with the issue-11 defaults; YADE 55–75 at
# dt_factor 0.25), and the growth of a step's cost with the number of
# grains (incore: ~1.3, 5 and 15 ms per step on 95, 380 and 950 grains): they weigh the
# progress bar's ETA and put the longest runs first.
COST = {"incore": 5.0, "yade": 60.0}
SIZE_EXPONENT = 1.06


def estimated_cost(s: RunSpec) -> float:
    """Estimated wall seconds of a run: duration × the engine's cost × (n_grains / 95)^1.06
    (× 0.25/dt_factor for YADE, × 2.5e-4 s/dt for incore)."""
    size = (getattr(s, "n_grains", PAPER_N_GRAINS) / PAPER_N_GRAINS) ** SIZE_EXPONENT
    c = COST.get(s.engine, 1.0) * s.params["duration"] * size
    dtf = (s.options or {}).get("dt_factor")
    if s.engine == "incore":
        return c * 2.5e-4 / s.params["dt"]
    return c * (0.25 / dtf if dtf else 1.0)


def sample_name(seed: int, g: float, n_grains: int = PAPER_N_GRAINS, prep=()) -> str:
    """seed<S>-g<g>[-n<N>][-<field><value>...].json; prep: a variant's PrepConfig values
    (a dict or sorted pairs), in the name only when given."""
    size = "" if n_grains == PAPER_N_GRAINS else f"-n{n_grains}"
    extra = "".join(f"-{k}{float(v):g}" for k, v in sorted(dict(prep).items()))
    return f"seed{seed}-g{g:g}{size}{extra}.json"


def spec_sample(s: RunSpec) -> str:
    """The file name of a run's packing under OUT/samples."""
    return sample_name(s.seed, s.params["g"], s.n_grains, s.prep)


def prepare_task(seed: int, g: float, path: str, n_grains: int = PAPER_N_GRAINS,
                 prep=()) -> dict:
    """Prepare (or take from the cache) the packing of (seed, g, n_grains, prep) and write it
    to `path`."""
    t0 = time.perf_counter()
    try:
        if not Path(path).exists():
            sample = samples_mod.prepared_sample(seed, samples_mod.study_config(g, n_grains,
                                                                                dict(prep)))
            write_json(Path(path), sample)
        return {"key": Path(path).stem, "ok": True, "wall_time_s": time.perf_counter() - t0}
    except Exception as e:  # reported with its key; the study goes on
        return {"key": Path(path).stem, "ok": False, "error": f"{type(e).__name__}: {e}",
                "trace": traceback.format_exc()}


def run_task(spec: dict, sample_path: str, run_dir: str) -> dict:
    """One run of the study with its engine; returns {key, ok, wall_time_s | error}."""
    t0 = time.perf_counter()
    try:
        mod, fn = EXECUTORS[spec["engine"]].split(":")
        execute = getattr(importlib.import_module(mod), fn)
        sample = load_sample(sample_path)
        kw = {"options": spec["options"]} if spec.get("options") else {}
        info = execute(sample, RunSpec(**spec).run_params(), Path(run_dir), sample_path=sample_path,
                       **kw)
        return {"key": spec["key"], "ok": True, "wall_time_s": time.perf_counter() - t0,
                "info": info}
    except Exception as e:
        return {"key": spec["key"], "ok": False, "error": f"{type(e).__name__}: {e}",
                "trace": traceback.format_exc()}


def check_scheduler(address: str, timeout: float = 10.0):
    """RuntimeError (one line) unless a dask.distributed scheduler answers at `address`."""
    try:
        from distributed import Client
    except ImportError:
        raise RuntimeError("--scheduler needs dask.distributed: pip install distributed") from None
    try:
        Client(address, timeout=timeout).close()
    except (OSError, ValueError, TypeError) as e:
        msg = " ".join(str(e).split())
        raise RuntimeError(f"cannot reach the dask scheduler at {address}: {msg}") from None


def _pool(jobs, scheduler):
    """An executor with submit() (Dask client or process pool, or None: run here) and its close."""
    if scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise RuntimeError("--scheduler needs dask.distributed: pip install 'distributed'") from None
        client = Client(scheduler, timeout=10)
        return client, client.close
    if jobs <= 1:
        return None, lambda: None
    # workers share the cores: one numba thread each (threads change no bits, only the speed;
    # a worker with 500+ grains would otherwise open parallel regions on busy cores), set in
    # each worker, not in this process's environment (a NUMBA_NUM_THREADS left there can make a
    # later compile in this process fail: "Cannot set NUMBA_NUM_THREADS ... once the threads
    # have been launched")
    ex = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_one_numba_thread)
    return ex, ex.shutdown


def _one_numba_thread():
    import numba
    numba.set_num_threads(1)


WAIT = 0.2    # wall s between two looks at the futures


def _map(tasks, jobs, scheduler, progress, on_result):
    """Run [(fn, args, weight, label, run folder or None)]; on_result(result) for each, as they
    finish. The run folders of the unfinished tasks are polled every progress.POLL_EVERY s."""
    watch = {label: (d, w) for _, _, w, label, d in tasks if d is not None}
    ex, close = _pool(jobs, scheduler)
    try:
        if ex is None:
            with watching(watch, progress):
                for fn, args, w, label, _ in tasks:
                    r = fn(*args)
                    on_result(r)
                    progress.update(w, label)
                    watch.pop(label, None)
            return
        futs = []
        for fn, args, w, label, _ in tasks:
            kw = {"pure": False, "key": f"vibro-{label}-{time.time_ns()}"} if scheduler else {}
            futs.append((ex.submit(fn, *args, **kw), w, label))
        last = time.perf_counter()
        while futs:
            ready = [f for f in futs if f[0].done()]
            for f in ready:
                fut, w, label = f
                futs.remove(f)
                watch.pop(label, None)
                try:
                    r = fut.result()
                except Exception as e:   # a worker that died
                    r = {"key": label, "ok": False, "error": f"{type(e).__name__}: {e}"}
                on_result(r)
                progress.update(w, label)
            if futs and not ready:
                if time.perf_counter() - last >= prog.POLL_EVERY:
                    poll(watch, progress)
                    last = time.perf_counter()
                time.sleep(WAIT)
    finally:
        close()


def run_study(study: Study, out, jobs: int = 1, scheduler: str | None = None,
              quiet: bool = False) -> dict:
    """Prepare and run every run of `study` under OUT; returns {'failed': [...], 'ran': n,
    'skipped': n, 'wall_time_s': s}. Finished runs (DONE) are skipped."""
    out = Path(out).absolute()
    t0 = time.perf_counter()
    specs = study.runs()
    (out / "runs").mkdir(parents=True, exist_ok=True)
    (out / "samples").mkdir(parents=True, exist_ok=True)
    write_json(out / "study.json", {**study.record(), "runs": [s.key for s in specs]})
    failed = []

    def collect(r):
        if not r["ok"]:
            failed.append(r)
            print(f"vibro: {r['key']} failed: {r['error']}", file=sys.stderr, flush=True)

    todo = [s for s in specs if not (out / "runs" / s.key / "DONE").exists()]
    need = sorted({(s.seed, s.params["g"], s.n_grains, tuple(sorted(s.prep.items())))
                   for s in todo}, key=lambda p: (-p[2], p[0], p[1], p[3]))   # the biggest first
    preps = [(prepare_task, (seed, g, str(out / "samples" / sample_name(seed, g, n, pr)), n, pr),
              samples_mod.estimated_prep_cost(n), sample_name(seed, g, n, pr)[:-5], None)
             for seed, g, n, pr in need
             if not (out / "samples" / sample_name(seed, g, n, pr)).exists()]
    if preps:
        bar = Progress(math.fsum(t[2] for t in preps), f"prepare {len(preps)} packings",
                       "est. s of work", quiet)
        _map(preps, jobs, scheduler, bar, collect)
        bar.close()
    bad_samples = {f["key"] for f in failed}
    runnable = [s for s in todo if spec_sample(s)[:-5] not in bad_samples]
    for s in todo:
        if s not in runnable:
            failed.append({"key": s.key, "ok": False, "error": "its packing could not be prepared"})
    runnable.sort(key=lambda s: -estimated_cost(s))        # longest first: shorter makespan
    tasks = [(run_task, (spec_record(s), str(out / "samples" / spec_sample(s)),
                         str(out / "runs" / s.key)), estimated_cost(s), s.key,
              out / "runs" / s.key) for s in runnable]
    for t in tasks:          # what a killed session's runs left: each run writes its own anew
        (t[4] / "progress.json").unlink(missing_ok=True)
    if tasks:                # the bar starts from the checkpoints the runs will resume from
        start = {t[3]: (checkpoint_fraction(t[4]), t[2]) for t in tasks}
        bar = Progress(math.fsum(t[2] for t in tasks), "runs", "est. s of work", quiet, start)
        _map(tasks, jobs, scheduler, bar, collect)
        bar.close()
    return {"failed": failed, "ran": len(runnable), "skipped": len(specs) - len(todo),
            "total": len(specs), "wall_time_s": time.perf_counter() - t0}


def spec_record(s: RunSpec) -> dict:
    return {"key": s.key, "engine": s.engine, "seed": s.seed, "params": s.params,
            "sweeps": tuple(s.sweeps), "label": s.label, "options": dict(s.options),
            "n_grains": int(s.n_grains), "prep": dict(s.prep)}
