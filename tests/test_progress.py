"""Progress while runs go: a run's progress.json, its fraction after a resume, and the study
runner's accounting (the bar moves during runs, books each finished or failed run's whole
weight once, and ends exactly at its total)."""
from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

import incore
from incore.experiment import rundir
from incore.experiment.params import RunParams
from incore.experiment.rundir import execute, read_progress
from incore.experiment.sample import load_sample
from studies.running import progress as prog
from studies.running import runner
from studies.running.progress import Progress, run_bar

SAMPLE = Path(incore.__file__).resolve().parent / "data" / "paper_box_seed0.json"
KEYS = {"t", "duration", "steps", "n_steps", "fraction", "wall_s"}


def test_progress_json_is_written_during_a_run(tmp_path, monkeypatch):
    """Read at every 50th step: well formed, the simulated time of the steps done, growing; gone
    once DONE is written; the run's bits are those of a run that writes it every 2 s."""
    monkeypatch.setattr(rundir, "PROGRESS_EVERY", 0.0)        # every step
    sample, run = load_sample(SAMPLE), RunParams(duration=0.05)
    seen = []

    def look(done, total):
        rec = json.loads((tmp_path / "D" / "progress.json").read_text())
        seen.append((done, rec, read_progress(tmp_path / "D")))

    execute(sample, run, tmp_path / "D", sample_path=SAMPLE, progress=look)
    assert [s[0] for s in seen] == [50, 100, 150, 200]
    for done, rec, frac in seen[:3]:
        assert set(rec) == KEYS
        assert rec["steps"] in (done, done - 1) and rec["n_steps"] == 200
        assert rec["duration"] == 0.05
        assert rec["t"] == pytest.approx(rec["steps"] * run.dt, rel=1e-9)
        assert frac == rec["fraction"] == rec["steps"] / 200
        assert rec["wall_s"] >= 0
    assert [s[1]["steps"] for s in seen] == sorted(s[1]["steps"] for s in seen)
    d = tmp_path / "D"
    assert (d / "DONE").is_file() and not (d / "progress.json").exists()
    assert read_progress(d) == 1.0
    monkeypatch.setattr(rundir, "PROGRESS_EVERY", 2.0)
    execute(sample, run, tmp_path / "E", sample_path=SAMPLE)
    assert (d / "timeseries.csv").read_bytes() == (tmp_path / "E" / "timeseries.csv").read_bytes()


def test_read_progress_of_missing_or_bad_files(tmp_path):
    assert read_progress(tmp_path) is None                     # not started
    (tmp_path / "progress.json").write_text("{not json")
    assert read_progress(tmp_path) is None
    (tmp_path / "progress.json").write_text('{"t": 0.5, "duration": 2.0}')   # no fraction: t/duration
    assert read_progress(tmp_path) == 0.25
    (tmp_path / "progress.json").write_text('{"fraction": 1.5}')
    assert read_progress(tmp_path) == 1.0


class Stop(Exception):
    pass


def test_resumed_run_starts_from_the_checkpoint_fraction(tmp_path, monkeypatch):
    sample, run = load_sample(SAMPLE), RunParams(duration=0.05)
    d = tmp_path / "D"

    def stop(done, total):
        if done == 100:
            raise Stop

    with pytest.raises(Stop):
        execute(sample, run, d, sample_path=SAMPLE, progress=stop, checkpoint_every=0)
    import numpy as np
    with np.load(d / "checkpoint.npz") as z:
        k = int(z["steps"])
    assert 0 < k <= 100 and read_progress(d) == k / 200        # written with the checkpoint
    assert rundir.checkpoint_fraction(d) == k / 200             # where the study's bar starts
    assert rundir.checkpoint_fraction(tmp_path) == 0.0          # no run, no checkpoint
    first = []
    real = rundir._progress

    def spy(out, sim, run_, wall_s):
        real(out, sim, run_, wall_s)
        first.append(json.loads((out / "progress.json").read_text()))

    monkeypatch.setattr(rundir, "_progress", spy)
    info = execute(sample, run, d, sample_path=SAMPLE)
    assert info["resumed"]
    assert first[0]["steps"] == k and first[0]["fraction"] == k / 200
    assert first[0]["t"] == pytest.approx(k * run.dt, rel=1e-9)


def fake_run(folder: str, fractions, fail: bool, pause: float) -> dict:
    """A task that writes progress.json like a run, then succeeds (DONE) or fails."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for f in fractions:
        rundir.write_json(folder / "progress.json", {"fraction": f})
        time.sleep(pause)
    if fail:
        return {"key": folder.name, "ok": False, "error": "RuntimeError: made to fail"}
    (folder / "DONE").write_text("x")
    return {"key": folder.name, "ok": True}


@pytest.mark.parametrize("jobs", [1, 2])
def test_runner_books_each_weight_once_and_ends_at_total(tmp_path, monkeypatch, jobs):
    """Weights of no exact binary sum (0.1, 0.2, 0.7): the bar still ends at its total, reached
    only by the last booking; it moved while the tasks went; the failed task booked its weight."""
    monkeypatch.setattr(prog, "POLL_EVERY", 0.05)
    weights = [0.1, 0.2, 0.7]
    tasks = [(fake_run, (str(tmp_path / f"r{i}"), [0.2, 0.5, 0.8], i == 1, 0.25), w, f"r{i}",
              tmp_path / f"r{i}") for i, w in enumerate(weights)]
    bar = Progress(sum(weights), "runs", "s", quiet=True)
    results = []
    runner._map(tasks, jobs, None, bar, results.append)
    assert sorted(r["key"] for r in results) == ["r0", "r1", "r2"]
    assert [r["ok"] for r in sorted(results, key=lambda r: r["key"])] == [True, False, True]
    assert bar.n == 3 and bar.done == bar.total
    shown = bar.shown
    assert shown == sorted(shown)                               # never backwards
    assert shown.count(bar.total) == 1 and shown[-1] == bar.total
    assert len(shown) > 3                           # moved by the polls, not only the 3 bookings


def test_progress_lines_in_a_log(capsys, monkeypatch):
    """Off a terminal: one line per finished task, and lines during tasks at most every
    LINE_EVERY seconds."""
    monkeypatch.setattr(prog, "LINE_EVERY", 1e9)
    bar = Progress(3.0, "runs", "s")
    for f in (0.1, 0.5, 0.9):
        bar.partial("a", f, 2.0)
    bar.partial("b", 1.0, 1.0)             # a run still in flight counts at most 99 %
    assert bar.done == pytest.approx(0.9 * 2 + 0.99)
    bar.update(2.0, "a")
    bar.partial("a", 0.5, 2.0)             # a late poll of a finished task is ignored
    bar.update(1.0, "b")
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and lines[-1].startswith("runs: 3.0/3.0 s (2 done")
    monkeypatch.setattr(prog, "LINE_EVERY", 0.0)
    bar = Progress(3.0, "runs", "s")
    bar.partial("a", 0.5, 2.0)
    assert "1 going" in capsys.readouterr().err


def test_run_bar_in_a_log_prints_a_line_a_tenth_after_two_seconds(capsys, monkeypatch):
    clock = iter([0.0, 1.0, 3.0, 3.1, 3.2, 9.0])
    monkeypatch.setattr(prog, "_clock", lambda: next(clock))
    show, close = run_bar(1000, quiet=False)
    for done in (50, 150, 350, 360, 450, 1000):
        show(done, 1000)
    close()
    lines = capsys.readouterr().err.strip().splitlines()
    assert [ln.split()[1] for ln in lines] == ["35%", "45%", "100%"]
    assert run_bar(1000, quiet=True)[0] is None


def test_study_removes_progress_left_by_a_killed_session(tmp_path, monkeypatch):
    """A stale progress.json of an unfinished run is removed before the runs start (its run
    writes its own anew), so the bar does not start from what the killed session had done."""
    from studies.running import study as study_mod
    st = study_mod.parse({"name": "t", "base": {"duration": 0.01}, "min_duration": 0.01,
                          "sweep": [{"name": "nu", "parameter": "nu", "values": [5.0]}]})
    spec = st.runs()[0]
    d = tmp_path / "runs" / spec.key
    d.mkdir(parents=True)
    (d / "progress.json").write_text('{"fraction": 0.7}')
    seen = []
    monkeypatch.setattr(runner, "_map", lambda tasks, *a: seen.extend(
        read_progress(t[4]) for t in tasks))
    (tmp_path / "samples").mkdir()
    (tmp_path / "samples" / runner.spec_sample(spec)).write_text(SAMPLE.read_text())
    runner.run_study(st, tmp_path, quiet=True)
    assert seen == [None]


FAKE_YADE = """#!{python}
# stands in for `yade -n -x SCRIPT OUT`: progress lines as confined_box.py prints them, and
# what progress.json held after each (read back from the folder the wrapper writes)
import json, sys, time
from pathlib import Path
out = Path(sys.argv[-1])
seen = []
for i in range(1, 5):
    print(f"progress {{i}} 8", flush=True)
    time.sleep(0.3)
    p = out / "progress.json"
    seen.append(json.loads(p.read_text()) if p.exists() else None)
(out / "seen.json").write_text(json.dumps(seen))
(out / "run.json").write_text(json.dumps({{"steps": 8, "dt": 1e-5, "wall_time_s": 1.0}}))
(out / "DONE").write_text("x")
"""


def test_yade_runs_write_progress_from_the_scripts_lines(tmp_path, monkeypatch):
    import sys
    from studies.running.yade_engine import execute_yade
    exe = tmp_path / "yade"
    exe.write_text(FAKE_YADE.format(python=sys.executable))
    exe.chmod(0o755)
    monkeypatch.setenv("VIBRO_YADE", str(exe))
    monkeypatch.setattr(rundir, "PROGRESS_EVERY", 0.0)
    d = tmp_path / "Y"
    execute_yade(load_sample(SAMPLE), RunParams(duration=0.01), d)
    seen = json.loads((d / "seen.json").read_text())
    assert [s["fraction"] for s in seen] == [1 / 8, 2 / 8, 3 / 8, 4 / 8]
    assert all(s["n_steps"] == 8 and "t" not in s for s in seen)
    assert not (d / "progress.json").exists() and read_progress(d) == 1.0


def test_bar_starts_from_resumed_work_and_the_eta_counts_only_new_work(capsys, monkeypatch):
    clock = iter([0.0, 10.0])
    monkeypatch.setattr(prog, "_clock", lambda: next(clock))
    monkeypatch.setattr(prog, "LINE_EVERY", 0.0)
    bar = Progress(4.0, "runs", "s", start={"a": (0.5, 2.0), "b": (0.0, 2.0)})
    assert bar.done == bar.initial == 1.0
    bar.partial("a", 0.75, 2.0)            # 0.5 s of work done in 10 s: 2.5 s left take 50 s
    assert "ETA 50 s" in capsys.readouterr().err


def test_preparation_in_a_log_prints_its_phases(tmp_path, capsys, monkeypatch):
    """`vibro prepare` off a terminal: a line of phase, time and state every LINE_EVERY s
    (here every report), through the compression and the settle; then the one result line."""
    from studies import cli
    monkeypatch.setattr(prog, "LINE_EVERY", 0.0)
    assert cli.main(["prepare", "--n-grains", "12", "--width", "0.2", "--out",
                     str(tmp_path / "p")]) == 0
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert lines and all(line.startswith("prepare [") for line in lines)
    phases = [line.split("]: ")[1].split()[0] for line in lines]
    assert phases[0] == "compress" and phases[-1] == "settle"
    assert phases == sorted(phases)                 # every compression line before the settle
    assert "contacts=" in lines[-1] and captured.out.startswith("wrote ")


def test_compiled_on_disk_sees_numba_write_its_cache(tmp_path, monkeypatch):
    """kernels.compiled_on_disk reads numba's cache index (internals): False for a cached
    function not compiled yet, True once its first call has written the cache. Catches numba
    moving those internals (then it would say True, or raise, before the first call)."""
    import numba
    from incore.mechanics import kernels
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    src = tmp_path / "fresh_kernel.py"
    src.write_text("from numba import njit\n\n@njit(cache=True)\ndef twice(x):\n    return 2 * x\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import fresh_kernel
    assert not kernels.compiled_on_disk(fresh_kernel.twice)
    assert fresh_kernel.twice(3) == 6
    assert kernels.compiled_on_disk(fresh_kernel.twice)


@pytest.mark.parametrize("tty, cached, quiet, shown", [(True, False, False, True),
                                                       (True, True, False, False),
                                                       (True, False, True, False),
                                                       (False, False, False, False)])
def test_note_compiling_only_on_a_terminal_before_a_compile(capsys, monkeypatch, tty, cached,
                                                            quiet, shown):
    """The one line before a first step that compiles: on a terminal only, not with --quiet,
    not when numba's cache holds the step."""
    import sys
    from incore.mechanics import kernels
    monkeypatch.setattr(kernels, "compiled_on_disk", lambda dispatcher=None: cached)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: tty)
    prog.note_compiling(quiet)
    err = capsys.readouterr().err
    assert ("compiling the solver's kernels" in err) == shown
    assert err.count("\n") == (1 if shown else 0)
