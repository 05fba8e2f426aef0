"""The convergence study (issue #11): incore variants carrying RunParams overrides, the pure
comparison functions on synthetic tables with known answers, and the quick study end to end."""
import json
import subprocess
import sys
import time
from incore.experiment.params import RunParams
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from studies.outputs import convergence as conv
from studies.running import study as study_mod

ROOT = Path(__file__).resolve().parents[1]

SMALL = """
name = "v"
engines = ["incore", "dt_half"]
seeds = [0, 1]
[variants.dt_half]
engine = "incore"
params = {dt = 1.25e-4, min_iter = 50}
[base]
fmax = 2.0e4
[[sweep]]
name = "nu"
parameter = "nu"
values = [5.0, 10.0]
"""


# ----------------------------------------------------------------------------- study files
def test_incore_variants_carry_run_parameters_into_the_runs_and_keys():
    st = study_mod.parse(study_mod.tomllib.loads(SMALL))
    runs = st.runs()
    assert len(runs) == 8
    half = [r for r in runs if r.label == "dt_half"]
    plain = [r for r in runs if r.label == "incore"]
    assert all(r.engine == "incore" and r.options == {} for r in half)
    assert all(r.params["dt"] == 1.25e-4 and r.params["min_iter"] == 50 for r in half)
    assert all(r.params["dt"] == 2.5e-4 and r.params["min_iter"] == RunParams().min_iter
               for r in plain)
    assert all(r.key.startswith("dt_half-nu") for r in half)
    # the same variant with other overrides gets other keys; the plain runs keep theirs
    other = study_mod.parse(study_mod.tomllib.loads(SMALL.replace("min_iter = 50", "min_iter = 100"))).runs()
    assert {r.key for r in other if r.label == "incore"} == {r.key for r in plain}
    assert not {r.key for r in other if r.label == "dt_half"} & {r.key for r in half}
    assert st.record()["variants"]["dt_half"]["params"] == {"dt": 1.25e-4, "min_iter": 50}


@pytest.mark.parametrize("change, msg", [
    ("params = {dt = 1.25e-4, min_iter = 50}", None),
    ("params = {dtt = 1.0}", "unknown parameter 'dtt'"),
    ("params = {seed = 3}", "unknown parameter 'seed'"),
    ("params = {nu = 3.0}", "params sets the swept nu"),
    ("params = {dt = -1.0}", "dt must be"),
    ("params = {dt = 'x'}", "must be a number"),
    ("params = {min_iter = 1.5}", "min_iter must be an integer"),
])
def test_variant_params_are_checked(change, msg):
    text = SMALL.replace("params = {dt = 1.25e-4, min_iter = 50}", change)
    if msg is None:
        study_mod.parse(study_mod.tomllib.loads(text))
        return
    with pytest.raises(study_mod.StudyError, match=msg):
        study_mod.parse(study_mod.tomllib.loads(text))


def test_yade_variants_take_no_run_parameters():
    text = SMALL.replace('engine = "incore"\nparams', 'engine = "yade"\nparams')
    with pytest.raises(study_mod.StudyError, match="only incore variants take params"):
        study_mod.parse(study_mod.tomllib.loads(text))


def test_convergence_study_has_the_issue_shape():
    st = study_mod.load("convergence")
    assert len(st.seeds) >= 3 and dict((s[0], s[2]) for s in st.sweeps)["nu"] == (5.0, 20.0, 40.0, 60.0)
    by = {}
    for r in st.runs():
        by.setdefault(r.label, []).append(r)
    p = lambda v: by[v][0].params
    assert {p(v)["dt"] for v in ("default", "dt_half", "dt_quarter")} == {2.5e-4, 1.25e-4, 6.25e-5}
    assert {p(v)["error_tol"] for v in by} >= {1e-4, 1e-5, 1e-6}
    assert p("tol_1e6")["tol"] == 1.666e-6
    assert {p(v)["beta"] for v in by} >= {0.05, 0.2, 0.0} and {p(v)["slop"] for v in by} >= {0.0, 5e-7, 5e-6}
    assert p("old_default")["slop"] == 5e-7 and p("old_default")["min_iter"] == 50
    q = study_mod.load("convergence", quick=True)
    assert q.all_engines() == ("default", "dt_half", "etol_1e5", "old_default")
    assert sorted({r.params["nu"] for r in q.runs()}) == [5.0, 60.0] and len(q.seeds) <= 2
    assert conv.reference(pd.DataFrame({"engine": list(q.all_engines())}), q.analysis["convergence"]) == "dt_half"


# ----------------------------------------------------------------------------- pure functions
def synthetic(shuffle=True):
    """Two variants on three packings at 5, 20 and 60 Hz with known per-packing relations:
    the packings' own Δx_max differ by 10× (so a ratio of means would be wrong)."""
    base = {0: 1e-4, 1: 1e-3, 2: 1e-2}
    rows = []
    for nu in (5.0, 20.0, 60.0):
        for s, a in base.items():
            fine = a * (20.0 / nu) ** 2
            d = {5.0: -0.2, 20.0: 0.0, 60.0: (0.1, 0.2, 0.3)[s]}[nu]
            if nu == 20.0:
                d = (-0.1, 0.0, 0.1)[s]
            for v, dx, wall, sw in (("fine", fine, 40.0, 4000), ("default", fine * (1 + d), 10.0, 1000)):
                rows.append({"engine": v, "nu": nu, "fmax": 2e4, "g": 9.81, "seed": s, "dx_max": dx,
                             "v_max": 0.1, "eta": 0.01, "creep": 2e-5 if v == "fine" else 1e-4,
                             "max_overlap": 1e-5, "error_median": 1e-5, "error_max": 1e-4,
                             "nlgs_sweeps": 200.0, "nlgs_sweeps_total": sw, "wall_time_s": wall, "duration": 1.0})
    df = pd.DataFrame(rows)
    return df.sample(frac=1.0, random_state=1).reset_index(drop=True) if shuffle else df


def test_numerical_part_pairs_packings_and_has_the_known_answer():
    q = conv.numerical_part(synthetic(), "default", "fine").set_index("nu")
    assert q.loc[5.0, "signed"] == pytest.approx(-0.2) and q.loc[5.0, "value"] == pytest.approx(0.2)
    assert q.loc[5.0, "lo"] == pytest.approx(-0.2) and q.loc[5.0, "hi"] == pytest.approx(-0.2)
    h = 4.302652729911275 * 0.1 / np.sqrt(3)        # Student t(0.975, 2) · sd / √n
    assert q.loc[60.0, "value"] == pytest.approx(0.2)
    assert (q.loc[60.0, "lo"], q.loc[60.0, "hi"]) == pytest.approx((0.2 - h, 0.2 + h))
    assert q.loc[20.0, "value"] == pytest.approx(0.0, abs=1e-12) and q.loc[20.0, "n"] == 3
    # the ratio of the ensemble means would say 1.29, not 1.2
    r = synthetic()
    m = r[r["nu"] == 60.0].groupby("engine")["dx_max"].mean()
    assert m["default"] / m["fine"] == pytest.approx(1.2898, rel=1e-3)


def test_nu_ratio_and_summary_structure():
    r = synthetic()
    nr = conv.nu_ratio(r, "fine", 60.0, 20.0)
    assert nr["value"] == pytest.approx((20 / 60) ** 2) and nr["n"] == 3
    s = conv.summarize(r, {"default": "default", "finest": ["none", "fine"],
                           "targets": {"ratio_nu": [60.0, 20.0], "ratio_max": 0.15,
                                       "creep_nu": 5.0, "creep_max": 5e-5}})
    assert s["finest"] == "fine" and s["nus"] == [5.0, 20.0, 60.0]
    e5 = s["per_nu"][0]
    assert e5["nu"] == 5.0 and e5["numerical_part"]["value"] == pytest.approx(0.2)
    assert e5["numerical_part"]["reference"] == "fine"
    assert e5["cost"]["fine"] == {"wall": pytest.approx(4.0), "sweeps": pytest.approx(4.0)}
    assert e5["cost"]["default"]["wall"] == pytest.approx(1.0)
    assert e5["creep"]["value"] == pytest.approx(1e-4)
    assert set(e5) >= {"dx_max", "creep", "max_overlap", "error_median", "error_max", "cost"}
    assert s["targets"]["ratio"]["fine"]["value"] == pytest.approx(1 / 9)
    assert s["targets"]["creep"]["fine"]["value"] == pytest.approx(2e-5)
    v60 = next(x for x in s["variants"]["default"] if x["nu"] == 60.0)
    assert v60["dx_max_over_finest"]["value"] == pytest.approx(1.2)
    text = "\n".join(conv.report_lines(s))
    assert "5 Hz: the default's Δx_max" in text and "20 % of it is numerical" in text
    assert "20 Hz: the default's Δx_max" in text and "no numerical part is resolved" in text
    assert "met by `fine`; the largest: `default` 0.1, " in text     # the creep target
    assert "  The default misses it." in text and "  The default meets it." in text   # creep, ratio


# ----------------------------------------------------------------------------- the quick study
@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("conv") / "convergence"
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "studies.cli", "study", "convergence", "--quick",
                          "--jobs", "2", "--out", str(out), "--quiet"], capture_output=True,
                         text=True, cwd=ROOT, timeout=2400)
    assert res.returncode == 0, res.stderr[-3000:]
    return out, json.loads((out / "summary.json").read_text()), time.perf_counter() - t0


@pytest.mark.slow
def test_quick_convergence_study_writes_its_outputs(quick):
    out, s, wall = quick
    st = study_mod.load("convergence", quick=True)
    runs = pd.read_csv(out / "tables" / "runs.csv")
    assert len(runs) == len(st.runs()) == 8
    assert set(runs["engine"]) == set(st.all_engines())
    assert runs[["creep", "max_overlap", "error_median", "error_max", "nlgs_sweeps"]].notna().all().all()
    ens = pd.read_csv(out / "tables" / "convergence.csv")
    assert len(ens) == 8 and {"dx_max_lo", "creep_hi", "wall_s_per_sim_s"} <= set(ens.columns)
    assert (out / "tables" / "convergence_ratios.csv").exists()
    c = s["convergence"]
    assert c["default"] == "default" and c["finest"] == "dt_half" and c["nus"] == [5.0, 60.0]
    # the numbers of the summary, recomputed from runs.csv: per packing (one seed in --quick)
    # a variant's Δx_max over dt_half's at the same ν
    dx = runs.set_index(["engine", "nu", "seed"])["dx_max"]
    over = lambda v, nu: np.mean([dx[v, nu, sd] / dx["dt_half", nu, sd] for sd in st.seeds])
    for e in c["per_nu"]:
        n = e["numerical_part"]
        assert n["reference"] == "dt_half" and n["n"] == len(st.seeds) == 1
        signed = over("default", e["nu"]) - 1.0          # (default − dt_half) / dt_half
        assert signed != 0.0 and n["signed"] == pytest.approx(signed, rel=1e-12)
        assert n["value"] == pytest.approx(abs(signed), rel=1e-12)
        assert e["dx_max"]["value"] > 0 and e["error_median"]["value"] > 0
        assert e["error_max"]["value"] >= e["error_median"]["value"]
        assert set(e["cost"]) == set(st.all_engines())
        assert e["cost"]["default"]["sweeps"] == pytest.approx(1.0)
        assert e["cost"]["dt_half"]["sweeps"] > 1.5        # twice the steps
    for v in ("default", "etol_1e5", "old_default"):      # not dt_half: itself over itself is 1
        for x in c["variants"][v]:
            assert x["dx_max_over_finest"]["value"] == pytest.approx(over(v, x["nu"]), rel=1e-12), (v, x["nu"])
    d60 = next(x for x in c["variants"]["default"] if x["nu"] == 60.0)
    assert d60["dx_max_over_finest"]["value"] == pytest.approx(1.0 + c["per_nu"][1]["numerical_part"]["signed"])
    assert set(c["targets"]["creep"]) == set(st.all_engines())
    for name in ("conv_dx_nu", "conv_ratio_nu", "conv_creep", "conv_error_cost"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 5000, s["figures"].get(name)
    text = (out / "report.md").read_text()
    assert "## Numerical convergence" in text and "What limits the targets" in text
    assert "60 Hz: the default's Δx_max" in text
    print(f"quick convergence study: {wall:.0f} s")


def test_quick_engines_must_be_the_studys():
    text = SMALL + '\n[quick]\nengines = ["incore", "dt_third"]\n'
    with pytest.raises(study_mod.StudyError, match="quick\\] engines must be"):
        study_mod.parse(study_mod.tomllib.loads(text), quick=True)
    q = study_mod.parse(study_mod.tomllib.loads(SMALL + '\n[quick]\nengines = ["dt_half"]\nmin_duration = 0.3\n'),
                        quick=True)
    assert {r.label for r in q.runs()} == {"dt_half"}
    assert all(r.params["duration"] == pytest.approx(max(0.3, 4.0 / r.params["nu"])) for r in q.runs())
