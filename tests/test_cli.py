"""The `vibro` command line: bad input is refused in one line (exit 2) before anything is written;
a good run writes a complete run directory; a finished run is not redone; an interrupted run
resumes from its checkpoint and gives the same numbers as an uninterrupted one."""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import incore
from incore.experiment.params import RunParams
from incore.experiment.sample import load_sample
from incore.experiment.rundir import execute

from clitools import vibro_main, vibro_process

REPO = Path(__file__).resolve().parents[1]
SAMPLE = Path(incore.__file__).resolve().parent / "data" / "paper_box_seed0.json"
RUN_FILES = ["params.json", "sample.json", "timeseries.csv", "snapshots.npz", "run.json", "DONE"]
MIN_COLUMNS = ["t", "x", "v", "f", "f_g", "phi", "p", "n_contacts", "iterations", "residual",
               "max_overlap"]


def vibro(*args, cache):
    """`vibro ARGS` (in this process: clitools.vibro_main) with the cache folder redirected."""
    return vibro_main(*args, env={"VIBRO_CACHE": cache})


def assert_usage_error(res):
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    lines = res.stderr.splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("vibro: error:"), res.stderr
    assert lines[0][len("vibro: error:"):].strip(), res.stderr       # says something
    assert res.stderr.strip() == lines[0].strip(), res.stderr


def run_args(out, *extra, sample=SAMPLE, duration=0.02):
    args = ["run", "--out", out, "--duration", duration, "--quiet"]
    if sample is not None:
        args += ["--sample", sample]
    return args + list(extra)


@pytest.fixture
def cache(tmp_path):
    d = tmp_path / "cache"
    d.mkdir()
    return d


# --------------------------------------------------------------------------- bad input
BAD_FLAGS = {
    "nu-negative": ["--nu", "-1"],
    "nu-zero": ["--nu", "0"],
    "dt-zero": ["--dt", "0"],
    "fmax-text": ["--fmax", "abc"],
    "fmax-nan": ["--fmax", "nan"],
    "fmax-inf": ["--fmax", "inf"],
    "mu-negative": ["--mu", "-0.1"],
    "mu-vwall-negative": ["--mu-vwall", "-1"],
    "unknown-option": ["--bogus", "1"],
    "fmin-above-fmax": ["--fmin", "3e4", "--fmax", "2e4"],
    "stride-zero": ["--stride", "0"],
    "max-iter-fraction": ["--max-iter", "1.5"],
    "engine-unknown": ["--engine", "lmgc90"],
    "nlgs-order-unknown": ["--nlgs-order", "red-black"],
    "nlgs-strips-zero": ["--nlgs-strips", "0"],
}


@pytest.mark.parametrize("flags", list(BAD_FLAGS.values()), ids=list(BAD_FLAGS))
def test_bad_flag(tmp_path, cache, flags):
    out = tmp_path / "out"
    assert_usage_error(vibro(*run_args(out, *flags), cache=cache))
    assert not out.exists()


def _write_bad_samples(tmp_path):
    good = json.loads(SAMPLE.read_text())
    not_json = tmp_path / "not_json.json"
    not_json.write_text("{this is not json")
    no_grains = tmp_path / "no_grains.json"
    s = dict(good)
    del s["grains"]
    no_grains.write_text(json.dumps(s))
    neg_mass = tmp_path / "neg_mass.json"
    s = json.loads(SAMPLE.read_text())
    s["grains"][3]["mass"] = -1.0
    neg_mass.write_text(json.dumps(s))
    top_list = tmp_path / "list.json"
    top_list.write_text("[1, 2]")
    return {"missing": tmp_path / "nonexistent.json", "not-json": not_json,
            "no-grains": no_grains, "negative-mass": neg_mass, "top-level-list": top_list,
            "directory": tmp_path}


@pytest.mark.parametrize("kind", ["missing", "not-json", "no-grains", "negative-mass",
                                  "top-level-list", "directory"])
def test_bad_sample(tmp_path, cache, kind):
    sample = _write_bad_samples(tmp_path)[kind]
    out = tmp_path / "out"
    assert_usage_error(vibro(*run_args(out, sample=sample), cache=cache))
    assert not out.exists()


BAD_TOML = {
    "syntax": "nu = = 3\n",
    "unknown-key": "nu = 5.0\nbogus = 1\n",
    "unknown-key-in-run-table": "[run]\nbogus = 1\n",
    "string-value": 'nu = "fast"\n',
    "bool-value": "fmax = true\n",
    "array-value": "[run]\nnu = [1, 2]\n",
    "nu-negative": "nu = -5\n",
    "nu-inf": "[run]\nnu = inf\n",
    "stride-fraction": "stride = 1.5\n",
    "stride-inf": "stride = inf\n",
    "seed-fraction": "seed = 2.5\n",
    "run-not-a-table": "run = 3\n",
    "fmin-above-fmax": "fmin = 3e4\nfmax = 2e4\n",
}


@pytest.mark.parametrize("text", list(BAD_TOML.values()), ids=list(BAD_TOML))
def test_bad_config(tmp_path, cache, text):
    cfg = tmp_path / "run.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    assert_usage_error(vibro(*run_args(out, "--config", cfg), cache=cache))
    assert not out.exists()


def test_missing_config(tmp_path, cache):
    out = tmp_path / "out"
    assert_usage_error(vibro(*run_args(out, "--config", tmp_path / "nope.toml"), cache=cache))
    assert not out.exists()


def test_config_is_directory(tmp_path, cache):
    out = tmp_path / "out"
    assert_usage_error(vibro(*run_args(out, "--config", tmp_path), cache=cache))
    assert not out.exists()


def test_config_flag_precedence(tmp_path, cache):
    """A bad value in the config is overridden by a good flag (defaults < config < flags)."""
    cfg = tmp_path / "run.toml"
    cfg.write_text("nu = -5\n")
    out = tmp_path / "out"
    res = vibro(*run_args(out, "--config", cfg, "--nu", "7", duration=0.005), cache=cache)
    assert res.returncode == 0, res.stderr
    assert json.loads((out / "params.json").read_text())["params"]["nu"] == 7.0


def _unchanged_file(path: Path):
    path.write_bytes(b"precious content\n")
    before = (path.read_bytes(), path.stat().st_mtime_ns)
    return lambda: (path.read_bytes(), path.stat().st_mtime_ns) == before


def test_run_out_is_existing_file(tmp_path, cache):
    out = tmp_path / "a_file"
    unchanged = _unchanged_file(out)
    assert_usage_error(vibro(*run_args(out), cache=cache))
    assert out.is_file() and unchanged()


def test_run_out_under_existing_file(tmp_path, cache):
    parent = tmp_path / "a_file"
    unchanged = _unchanged_file(parent)
    assert_usage_error(vibro(*run_args(parent / "sub"), cache=cache))
    assert parent.is_file() and unchanged()


def test_run_out_nonempty_foreign_folder(tmp_path, cache):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    assert_usage_error(vibro(*run_args(out), cache=cache))
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_prepare_out_is_existing_file(tmp_path, cache):
    out = tmp_path / "a_file"
    unchanged = _unchanged_file(out)
    assert_usage_error(vibro("prepare", "--out", out, cache=cache))
    assert out.is_file() and unchanged()
    assert not any(cache.iterdir())


def test_prepare_out_under_existing_file(tmp_path, cache):
    parent = tmp_path / "a_file"
    unchanged = _unchanged_file(parent)
    assert_usage_error(vibro("prepare", "--out", parent / "sub", cache=cache))
    assert unchanged()


@pytest.mark.parametrize("flags", [["--n-grains", "0"], ["--width", "-1"], ["--seed", "-3"],
                                   ["--bogus"]], ids=["n-grains-0", "width-neg", "seed-neg", "bogus"])
def test_prepare_bad_flags(tmp_path, cache, flags):
    out = tmp_path / "out"
    assert_usage_error(vibro("prepare", "--out", out, *flags, cache=cache))
    assert not out.exists()


def test_bench_bad_input(tmp_path, cache):
    assert_usage_error(vibro("bench", "--duration", "0", cache=cache))
    assert_usage_error(vibro("bench", "--sample", tmp_path / "none.json", cache=cache))
    assert_usage_error(vibro("bench", "--threads", "999", cache=cache))
    assert_usage_error(vibro("bench", "--nlgs-order", "red-black", cache=cache))
    assert_usage_error(vibro("bench", "--tile", "0", "2", cache=cache))


def test_run_missing_out(cache):
    assert_usage_error(vibro("run", "--sample", SAMPLE, cache=cache))


def test_unknown_command(cache):
    assert_usage_error(vibro("frobnicate", cache=cache))


# --------------------------------------------------------------------------- good runs
@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """One short good run through the command line: (run dir, cache dir, CompletedProcess)."""
    base = tmp_path_factory.mktemp("good")
    cache = base / "cache"
    cache.mkdir()
    out = base / "D"
    res = vibro(*run_args(out), cache=cache)
    return out, cache, res


def test_good_run_writes_run_directory(finished):
    out, cache, res = finished
    assert res.returncode == 0, res.stderr
    assert res.stderr == ""
    for name in RUN_FILES:
        assert (out / name).is_file(), name
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    for col in MIN_COLUMNS:
        assert col in header, col
    rec = json.loads((out / "params.json").read_text())
    assert rec["engine"] == "incore"
    assert rec["version"] == incore.__version__
    assert rec["seed"] == 0
    fields = {f.name for f in dataclasses.fields(RunParams)}
    assert fields <= set(rec["params"])
    # the run as applied: the order "auto" resolved for the box (95 grains: sequential)
    assert rec["params"] == dataclasses.asdict(RunParams(duration=0.02).for_grains(95))
    assert rec["params"]["nlgs_order"] == "sequential"
    rows = (out / "timeseries.csv").read_text().splitlines()[1:]
    n_steps = RunParams(duration=0.02).n_steps
    assert len(rows) == n_steps + 1             # t = 0 and every step (stride 1)
    assert all(len(r.split(",")) == len(header) for r in rows)
    info = json.loads((out / "run.json").read_text())
    assert info["steps"] == n_steps and info["engine"] == "incore"
    assert json.loads((out / "sample.json").read_text()) == load_sample(SAMPLE)
    with np.load(out / "snapshots.npz") as z:
        assert len(z["t"]) == info["snapshots"] >= 1
    assert not any(cache.iterdir())             # --sample given: nothing prepared or cached


def test_good_run_leaves_no_temporary_files(finished):
    out, _, res = finished
    assert res.returncode == 0, res.stderr
    names = [p.name for p in out.iterdir()]
    assert not [n for n in names if n.endswith(".tmp") or n.startswith(".")], names
    assert "checkpoint.npz" not in names
    assert sorted(names) == sorted(RUN_FILES)


def test_finished_run_is_not_redone(finished):
    out, cache, res = finished
    assert res.returncode == 0, res.stderr
    before = {n: ((out / n).stat().st_mtime_ns, (out / n).read_bytes()) for n in RUN_FILES}
    again = vibro(*run_args(out), cache=cache)
    assert again.returncode == 0, again.stderr
    after = {n: ((out / n).stat().st_mtime_ns, (out / n).read_bytes()) for n in RUN_FILES}
    assert after == before                      # timeseries.csv (and the rest) not rewritten


def test_finished_run_other_parameters_refused(finished):
    out, cache, res = finished
    assert res.returncode == 0, res.stderr
    mtime = (out / "timeseries.csv").stat().st_mtime_ns
    assert_usage_error(vibro(*run_args(out, "--nu", "7"), cache=cache))
    assert_usage_error(vibro(*run_args(out, duration=0.03), cache=cache))
    assert (out / "timeseries.csv").stat().st_mtime_ns == mtime
    assert sorted(p.name for p in out.iterdir()) == sorted(RUN_FILES)


def test_run_into_empty_existing_folder(tmp_path, cache):
    out = tmp_path / "out"
    out.mkdir()
    res = vibro(*run_args(out, duration=0.005), cache=cache)
    assert res.returncode == 0, res.stderr
    assert (out / "DONE").is_file()


# --------------------------------------------------------------------------- resume
class Interrupt:
    def __init__(self, after):
        self.after = after
        self.calls = []

    def __call__(self, done, total):
        self.calls.append((done, total))
        if done >= self.after:
            raise KeyboardInterrupt


def test_interrupted_run_resumes_without_loss(tmp_path, monkeypatch):
    monkeypatch.setenv("VIBRO_CACHE", str(tmp_path / "cache"))
    sample = load_sample(SAMPLE)
    run = RunParams(duration=0.05)
    assert run.n_steps == 200

    ref = tmp_path / "ref"
    info_ref = execute(sample, run, ref, sample_path=SAMPLE)
    assert info_ref["steps"] == 200 and not info_ref["resumed"]

    d = tmp_path / "D"
    stop = Interrupt(after=100)
    with pytest.raises(KeyboardInterrupt):
        execute(sample, run, d, sample_path=SAMPLE, progress=stop, checkpoint_every=0)
    assert stop.calls == [(50, 200), (100, 200)]     # every 50 steps
    names = {p.name for p in d.iterdir()}
    assert "DONE" not in names and "timeseries.csv" not in names and "run.json" not in names
    assert {"checkpoint.npz", "params.json", "sample.json"} <= names
    assert not [n for n in names if n.endswith(".tmp")], names
    with np.load(d / "checkpoint.npz") as z:
        assert 0 < int(z["steps"]) < 200

    seen = []
    info = execute(sample, run, d, sample_path=SAMPLE, progress=lambda a, b: seen.append(a))
    assert info["resumed"] and info["steps"] == 200
    assert seen and seen[0] > 50                   # it continued, it did not start over
    assert (d / "timeseries.csv").read_bytes() == (ref / "timeseries.csv").read_bytes()
    assert (d / "params.json").read_bytes() == (ref / "params.json").read_bytes()
    assert (d / "DONE").is_file() and not (d / "checkpoint.npz").exists()
    # the same bytes (array values alike were not enough: the contacts' integer columns came
    # back float64 from the checkpoint)
    assert (d / "snapshots.npz").read_bytes() == (ref / "snapshots.npz").read_bytes()
    with np.load(d / "snapshots.npz") as a, np.load(ref / "snapshots.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert info["unconverged_steps"] == info_ref["unconverged_steps"]
    assert info["snapshots"] == info_ref["snapshots"]


# --------------------------------------------------------------------------- help
HELP = {
    (): ["prepare", "run", "bench", "--version"],
    ("run",): ["--nu", "--fmax", "--fmin", "--dt", "--duration", "--mu", "--mu-vwall", "--nlgs-order",
               "--sample", "--config", "--out", "--quiet", "--stride"],
    ("prepare",): ["--seed", "--n-grains", "--width", "--out"],
    ("bench",): ["--json", "--duration", "--sample", "--tile", "--nlgs-order", "--nlgs-strips",
                 "--threads"],
}


@pytest.mark.parametrize("cmd", list(HELP), ids=lambda c: " ".join(c) or "top")
def test_help(tmp_path, cmd):
    res = vibro(*cmd, "--help", cache=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stderr == ""
    for opt in HELP[cmd]:
        assert opt in res.stdout, (opt, res.stdout)


def test_entry_point_and_version(tmp_path):
    exe = Path(sys.executable).with_name("vibro")
    if not exe.exists():
        exe = shutil.which("vibro")
    if exe is None:
        pytest.skip("no vibro entry point on this interpreter")
    env = dict(os.environ, VIBRO_CACHE=str(tmp_path))
    res = subprocess.run([str(exe), "run", "--help"], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0 and "--nu" in res.stdout
    res = subprocess.run([str(exe), "--version"], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0 and incore.__version__ in res.stdout
    res = subprocess.run([str(exe), "run", "--nu", "0", "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert_usage_error(res)
    assert not (tmp_path / "o").exists()


def test_a_run_killed_inside_its_first_write_starts_again(tmp_path, paper_sample):
    """SIGKILL between mkstemp and os.replace leaves '.params.json.XXXX.tmp' alone in the
    folder: the folder is still a new run, not 'a folder that holds no run'."""
    from incore.experiment.params import RunParams
    from incore.experiment.rundir import execute
    out = tmp_path / "r"
    out.mkdir()
    (out / ".params.json.abcd1234.tmp").write_text("{")
    execute(paper_sample, RunParams(duration=0.01), out)
    assert (out / "DONE").exists()
    for mine in ("notes.txt", ".notes.tmp", ".params.json.short.tmp"):   # not atomic_write's
        other = tmp_path / mine.replace(".", "_")
        other.mkdir()
        (other / mine).write_text("mine")
        with pytest.raises(ValueError, match="holds no run"):
            execute(paper_sample, RunParams(duration=0.01), other)
        assert (other / mine).read_text() == "mine"


# --------------------------------------------------------------------------- bad physics input
def _sample_with(tmp_path, change):
    s = json.loads(SAMPLE.read_text())
    change(s)
    path = tmp_path / "bad_sample.json"
    path.write_text(json.dumps(s))
    return path


def _tiny_grain(s):
    """Grain 3 shrunk to sides of 1e-9 m, its mass and inertia with it (the issue's case)."""
    g = s["grains"][3]
    g["vertices"] = [[x * 1e-9 / 0.02, y * 1e-9 / 0.02] for x, y in g["vertices"]]
    g["mass"], g["inertia"] = g["mass"] * 1e-14, g["inertia"] * 1e-28


DEGENERATE = {
    "grain-of-1e-9-m": (_tiny_grain, "grain 3 is degenerate"),
    "sliver": (lambda s: s["grains"][5].update(vertices=[[-0.02, -1e-5], [0.02, -1e-5], [0.02, 1e-5],
                                                          [-0.02, 1e-5]]), "grain 5 is degenerate: a sliver"),
    "mass-near-zero": (lambda s: s["grains"][7].update(mass=1e-9), "grain 7 is degenerate: of density"),
    "inertia-impossible": (lambda s: s["grains"][9].update(inertia=s["grains"][9]["mass"]), "grain 9 is degenerate: of inertia"),
    "grain-outside-the-box": (lambda s: s["grains"][2].update(x=-0.3), "grain 2 lies outside the box"),
}


@pytest.mark.parametrize("kind", list(DEGENERATE))
def test_degenerate_sample_is_refused(tmp_path, cache, kind):
    change, msg = DEGENERATE[kind]
    out = tmp_path / "out"
    res = vibro(*run_args(out, sample=_sample_with(tmp_path, change)), cache=cache)
    assert_usage_error(res)
    assert msg in res.stderr
    assert not out.exists()


@pytest.mark.parametrize("flags, msg", [
    (["--dt", "0.1"], "does not resolve the smallest grain"),            # ran, D 9 m outside
    (["--dt", "2e-3"], "does not resolve the smallest grain"),           # 14.5 mm a step: > d_min / 2
    (["--nu", "1e9"], "the step aliases the drive"),                     # 4e-6 steps a period
    (["--nu", "2001"], "the step aliases the drive"),                    # just under 2 steps
    (["--nu", "1.1e4", "--dt", "5e-5"], "the step aliases the drive"),
], ids=["dt-0.1", "dt-2e-3", "nu-1e9", "nu-2001", "nu-1.1e4-dt-5e-5"])
def test_a_step_that_cannot_resolve_the_run_is_refused(tmp_path, cache, flags, msg):
    out = tmp_path / "out"
    res = vibro(*run_args(out, *flags, duration=1.0), cache=cache)
    assert_usage_error(res)
    assert msg in res.stderr
    assert not out.exists()


def test_the_aliasing_limit_is_two_steps_a_period():
    from incore.experiment.params import RunParamsError, check_resolution
    sample = load_sample(SAMPLE)
    assert check_resolution(RunParams(nu=1999.0, dt=2.5e-4, duration=0.01), sample)   # a warning
    with pytest.raises(RunParamsError, match="aliases"):
        RunParams(nu=2001.0, dt=2.5e-4).validate()
    assert check_resolution(RunParams(), sample) == []              # the defaults: no warning
    assert check_resolution(RunParams(nu=60.0), sample) == []       # the paper's fastest drive


@pytest.mark.parametrize("flags, msg", [
    (["--nu", "300"], "only 13.3 steps per drive period"),
    (["--dt", "1e-3"], "cross 29% of the smallest grain"),
])
def test_a_coarse_step_runs_with_a_one_line_warning(tmp_path, flags, msg):
    """Where a user may mean it (a coarse but sound step), the run goes on with one warning line
    (in a real process: the line as a user sees it)."""
    out = tmp_path / "out"
    res = vibro_process(*run_args(out, *flags, duration=0.01), env={"VIBRO_CACHE": tmp_path / "c"})
    assert res.returncode == 0, res.stderr
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("vibro: warning: ") and msg in lines[0], lines
    assert (out / "DONE").exists()


@pytest.mark.parametrize("flags, msg", [
    (["--n-grains", "3"], "too few grains for the box: 3 grains in 0.05 m fill 1 column(s) × 3 row(s)"),
    (["--n-grains", "4", "--width", "0.4"], "too few grains for the box"),
])
def test_prepare_too_few_grains_for_the_box(tmp_path, cache, flags, msg):
    """Refused before the preparation (it used to run 40 s and end in a ZeroDivisionError)."""
    out = tmp_path / "out"
    res = vibro("prepare", *flags, "--out", out, cache=cache)
    assert_usage_error(res)
    assert msg in res.stderr and not out.exists()


def test_prepare_refuses_a_pile_too_low_for_the_control_volume(tmp_path, cache, monkeypatch):
    """A network that passes the count but settles below 1.5 d_max (9 grains in 4 × 3 sites:
    every seed 0-5 leaves the control volume's top 12-23 mm below its floor; 12 grains were
    marginal, 5 mm above with seed 1 since the corner contacts): one line, exit 2, no
    sample.json, as `vibro run --sample` would refuse it."""
    from incore.experiment import prepare as prep_mod
    real = prep_mod.prepare
    monkeypatch.setattr("studies.cli.prepare", lambda seed, cfg, progress=None: real(seed, cfg))
    out = tmp_path / "out"
    res = vibro("prepare", "--n-grains", "9", "--width", "0.2", "--seed", "1", "--out", out, cache=cache)
    assert_usage_error(res)
    assert "control volume is empty" in res.stderr and not out.exists()


# --------------------------------------------------------------------------- runaway runs
def _corrupting(at_step, corrupt):
    """A build_run whose Simulation has `corrupt(sim)` done to it right after step at_step."""
    from incore.experiment import box

    def build(sample, run, backend="numba"):
        sim = box.build_run(sample, run, backend=backend)
        step = sim.step

        def stepped():
            res = step()
            if sim.steps == at_step:
                corrupt(sim)
            return res
        sim.step = stepped
        return sim
    return build


RUNAWAYS = {
    "non-finite": (lambda sim: sim.v.__setitem__((17, 0), float("nan")), "grain 17 has a non-finite"),
    "through-the-floor": (lambda sim: sim.q.__setitem__((23, 1), -0.5), "grain 23 at"),
    "wall-D-away": (lambda sim: sim.q.__setitem__((sim.wall_index["right"], 0), 9.4), "wall right moved"),
}


@pytest.mark.parametrize("kind", list(RUNAWAYS))
def test_a_runaway_run_stops_naming_step_and_grain_and_keeps_its_checkpoint(tmp_path, monkeypatch, kind):
    corrupt, msg = RUNAWAYS[kind]
    monkeypatch.setattr("incore.experiment.rundir.build_run", _corrupting(60, corrupt))
    out = tmp_path / "r"
    res = vibro_main(*run_args(out, duration=0.05),
                     env={"VIBRO_CACHE": tmp_path / "c", "VIBRO_CHECKPOINT_EVERY": 0})
    assert res.returncode == 1, res
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("vibro: error: ") and msg in lines[0], lines
    assert "stopped at step 60 " in lines[0] and "checkpoint of step 59 kept" in lines[0]
    names = {p.name for p in out.iterdir()}
    assert "DONE" not in names and "timeseries.csv" not in names and "run.json" not in names
    with np.load(out / "checkpoint.npz") as z:               # the last sound state
        assert int(z["steps"]) == 59 and np.isfinite(z["q"]).all() and np.isfinite(z["v"]).all()
    monkeypatch.undo()          # the folder resumes from that checkpoint once the cause is gone
    res = vibro_main(*run_args(out, duration=0.05), env={"VIBRO_CACHE": tmp_path / "c"})
    assert res.returncode == 0 and (out / "DONE").exists()
    assert json.loads((out / "run.json").read_text())["resumed"]


def test_checkpoint_interval_comes_from_the_environment(monkeypatch):
    from incore.experiment.rundir import RunDirError, checkpoint_interval
    monkeypatch.delenv("VIBRO_CHECKPOINT_EVERY", raising=False)
    assert checkpoint_interval() == 30.0 and checkpoint_interval(0) == 0.0
    monkeypatch.setenv("VIBRO_CHECKPOINT_EVERY", "0.5")
    assert checkpoint_interval() == 0.5 and checkpoint_interval(7.0) == 7.0
    for bad in ("soon", "-1", "nan"):
        monkeypatch.setenv("VIBRO_CHECKPOINT_EVERY", bad)
        with pytest.raises(RunDirError, match="VIBRO_CHECKPOINT_EVERY"):
            checkpoint_interval()


# --------------------------------------------------------------------------- a real kill
@pytest.mark.slow
def test_a_run_killed_after_its_checkpoint_resumes_to_the_same_bytes(tmp_path):
    """`vibro run` in a real process with a checkpoint every 0.2 s of wall time, SIGKILLed once
    a checkpoint is on disk and before DONE; run again, it continues from that checkpoint and
    its files are byte for byte those of an uninterrupted run."""
    import signal
    import time
    run = RunParams(duration=0.5)                       # 2000 steps: seconds of work
    ref = tmp_path / "ref"
    execute(load_sample(SAMPLE), run, ref, sample_path=SAMPLE)
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "studies.cli", *map(str, run_args(out, duration=0.5))]
    env = dict(os.environ, VIBRO_CACHE=str(tmp_path / "c"), VIBRO_CHECKPOINT_EVERY="0.2")
    proc = subprocess.Popen(args, cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 300
        while not (out / "checkpoint.npz").exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.returncode      # killed, not finished
    assert not (out / "DONE").exists()
    with np.load(out / "checkpoint.npz") as z:
        at = int(z["steps"])
    assert 0 < at < run.n_steps
    res = vibro_process(*run_args(out, duration=0.5), env={"VIBRO_CACHE": tmp_path / "c"})
    assert res.returncode == 0, res.stderr
    info = json.loads((out / "run.json").read_text())
    assert info["resumed"] and info["steps"] == run.n_steps
    for name in ("timeseries.csv", "snapshots.npz", "params.json", "sample.json"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    assert not (out / "checkpoint.npz").exists()


def test_a_run_of_a_packing_to_prepare_resumes_and_finishes_in_its_folder(tmp_path, cache,
                                                                          monkeypatch):
    """`vibro run --out D` without --sample, twice: the second finds its own run done. The
    folder is checked before the packing is prepared, against params.json's run as applied
    (the NLGS order resolved for the box); checked against the run as given ("auto"), the
    folder was refused as another run's. The preparation is the packaged packing here."""
    import studies.cli as cli
    monkeypatch.setattr(cli, "prepared_sample", lambda seed, quiet=False: load_sample(SAMPLE))
    monkeypatch.setenv("VIBRO_CACHE", str(cache))
    out = tmp_path / "D"
    for _ in range(2):
        res = vibro_main(*run_args(out, sample=None))
        assert res.returncode == 0, res.stderr
    assert json.loads((out / "params.json").read_text())["params"]["nlgs_order"] == "sequential"
