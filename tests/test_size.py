"""The size study (issue #13): packings of several sizes in one study without changing any
earlier run's key or packing, the per-size reductions on synthetic tables with known answers,
and the quick study end to end (its schema, and physics: Δx_max falls with ν at both sizes, the
stress variant's drive is the paper's scaled by the wall height)."""
import hashlib
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from incore.experiment.params import PAPER_WALL_HEIGHT
from incore.experiment.prepare import PrepConfig, paper_aspect_width
from studies.outputs import size as size_mod
from studies.running import runner, samples, study as study_mod

ROOT = Path(__file__).resolve().parents[1]

# sha256[:16] of the sorted run keys, and of the sorted "sample file:cache key" of the packings,
# of every built-in study as they were before studies had sizes (main at c4839f3)
PINNED = {("paper", False): (147, "96244f2f1c9d7a97", 28, "51f9138dbc3fcae6"),
          ("paper", True): (21, "c3018ac7eb917d86", 6, "208785fa2d9f77f7"),
          ("crosscheck", False): (36, "3de0b1f4c36554a1", 3, "ccfa24460c54a08f"),
          ("crosscheck", True): (6, "a32065f11192c8c7", 1, "157cf92c67a19133"),
          ("convergence", False): (132, "fa60a8658a347f42", 3, "ccfa24460c54a08f"),
          ("convergence", True): (8, "52df05e34e1f4787", 1, "157cf92c67a19133")}


def _h(items):
    return hashlib.sha256(json.dumps(sorted(items)).encode()).hexdigest()[:16]


@pytest.mark.parametrize("name, quick", sorted(PINNED))
def test_earlier_studies_keep_their_run_keys_and_packings(name, quick):
    st = study_mod.load(name, quick=quick)
    runs = st.runs()
    preps = {f"{runner.spec_sample(s)}:"
             f"{samples.sample_key(s.seed, samples.study_config(s.params['g'], s.n_grains))}"
             for s in runs}
    assert (len(runs), _h(s.key for s in runs), len(preps), _h(preps)) == PINNED[(name, quick)]
    assert all(s.n_grains == 95 and "-n95" not in s.key for s in runs)


def test_the_papers_box_is_prepared_as_before():
    assert samples.study_config(4.905, 95) == PrepConfig(g=4.905)
    assert samples.sample_key(3, samples.study_config(9.81)) == samples.sample_key(3, PrepConfig())
    c = samples.study_config(9.81, 380)
    assert c.n_grains == 380 and c.width == paper_aspect_width(380) == pytest.approx(0.80)
    assert runner.sample_name(2, 9.81) == "seed2-g9.81.json"
    assert runner.sample_name(2, 9.81, 380) == "seed2-g9.81-n380.json"


SMALL = """
name = "s"
engines = ["force", "stress"]
n_grains = [95, 380]
seeds = [0, 1]
[variants.force]
engine = "incore"
[variants.stress]
engine = "incore"
params = {drive_scaling = "stress"}
[base]
fmax = 2.0e4
[[sweep]]
name = "nu"
parameter = "nu"
values = [5.0, 20.0]
[quick]
n_grains = [380]
"""


def test_sizes_cross_every_point_seed_and_variant():
    st = study_mod.parse(study_mod.tomllib.loads(SMALL))
    runs = st.runs()
    assert len(runs) == 2 * 2 * 2 * 2 and len({r.key for r in runs}) == 16
    big = [r for r in runs if r.n_grains == 380]
    assert len(big) == 8 and all("-n380-s" in r.key for r in big)
    assert all("-n" not in r.key.split("g9.81")[1][:3] for r in runs if r.n_grains == 95)
    assert {r.params["drive_scaling"] for r in runs if r.label == "stress"} == {"stress"}
    # a key differs with the size only: same parameters, seed and variant at 95 and 380 grains
    a = next(r for r in runs if r.n_grains == 95 and r.seed == 0 and r.label == "force")
    b = next(r for r in runs if r.n_grains == 380 and r.seed == 0 and r.label == "force"
             and r.params == a.params)
    assert a.key.split("-")[-1] != b.key.split("-")[-1]
    assert st.record()["n_grains"] == [95, 380]
    q = study_mod.parse(study_mod.tomllib.loads(SMALL), quick=True)
    assert {r.n_grains for r in q.runs()} == {380}
    # the ETA's weights and the longest-first order see the size
    assert runner.estimated_cost(b) / runner.estimated_cost(a) == pytest.approx(4 ** 1.06)
    assert samples.estimated_prep_cost(950) > 10 * samples.estimated_prep_cost(95)
    rec = runner.spec_record(b)
    assert study_mod.RunSpec(**rec) == b


@pytest.mark.parametrize("change, msg", [
    ("n_grains = [95, 380]", "n_grains = [95, 95]"),
    ("n_grains = [95, 380]", "n_grains = []"),
    ("n_grains = [95, 380]", "n_grains = [0]"),
    ("n_grains = [95, 380]", "n_grains = [95.5]"),
    ('params = {drive_scaling = "stress"}', 'params = {drive_scaling = "pressure"}'),
    ('params = {drive_scaling = "stress"}', "params = {drive_scaling = 2}"),
])
def test_bad_sizes_and_drive_scalings_are_refused(change, msg):
    text = SMALL.replace(change, msg)
    with pytest.raises(study_mod.StudyError, match="n_grains must be|drive_scaling"):
        study_mod.parse(study_mod.tomllib.loads(text))


def test_size_study_has_the_issue_shape():
    st = study_mod.load("size")
    assert st.n_grains == (95, 380, 950) and len(st.seeds) >= 3
    assert dict((s[0], s[2]) for s in st.sweeps)["nu"] == (2.0, 5.0, 10.0, 20.0)
    assert st.all_engines() == ("force", "stress")
    runs = st.runs()
    assert len(runs) == 3 * 4 * 2 * len(st.seeds)
    assert {r.params["drive_scaling"] for r in runs} == {"force", "stress"}
    q = study_mod.load("size", quick=True)
    assert set(q.n_grains) == {95, 380} and len(q.runs()) <= 16


# ----------------------------------------------------------------------------- pure functions
def synthetic():
    """Two sizes × three packings × ν = 2, 5, 10, 20: Δx_max = C X exactly with C 0.04 (95
    grains) and 0.08 (950 grains) up to a packing factor (1 ± 0.1), X ∝ ν⁻²; η, δt_r ... known."""
    rows = []
    for n, c in ((95, 0.04), (950, 0.08)):
        for s, f in enumerate((0.9, 1.0, 1.1)):
            for nu in (2.0, 5.0, 10.0, 20.0):
                X = 1e-3 * (5.0 / nu) ** 2
                rows.append({"key": f"k{n}-{s}-{nu}", "engine": "force", "n_grains": n, "seed": s,
                             "nu": nu, "X": X, "dx_max": c * f * X, "v_max": 0.01 * f / nu,
                             "dt_r": 0.05, "eta": 0.01 * f * (1 if n == 95 else 1.5),
                             "rho0": 0.8, "fmax_applied": 2e4, "wall_mass": 15.0,
                             "drive_factor": 1.0, "total_mass": 1.0 * n, "box_width": 0.4})
    return pd.DataFrame(rows).sample(frac=1.0, random_state=2).reset_index(drop=True)


def test_per_packing_and_by_n_have_the_known_answers():
    pp = size_mod.per_packing(synthetic(), (2.0, 20.0), 5.0)
    assert len(pp) == 6
    assert pp["dx_exponent_nu"].to_numpy() == pytest.approx(-2.0)
    assert pp["v_exponent_nu"].to_numpy() == pytest.approx(-1.0)
    small = pp[pp["n_grains"] == 95].sort_values("seed")
    assert small["C"].to_numpy() == pytest.approx([0.036, 0.04, 0.044])
    e = {(x["n_grains"], x["variant"]): x for x in size_mod.by_n(pp)}
    c = e[(95, "force")]["C"]
    gm = math.exp(np.mean(np.log([0.036, 0.04, 0.044])))
    assert c["value"] == pytest.approx(gm) and c["lo"] < gm < c["hi"] and c["n"] == 3
    assert e[(95, "force")]["eta_5hz"]["value"] == pytest.approx(0.01)
    assert e[(950, "force")]["dt_r"] == {"value": pytest.approx(0.05), "lo": pytest.approx(0.05),
                                         "hi": pytest.approx(0.05), "n": 3}


def test_the_largest_box_against_the_smallest():
    s = size_mod.summarize(synthetic(), {"reference": "force"}, (2.0, 20.0))
    a = s["answers"]["force"]
    assert a["C"]["value"] == pytest.approx(2.0) and a["C"]["excludes"] is True
    assert a["C"]["lo"] < 2.0 < a["C"]["hi"]
    assert a["dx_exponent_nu"]["value"] == pytest.approx(0.0, abs=1e-9)
    assert a["eta"]["value"] == pytest.approx(1.5) and a["eta"]["excludes"] is True
    assert a["rho0"]["value"] == pytest.approx(1.0) and a["rho0"]["excludes"] is False
    assert a["C_exponent_n"]["value"] == pytest.approx(math.log10(2.0))
    text = "\n".join(size_mod.report_lines(s))
    assert "C: N = 950 / N = 95 = 2" in text and "depends on the box size" in text
    assert "ρ0 at 5 Hz: N = 950 / N = 95 = 1" in text and "no size effect resolved" in text


# ----------------------------------------------------------------------------- the quick study
@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("size") / "size"
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "studies.cli", "study", "size", "--quick",
                          "--jobs", "2", "--out", str(out), "--quiet"], capture_output=True,
                         text=True, cwd=ROOT, timeout=2400)
    assert res.returncode == 0, res.stderr[-3000:]
    return out, json.loads((out / "summary.json").read_text()), time.perf_counter() - t0, res.stdout


@pytest.mark.slow
def test_quick_size_study_schema_and_physics(quick):
    out, s, wall, stdout = quick
    st = study_mod.load("size", quick=True)
    runs = pd.read_csv(out / "tables" / "runs.csv")
    assert len(runs) == len(st.runs()) and set(runs["n_grains"]) == {95, 380}
    by = {(e["n_grains"], e["variant"]): e for e in s["size"]["by_n"]}
    assert set(by) == {(n, v) for n in (95, 380) for v in ("force", "stress")}
    for e in by.values():
        for q in ("C", "dx_exponent_nu", "eta_5hz"):
            assert set(e[q]) >= {"value", "lo", "hi"}
        assert e["C"]["value"] > 0 and e["n_packings"] == len(st.seeds)
        assert e["dx_exponent_nu"]["value"] < -1.0          # Δx_max falls with ν ...
    r = runs.set_index(["engine", "n_grains", "seed", "nu"])["dx_max"]
    for (v, n, seed), _ in runs.groupby(["engine", "n_grains", "seed"]):
        assert r[(v, n, seed, 20.0)] < r[(v, n, seed, 5.0)]   # ... on every packing of each size
    # the drive: the paper's fmax in the force variant, scaled by the wall's height in the stress one
    for key in runs["key"]:
        rec = json.loads((out / "runs" / key / "params.json").read_text())
        d, h = rec["drive"], rec["lid_y"]
        if key.startswith("stress-"):
            assert d["factor"] == pytest.approx(h / PAPER_WALL_HEIGHT)
            assert rec["params"]["fmax"] == pytest.approx(2e4 * h / PAPER_WALL_HEIGHT)
            assert rec["params"]["wall_mass"] == pytest.approx(15.0 * h / PAPER_WALL_HEIGHT)
        else:
            assert d["factor"] == 1.0 and rec["params"]["fmax"] == 2e4
        assert (rec["n_grains"] == 380) == ("-n380-" in key)
        if rec["n_grains"] == 380:     # twice the paper's box height
            assert 1.6 < h / PAPER_WALL_HEIGHT < 2.4
    assert by[(380, "stress")]["fmax_applied"] > 1.6 * by[(380, "force")]["fmax_applied"]
    assert set(s["size"]["answers"]) == {"force", "stress"}
    tab = pd.read_csv(out / "tables" / "size.csv")
    assert len(tab) == 4 and {"C_lo", "eta_hi", "dx_exponent_nu"} <= set(tab.columns)
    for name in ("size_laws", "size_dx_nu", "size_collapse"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 5000, s["figures"].get(name)
    text = (out / "report.md").read_text()
    assert "## Size effect" in text and "Do the paper's laws depend on the box size?" in text
    assert "C: N = 380 / N = 95 = " in text
    # the generic table is the paper's box and drive alone
    assert s["runs"] == len(runs[(runs["engine"] == "force") & (runs["n_grains"] == 95)])
    print(f"quick size study: {wall:.0f} s")


def test_big_box_cache_key_follows_the_fast_compression(monkeypatch):
    """A bigger box's cached packing is keyed on the fast compression's settings (they live in
    the code, not in PrepConfig), the paper box's key does not depend on them."""
    from incore.experiment import prepare as prep
    small, big = samples.study_config(9.81), samples.study_config(9.81, 950)
    before = samples.sample_key(0, small), samples.sample_key(0, big)
    monkeypatch.setitem(prep.FAST_COMPRESS, "max_iter", 11)
    after = samples.sample_key(0, small), samples.sample_key(0, big)
    assert after[0] == before[0] and after[1] != before[1]
