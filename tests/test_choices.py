"""The free choices study (issue 22): variants prepared with their own PrepConfig values, the
choices' analysis on a synthetic runs table with known answers, the study's shape, and the
quick study end to end."""
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from incore.experiment.prepare import PrepConfig
from studies.analysis import scaling
from studies.outputs import choices as ch
from studies.running import runner, samples, study as study_mod

ROOT = Path(__file__).resolve().parents[1]

SMALL = """
name = "s"
engines = ["default", "wide", "heavy"]
seeds = [0, 1]
[variants.default]
engine = "incore"
[variants.wide]
engine = "incore"
prep = {width = 0.5}
[variants.heavy]
engine = "incore"
params = {wall_mass = 30.0}
[base]
fmax = 2.0e4
[[sweep]]
name = "nu"
parameter = "nu"
values = [5.0, 10.0]
"""


def small():
    import tomllib
    return study_mod.parse(tomllib.loads(SMALL), source="s.toml")


def test_a_prep_variant_runs_on_packings_of_its_own():
    runs = small().runs()
    by = {(r.label, r.params["nu"], r.seed): r for r in runs}
    wide, plain, heavy = by[("wide", 5.0, 0)], by[("default", 5.0, 0)], by[("heavy", 5.0, 0)]
    assert wide.prep == {"width": 0.5} and plain.prep == {} and heavy.prep == {}
    assert runner.spec_sample(wide) == "seed0-g9.81-width0.5.json"
    assert runner.spec_sample(plain) == runner.spec_sample(heavy) == "seed0-g9.81.json"
    cfg = samples.study_config(9.81, 95, wide.prep)
    assert cfg == PrepConfig(width=0.5) and samples.study_config(9.81, 95, {}) == PrepConfig()
    assert samples.sample_key(0, cfg) != samples.sample_key(0, PrepConfig())
    # the prep enters the key's hash: same label and parameters, another width, another key
    assert study_mod.run_key("wide", wide.params, None, 95, {"width": 0.6}) != wide.key
    assert study_mod.run_key("wide", wide.params, None, 95, {}) != wide.key
    assert study_mod.run_key("default", plain.params) == plain.key
    assert runner.spec_record(wide)["prep"] == {"width": 0.5}


@pytest.mark.parametrize("prep, msg", [
    ("{n_grains = 300}", "prep has an unknown or fixed field 'n_grains'"),
    ("{width = -0.3}", "prep width must be a positive number"),
    ("{width = 'wide'}", "prep width must be a positive number"),
    ("3", "prep must be a table"),
])
def test_bad_prep_is_refused_in_one_line(prep, msg):
    import tomllib
    text = SMALL.replace("prep = {width = 0.5}", f"prep = {prep}")
    with pytest.raises(study_mod.StudyError, match=msg.replace("(", r"\(")) as e:
        study_mod.parse(tomllib.loads(text), source="s.toml")
    assert "\n" not in str(e.value)


def test_choices_study_has_the_issue_shape():
    st = study_mod.load("choices")
    runs = st.runs()
    assert len(st.seeds) >= 3 and len(runs) == len(st.all_engines()) * len(st.seeds) * 3
    params = {ch.variant_choice(st.variants[v])[0] for v in st.all_engines() if v != "default"}
    assert params == {"width", "density", "wall_mass", "lid_gap", "mu_vwall"}
    widths = sorted(v["prep"]["width"] for v in st.variants.values() if "width" in v.get("prep", {}))
    masses = sorted(v["params"]["wall_mass"] for v in st.variants.values()
                    if "wall_mass" in v.get("params", {}))
    assert widths[0] <= 0.3 and widths[-1] >= 0.6 and masses[0] <= 5 and masses[-1] >= 50
    # prep variants prepare their own packings; params variants use the default's
    names = {r.label: {runner.spec_sample(x) for x in runs if x.label == r.label} for r in runs}
    assert names["wall_50"] == names["mu_vwall_04"] == names["default"]
    assert not names["width_030"] & names["default"] and not names["density_1000"] & names["gap_20mm"]
    q = study_mod.load("choices", quick=True)
    assert {ch.variant_choice(q.variants[v])[0] for v in q.all_engines() if v != "default"} == params


# ----------------------------------------------------------------------------- the analysis
C_TRUE = {"default": 0.02, "dense": 0.01, "light": 0.04, "heavy": 0.015, "rough": 0.03}
VARIANTS = {"default": {}, "dense": {"prep": {"density": 5400.0}},
            "light": {"prep": {"density": 1350.0}}, "heavy": {"params": {"wall_mass": 30.0}},
            "rough": {"params": {"mu_vwall": 0.4}}}


def synthetic_runs():
    """Δx_max = C X per variant with X ∝ ν⁻², a ±10 % scatter between three packings (exact
    geometric mean C); f2/fmax = 0.4, f3/(m g) = 0.6 · (packing factor)."""
    rows = []
    for v, C in C_TRUE.items():
        for seed, fac in zip((0, 1, 2), (0.9, 1.0, 1 / 0.9)):
            for nu in (5.0, 10.0, 20.0):
                X = 176.5 * 9.81 / 2e4 * 9.81 / nu ** 2
                rows.append({"key": f"{v}-{nu}-{seed}", "engine": v, "seed": seed, "nu": nu,
                             "X": X, "dx_max": C * fac * X, "v_max": 0.3 / nu,
                             "f2_over_fmax": 0.4, "f3_over_mg": 0.6 * fac, "total_mass": 176.5,
                             "box_width": 0.4, "wall_mass": 15.0})
    return pd.DataFrame(rows)


def test_choices_summary_has_the_known_answers():
    s = ch.summarize(synthetic_runs(), VARIANTS, {"default": "default", "target_C": 0.04},
                     (5.0, 20.0))
    by = {e["parameter"]: e for e in s["choices"]}
    assert set(by) == {"density", "wall_mass", "mu_vwall"}
    d = by["density"]
    assert d["values"] == [1350.0, 2700.0, 5400.0] and d["variants"] == ["light", "default", "dense"]
    assert d["C"] == pytest.approx([0.04, 0.02, 0.01]) and d["packings"] == [3, 3, 3]
    assert all(lo < c < hi for c, (lo, hi) in zip(d["C"], d["C_interval"]))
    assert d["C_ratio"] == pytest.approx([2.0, 1.0, 0.5])
    assert d["dx_exponent_nu"] == pytest.approx([-2.0] * 3)
    assert d["f2_over_fmax"] == pytest.approx([0.4] * 3)
    assert d["f3_over_mg"][1] == pytest.approx(0.6 * (0.9 + 1 + 1 / 0.9) / 3)
    assert d["reaches_target"] == [True, False, False]
    assert d["law"]["form"] == "power" and d["law"]["a"] == pytest.approx(-1.0, abs=1e-9)
    assert d["value_for_target"] == pytest.approx(1350.0, rel=1e-6)
    assert by["mu_vwall"]["values"] == [0.0, 0.4] and by["mu_vwall"]["law"]["form"] == "exponential"
    assert by["mu_vwall"]["value_for_target"] == pytest.approx(
        0.4 * math.log(0.04 / 0.02) / math.log(0.03 / 0.02), rel=1e-6)
    assert s["target"]["reached_by"] == ["grain density = 1.35e+03 kg/m³"]
    assert s["target"]["default_C"]["value"] == pytest.approx(0.02)
    text = "\n".join(ch.report_lines(s))
    assert "C reaches the paper's 0.04" in text and "grain density = 1.35e+03 kg/m³" in text
    assert "| grain density | 2.7e+03 kg/m³ (default) | 3 | 0.02 [" in text
    # an interval that includes the target is not enough when the change is not resolved
    assert not ch.reaches(0.03, [0.015, 0.06], [0.6, 2.5], 0.04)
    assert ch.reaches(0.03, [0.025, 0.045], [1.1, 2.0], 0.04) and ch.reaches(0.041, [0.01, 0.2], [0.2, 5], 0.04)
    none = ch.summarize(synthetic_runs()[lambda r: r["engine"] != "light"], VARIANTS,
                        {"default": "default"}, (5.0, 20.0))
    assert "None of the choices tried reaches" in ch.target_sentence(none["choices"], none["target"])


def test_per_packing_laws_are_those_of_each_packing():
    pp = scaling.per_packing(synthetic_runs(), ("engine", "seed"), (5.0, 20.0), 5.0,
                             ("f3_over_mg",))
    r = pp[(pp["engine"] == "dense") & (pp["seed"] == 2)].iloc[0]
    assert r["C"] == pytest.approx(0.01 / 0.9) and r["dx_exponent_nu"] == pytest.approx(-2.0)
    assert r["n_nu"] == 3 and r["f3_over_mg"] == pytest.approx(0.6 / 0.9)


# ----------------------------------------------------------------------------- the quick study
@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("choices") / "choices"
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "studies.cli", "study", "choices", "--quick",
                          "--jobs", "2", "--out", str(out), "--quiet"], capture_output=True,
                         text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-3000:]
    return out, json.loads((out / "summary.json").read_text()), time.perf_counter() - t0, res.stdout


@pytest.mark.slow
def test_quick_choices_study_writes_its_outputs(quick):
    out, s, wall, stdout = quick
    st = study_mod.load("choices", quick=True)
    runs = pd.read_csv(out / "tables" / "runs.csv")
    assert len(runs) == len(st.runs())
    entries = {e["parameter"]: e for e in s["choices"]}
    assert set(entries) == {"width", "density", "wall_mass", "lid_gap", "mu_vwall"}
    for e in entries.values():
        for k in ("values", "C", "C_interval", "dx_exponent_nu"):
            assert len(e[k]) == len(e["values"]) == 2, (e["parameter"], k)
        assert all(c is not None and c > 0 for c in e["C"])
        assert all(x < -0.5 for x in e["dx_exponent_nu"])      # Δx_max falls with ν
        assert e["default_value"] in e["values"]
    # each packing's box is the one its variant asked for
    for key in runs[runs["engine"] == "width_060"]["key"]:
        rec = json.loads((out / "runs" / key / "params.json").read_text())
        assert rec["box_width"] == pytest.approx(0.60)
    dens = runs[runs["engine"] == "density_1000"]["total_mass"]
    assert (dens / runs[runs["engine"] == "default"]["total_mass"].mean()).between(0.36, 0.38).all()
    assert (runs[runs["engine"] == "wall_50"]["wall_mass"] == 50).all()
    assert s["runs"] == len(runs[runs["engine"] == "default"])   # the paper's table: the default
    text = (out / "report.md").read_text()
    assert "## The free choices behind C" in text and "| box width | 0.6 m |" in text
    assert "reaches the paper's" in text
    assert "## The model of the wall (figs 9–12)" in text
    assert (out / "figures" / "choices_grid.png").stat().st_size > 5000
    assert (out / "tables" / "choices.csv").exists()
    assert "width: C = " in stdout
    print(f"quick choices study: {wall:.0f} s")
