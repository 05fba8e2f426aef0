"""Studies: definitions and keys, the quick paper study end to end (the paper's trends), a
study killed with SIGKILL and resumed, and a study on a real dask.distributed LocalCluster."""
import json
import shutil
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from studies.running import study as study_mod

from clitools import vibro_main, vibro_process

ROOT = Path(__file__).resolve().parents[1]
FIGS = [2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21]

SMALL = """
name = "small"
engine = "incore"
seeds = [0, 1, 2]
min_periods = 2
min_duration = 0.4
[base]
fmax = 2.0e4
[[sweep]]
name = "nu"
parameter = "nu"
values = [5.0, 10.0]
"""


def vibro(*args, **kw):
    """`vibro ARGS` in a new process, with a timeout (clitools.TIMEOUT s unless given)."""
    return vibro_process(*args, **kw)


# ----------------------------------------------------------------------------- definitions
def test_paper_study_has_the_issue_shape():
    st = study_mod.load("paper")
    runs = st.runs()
    assert st.seeds == tuple(range(7))
    sweeps = {s[0]: s[2] for s in st.sweeps}
    assert len(sweeps["nu"]) >= 10 and min(sweeps["nu"]) == 1.0 and max(sweeps["nu"]) == 60.0
    assert sweeps["fmax"] == (5e3, 1e4, 1.5e4, 2e4) and len(sweeps["g"]) == 4
    for r in runs:
        p = r.params
        assert p["duration"] >= max(1.0, 4.0 / p["nu"]) - 1e-12
    n_points = len(sweeps["nu"]) + 3 + 3          # the baseline point is shared by the 3 sweeps
    assert len(runs) == 7 * n_points
    keys = [r.key for r in runs]
    assert len(set(keys)) == len(keys)
    base = [r for r in runs if r.params["nu"] == 5 and r.params["fmax"] == 2e4 and r.params["g"] == 9.81]
    assert len(base) == 7 and all(set(r.sweeps) == {"nu", "fmax", "g"} for r in base)


def test_quick_study_keeps_the_shape_with_fewer_runs():
    full, quick = study_mod.load("paper"), study_mod.load("paper", quick=True)
    assert [s[0] for s in quick.sweeps] == [s[0] for s in full.sweeps]
    assert len(quick.seeds) < len(full.seeds) and len(quick.runs()) < len(full.runs()) / 3
    assert quick.name == "paper-quick"


def test_keys_depend_on_parameters_and_seed_only():
    a = study_mod.parse(study_mod.tomllib.loads(SMALL)).runs()
    b = study_mod.parse(study_mod.tomllib.loads(SMALL)).runs()
    assert [r.key for r in a] == [r.key for r in b]
    assert a[0].key.startswith("nu5-fmax20000-g9.81-s0-")
    changed = study_mod.parse(study_mod.tomllib.loads(SMALL.replace("fmax = 2.0e4", "fmax = 1.0e4"))).runs()
    assert not {r.key for r in a} & {r.key for r in changed}


@pytest.mark.parametrize("text, msg", [
    ("name='x'\n[[sweep]]\nparameter='nus'\nvalues=[1.0]", "unknown parameter 'nus'"),
    ("name='x'\n[[sweep]]\nparameter='nu'\nvalues=[]", "non-empty list"),
    ("name='x'\n[[sweep]]\nparameter='nu'\nvalues=[-1.0]", "nu must be"),
    ("name='x'\nseeds=[-1]\n[[sweep]]\nparameter='nu'\nvalues=[1.0]", "seeds"),
    ("name='x'\n[base]\nmu=1\n[[sweep]]\nparameter='nu'\nvalues=[1.0]", "unknown parameter 'mu'"),
    ("name='x'\nengine='lmgc'\n[[sweep]]\nparameter='nu'\nvalues=[1.0]", "engine"),
    ("name='x'", "at least one [[sweep]]"),
])
def test_bad_study_files_are_refused(text, msg):
    with pytest.raises(study_mod.StudyError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        study_mod.parse(study_mod.tomllib.loads(text))


def test_quick_table_must_name_sweeps():
    text = SMALL + "\n[quick]\nfrequency = [1.0]\n"
    with pytest.raises(study_mod.StudyError, match="names no sweep 'frequency'"):
        study_mod.parse(study_mod.tomllib.loads(text), quick=True)


@pytest.mark.parametrize("args, msg", [
    (["nosuch"], "unknown study 'nosuch'"),
    (["missing.toml"], "study file not found"),
    (["paper", "--jobs", "0"], "must be >= 1"),
    (["paper", "--jobs", "x"], "not an integer"),
])
def test_study_cli_refuses_bad_input_in_one_line(tmp_path, monkeypatch, args, msg):
    monkeypatch.chdir(tmp_path)
    res = vibro_main("study", *args, "--out", tmp_path / "o")
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vibro: error:") and msg in lines[0]
    assert not (tmp_path / "o").exists()


def test_study_cli_refuses_a_foreign_folder(tmp_path):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "notes.txt").write_text("mine")
    res = vibro_main("study", "paper", "--quick", "--out", tmp_path / "o")
    assert res.returncode == 2 and "holds no study" in res.stderr
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["notes.txt"]


def test_bad_toml_is_one_line(tmp_path):
    (tmp_path / "s.toml").write_text("name = [")
    res = vibro_main("study", tmp_path / "s.toml", "--out", tmp_path / "o")
    assert res.returncode == 2 and "not valid TOML" in res.stderr and len(res.stderr.splitlines()) == 1


# ----------------------------------------------------------------------------- the quick study
@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("quick") / "paper"
    t0 = time.perf_counter()
    res = vibro("study", "paper", "--quick", "--jobs", "2", "--out", out, timeout=1800)
    assert res.returncode == 0, res.stderr[-3000:]
    return out, json.loads((out / "summary.json").read_text()), time.perf_counter() - t0


@pytest.mark.slow
def test_quick_study_reproduces_the_paper_trends(quick):
    out, s, _ = quick
    e = s["dx_max_exponent_nu"]["value"]
    assert -2.4 <= e <= -1.6, e
    assert s["I_max"]["value"] < 0.05
    runs = pd.read_csv(out / "tables" / "runs.csv")
    assert len(runs) == len(study_mod.load("paper", quick=True).runs())
    # net compaction: the jamming position goes down period after period, phi goes up
    assert (runs["compaction"] > 0).mean() > 0.8
    assert runs["compaction"].mean() > 0
    assert (runs["phi_end"] > runs["rho0"]).mean() > 0.6 and runs["eta"].median() > 0
    per = pd.read_csv(out / "tables" / "periods.csv")
    steady = per[~per["transient"]]
    first_last = steady.groupby("key")["x_j"].agg(["first", "last"])
    assert (first_last["last"] < first_last["first"]).mean() > 0.8
    # every steady period of every run has a jammed phase
    assert (steady["jammed_time"] > 0).all()


@pytest.mark.slow
def test_quick_study_writes_every_output(quick):
    out, s, _ = quick
    for n in FIGS:
        found = list((out / "figures").glob(f"fig{n:02d}_*.png"))
        assert len(found) == 1, f"figure {n}"
        assert found[0].stat().st_size > 5000
        assert found[0].with_suffix(".pdf").stat().st_size > 1000
    for key in ["dx_max_exponent_nu", "v_max_exponent_nu", "dx_max_exponent_fmax",
                "dx_max_exponent_g", "C", "nu_c", "eta_5hz", "I_max", "phi_initial", "rho0",
                "k", "k_prime", "f1", "f2", "f3"]:
        assert key in s and s[key]["value"] is not None, key
    for key in ["dx_max_exponent_nu", "C", "eta_5hz", "rho0", "k"]:
        lo, hi = s[key]["interval"]
        assert lo <= s[key]["value"] <= hi, key
    text = (out / "report.md").read_text()
    assert "| quantity | paper | ours" in text and "Wall time of this invocation" in text
    assert "figures/fig17_nu_scaling.png" in text
    for t in ("runs", "periods", "points"):
        assert (out / "tables" / f"{t}.csv").stat().st_size > 100
    assert not list(out.rglob(".*.tmp"))


@pytest.mark.slow
def test_quick_study_second_invocation_skips_everything(quick):
    out, s, _ = quick
    before = (out / "tables" / "runs.csv").read_text()
    res = vibro("study", "paper", "--quick", "--out", out, "--quiet")
    assert res.returncode == 0
    assert "0 runs made" in res.stdout
    assert (out / "tables" / "runs.csv").read_text() == before
    hist = json.loads((out / "invocations.json").read_text())
    assert [h["ran"] for h in hist] == [len(study_mod.load("paper", quick=True).runs()), 0]
    assert "All 2 invocations on this folder" in (out / "report.md").read_text()


# ----------------------------------------------------------------------------- resume, dask
def _timeseries(out):
    return {d.name: (d / "timeseries.csv").read_bytes() for d in sorted((out / "runs").iterdir())}


@pytest.fixture(scope="module")
def small_reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("small")
    (d / "small.toml").write_text(SMALL)
    res = vibro("study", d / "small.toml", "--jobs", "1", "--out", d / "ref", "--quiet")
    assert res.returncode == 0, res.stderr[-3000:]
    return d


@pytest.mark.slow
def test_killed_study_resumes_to_the_same_results(small_reference):
    d = small_reference
    out = d / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "studies.cli", "study", d / "small.toml",
                             "--jobs", "1", "--out", out, "--quiet"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline and not list(out.glob("runs/*/DONE")):
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    done = len(list(out.glob("runs/*/DONE")))
    assert 1 <= done < 6, done          # killed part way
    assert not (out / "summary.json").exists()
    res = vibro("study", d / "small.toml", "--jobs", "1", "--out", out, "--quiet")
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"{6 - done} runs made, {done} already done" in res.stdout
    assert _timeseries(out) == _timeseries(d / "ref")
    cols = lambda p: pd.read_csv(p).drop(columns=["wall_time_s"])
    pd.testing.assert_frame_equal(cols(out / "tables" / "runs.csv"), cols(d / "ref" / "tables" / "runs.csv"))


def _run_bytes(out):
    """Every run's timeseries.csv and snapshots.npz bytes and its params.json but the path of
    its sample (inside this study's folder), by key."""
    got = {}
    for d in sorted((out / "runs").iterdir()):
        for f in ("timeseries.csv", "snapshots.npz"):
            got[d.name, f] = (d / f).read_bytes()
        rec = json.loads((d / "params.json").read_text())
        assert rec.pop("sample_source").startswith(str(out / "samples"))
        got[d.name, "params.json"] = rec
    return got


@pytest.mark.slow
def test_the_process_pool_gives_the_bytes_of_jobs_1(small_reference):
    """--jobs 1 runs in this process; --jobs 2 in a pool of spawned processes (other imports,
    another numba cache load): the same bytes of every run and the same tables."""
    d = small_reference
    res = vibro("study", d / "small.toml", "--jobs", "2", "--out", d / "pool", "--quiet")
    assert res.returncode == 0, res.stderr[-3000:]
    assert "6 runs made" in res.stdout
    assert _run_bytes(d / "pool") == _run_bytes(d / "ref")
    cols = lambda p: pd.read_csv(p).drop(columns=["wall_time_s"])
    pd.testing.assert_frame_equal(cols(d / "pool" / "tables" / "runs.csv"), cols(d / "ref" / "tables" / "runs.csv"))


@pytest.mark.slow
@pytest.mark.needs("distributed")
def test_study_on_a_dask_local_cluster(small_reference):
    """The same study on a dask.distributed LocalCluster of two worker processes: the bytes of
    --jobs 1 (and so of the process pool, above)."""
    import distributed
    d = small_reference
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        res = vibro("study", d / "small.toml", "--scheduler", cluster.scheduler_address,
                    "--out", d / "dask", "--quiet")
        assert res.returncode == 0, res.stderr[-3000:]
        assert "6 runs made" in res.stdout
    assert _run_bytes(d / "dask") == _run_bytes(d / "ref")
    s = json.loads((d / "dask" / "summary.json").read_text())
    assert s["runs"] == 6


def test_unreachable_scheduler_is_one_line(tmp_path):
    (tmp_path / "s.toml").write_text(SMALL)
    res = vibro_main("study", tmp_path / "s.toml", "--scheduler", "tcp://127.0.0.1:9", "--out",
                     tmp_path / "o")
    assert res.returncode == 2, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "scheduler" in res.stderr


def test_forked_map_keeps_the_order_closures_and_errors():
    """The analysis' map: the loop's results in its order, a closure over local data (a figure's
    builder) usable on the forked side, and an error raised here. Catches a pool that returns
    results as they finish, or that pickles the items (closures do not pickle)."""
    from studies.outputs.forked import forked_map
    scale = np.arange(5.0)
    items = [lambda k=k: scale[k] * 2 for k in range(5)] * 3
    assert forked_map(lambda f: f(), items, jobs=2) == [f() for f in items]
    assert forked_map(lambda x: x + 1, [1], jobs=2) == [2]
    with pytest.raises(ZeroDivisionError):
        forked_map(lambda x: 1 / x, [1, 0, 2], jobs=2)


def flaky_execute(sample, run, out, sample_path=None):
    """incore's execute, except that every 10 Hz run fails."""
    if run.nu == 10.0:
        raise RuntimeError("boom at 10 Hz")
    from incore.experiment.rundir import execute
    return execute(sample, run, out, sample_path=sample_path)


@pytest.mark.slow
def test_a_failed_run_is_reported_and_the_others_go_on(tmp_path, monkeypatch, capsys):
    from studies.outputs import report
    from studies.running import runner
    monkeypatch.setitem(runner.EXECUTORS, "incore", f"{__name__}:flaky_execute")
    st = study_mod.parse(study_mod.tomllib.loads(SMALL.replace("seeds = [0, 1, 2]", "seeds = [0]")))
    info = runner.run_study(st, tmp_path / "o", jobs=1, quiet=True)
    bad = [r for r in st.runs() if r.params["nu"] == 10.0]
    assert [f["key"] for f in info["failed"]] == [bad[0].key]
    assert "boom at 10 Hz" in info["failed"][0]["error"]
    assert f"{bad[0].key} failed: RuntimeError: boom at 10 Hz" in capsys.readouterr().err
    good = [r for r in st.runs() if r.params["nu"] != 10.0]
    assert all((tmp_path / "o" / "runs" / r.key / "DONE").exists() for r in good)
    fin = report.finish(st, tmp_path / "o", info)
    assert fin["results"].missing == [bad[0].key]
    assert "Failed: `" + bad[0].key in (tmp_path / "o" / "report.md").read_text()


def incore_as_yade(sample, run, out, sample_path=None):
    """incore's execute, labelled as the other engine: a cross-check of incore against itself."""
    from incore.experiment.rundir import execute, write_json
    info = execute(sample, run, out, sample_path=sample_path)
    rec = json.loads((Path(out) / "params.json").read_text())
    write_json(Path(out) / "params.json", dict(rec, engine="yade"))
    return info


@pytest.mark.slow
def test_two_engine_study_compares_them_on_the_same_packings(tmp_path, monkeypatch):
    """With the same solver behind both names, every ratio is exactly 1 and the exponents agree."""
    from studies.outputs import report
    from studies.running import runner
    monkeypatch.setitem(runner.EXECUTORS, "yade", f"{__name__}:incore_as_yade")
    text = SMALL.replace('engine = "incore"', 'engines = ["incore", "yade"]').replace(
        "seeds = [0, 1, 2]", "seeds = [0, 1]")
    st = study_mod.parse(study_mod.tomllib.loads(text))
    assert len(st.runs()) == 2 * 2 * 2 and {r.engine for r in st.runs()} == {"incore", "yade"}
    info = runner.run_study(st, tmp_path / "o", jobs=1, quiet=True)
    assert not info["failed"]
    assert len(list((tmp_path / "o" / "samples").iterdir())) == 2     # shared by the engines
    fin = report.finish(st, tmp_path / "o", info)
    comp = fin["summary"]["comparison"]
    ratios = comp["dx_max_ratio_yade_over_incore"]
    assert [r["nu"] for r in ratios] == [5.0, 10.0]
    assert all(r["ratio"] == pytest.approx(1.0, abs=1e-12) and r["n"] == 2 for r in ratios)
    assert comp["dx_max_exponent_nu_yade"]["value"] == pytest.approx(comp["dx_max_exponent_nu_incore"]["value"])
    assert set(comp["costs"]) == {"incore", "yade"}
    md = (tmp_path / "o" / "report.md").read_text()
    assert "## Engines compared" in md and "| 10 | 1.00" in md
    # the analysis on two forked processes writes the same tables and summary as on one
    # (catches results out of the runs' order, or a figure's or a run's result lost)
    shutil.copytree(tmp_path / "o", tmp_path / "o2")
    fin2 = report.finish(st, tmp_path / "o2", info, jobs=2)
    timing = ("analysis_s", "wall_time_s", "invocations", "figures")
    strip = lambda d: {k: v for k, v in d.items() if k not in timing}
    assert strip(json.loads((tmp_path / "o2" / "summary.json").read_text())) == \
        strip(json.loads((tmp_path / "o" / "summary.json").read_text()))
    assert set(fin2["figures"]) == set(fin["figures"])
    for f in (tmp_path / "o" / "tables").iterdir():
        assert (tmp_path / "o2" / "tables" / f.name).read_bytes() == f.read_bytes(), f.name
    for name in ("cross_x_t", "cross_phi_t", "cross_dx_nu"):
        assert (tmp_path / "o" / "figures" / f"{name}.png").stat().st_size > 5000


def test_variants_are_engines_with_settings_of_their_own():
    text = SMALL.replace('engine = "incore"', 'engines = ["incore", "yade", "yade_half_dt"]') + """
[variants.yade_half_dt]
engine = "yade"
options = {dt_factor = 0.125}
"""
    st = study_mod.parse(study_mod.tomllib.loads(text))
    runs = st.runs()
    assert len(runs) == 3 * 3 * 2
    v = [r for r in runs if r.label == "yade_half_dt"]
    assert len(v) == 6 and all(r.engine == "yade" and r.options == {"dt_factor": 0.125} for r in v)
    assert all(r.key.startswith("yade_half_dt-nu") for r in v)
    plain = {r.key.split("-", 1)[1].rsplit("-", 1)[0] for r in runs if r.label == "yade"}
    assert plain == {r.key.split("-", 1)[1].rsplit("-", 1)[0] for r in v}   # same points
    assert {r.label for r in runs} == {"incore", "yade", "yade_half_dt"}
    for variants, msg in (('[variants.yade]\nengine = "yade"', "named like an engine"),
                          ('[variants.v]\nengine = "yade"\noptions = {dt_facor = 0.1}', "unknown yade option"),
                          ('[variants.v]\nengine = "incore"\noptions = {dt = 1e-4}', "takes no options")):
        t = SMALL.replace('engine = "incore"', 'engines = ["incore", "%s"]' % variants.split("]")[0].split(".")[1]) + "\n" + variants + "\n"
        with pytest.raises(study_mod.StudyError, match=msg):
            study_mod.parse(study_mod.tomllib.loads(t))
    bad = text.replace("[variants.yade_half_dt]", "[variants.Yade-half]").replace(
        '"yade_half_dt"]', '"Yade-half"]')
    with pytest.raises(study_mod.StudyError, match="lower-case"):
        study_mod.parse(study_mod.tomllib.loads(bad))
    with pytest.raises(study_mod.StudyError, match="a \\[variants\\] name"):
        study_mod.parse(study_mod.tomllib.loads(SMALL.replace('engine = "incore"', 'engines = ["incore", "lmgc"]')))


def test_crosscheck_study_has_the_issue_shape():
    st = study_mod.load("crosscheck")
    assert st.all_engines() == ("incore", "yade", "yade_half_dt")
    assert {r.params["nu"] for r in st.runs()} == {2.5, 5.0, 10.0, 20.0}
    assert st.seeds == (0, 1, 2) and {r.params["fmax"] for r in st.runs()} == {2e4}
    q = study_mod.load("crosscheck", quick=True)
    assert q.seeds == (0,) and {r.params["nu"] for r in q.runs()} == {5.0, 10.0}


def test_ratios_pair_the_same_point_and_packing():
    """Two engines, a sweep of wall_mass beside ν: every pair is (same point, same seed), a
    missing run leaves its point with fewer seeds instead of pairing the wrong runs."""
    from studies.outputs import crosscheck
    rows = []
    for engine, fac in (("incore", 1.0), ("yade", 1.1)):
        for wm in (15.0, 30.0):
            for seed in (0, 1):
                if engine == "yade" and wm == 15.0 and seed == 0:
                    continue                      # this run did not finish
                rows.append({"engine": engine, "point": f"p{wm}", "seed": seed, "nu": 5.0,
                             "fmax": 2e4, "g": 9.81, "sweeps": "nu",
                             "dx_max": fac * (1e-3 if wm == 15.0 else 2e-3) * (1 + 0.1 * seed)})

    class R:
        runs = pd.DataFrame(rows)
    q = crosscheck.ratios(R, "incore", "yade")
    assert list(q["n"]) == [1, 2]
    assert q["ratio"].to_numpy() == pytest.approx([1.1, 1.1])
