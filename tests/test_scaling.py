"""Bigger boxes (issue 12): the preparation protocol scaled with the box, the drive's scaling
("force" or "stress"), `vibro bench --sample`, and the packaged 950-grain packing driven at 5 Hz."""
import hashlib
import json
from importlib import resources

import numpy as np
import pandas as pd
import pytest

from incore.experiment.params import PAPER_WALL_HEIGHT, RunParams
import incore.experiment.prepare as prep_module
from incore.experiment.prepare import (PREP_SOLVER, PrepConfig, PrepError, paper_aspect_width,
                                       prepare, resolve_protocol, square_network)
from incore.experiment.rundir import execute
from incore.experiment.sample import validate_sample
from studies.analysis import cycle
from studies.cli import main

BOX950 = resources.files("incore").joinpath("data/box950_seed0.json")


def test_paper_aspect_width_is_whole_network_columns():
    assert paper_aspect_width(95) == 0.4            # the paper's 8 columns, exactly
    assert [round(paper_aspect_width(n) / 0.05) for n in (300, 950, 9500)] == [14, 25, 80]


def test_paper_box_resolves_to_the_fixed_protocol():
    """95 grains in 0.4 m: the scaled protocol is today's numbers, bit for bit, and the whole
    compression runs with the preparation's solver (no fast compression): the 95-grain packings
    do not change."""
    cfg = PrepConfig()
    _, _, height = square_network(cfg, 0)
    assert resolve_protocol(cfg, height) == {"height_scale": 1.0, "lid_speed": 0.05,
                                             "stop_force": 5.0e4, "stop_steps": 40,
                                             "max_compress_time": 20.0}


def test_small_box_preparation_is_unchanged():
    """A box no bigger than the paper's is prepared exactly as before the fast compression of
    bigger boxes: the whole sample (but the package version) of 12 grains in 0.2 m, seed 1,
    hashes to the value the code of main at c4839f3 gave (and seeds 0 and 1 of the paper's box
    gave the same bytes as there, checked once: README, "Bigger boxes"). Re-pinned once since,
    for a change of the narrow phase that moves every trajectory's bits (the corner contacts
    and the edge-vertex feature ids, docs/performance/constant-factors.md), and again when the
    local solve took W's inverses per step instead of dividing at every update."""
    s = prepare(1, PrepConfig(n_grains=12, width=0.2))
    s.pop("version")
    digest = hashlib.sha256(json.dumps(s, sort_keys=True).encode()).hexdigest()
    assert digest == "b4bf3bcf83cabe632809cd9e9de9c81a826ac3ab235349edc36690b4495540f7"


def test_scaled_criterion_follows_height_and_grain_count():
    cfg = PrepConfig(n_grains=950, width=1.25)
    _, _, height = square_network(cfg, 0)
    assert height == pytest.approx(38 * 0.05)       # 950 grains on 25 columns: 38 rows
    res = resolve_protocol(cfg, height)
    s = 38 / 12
    assert res["lid_speed"] == pytest.approx(0.05 * s)
    assert res["stop_force"] == pytest.approx(5.0e4 * 10 * s)
    assert res["max_compress_time"] == 20.0
    # bigger than the paper's box: the loose packing is compressed at twice the step and at
    # most 10 sweeps, until the lid force passes 5 % of the stop force or a step leaves an
    # overlap of 4 times the lid's travel in a step
    assert (res["compress_solver"], res["compress_dt"], res["compress_min_iter"],
            res["compress_max_iter"]) == ("fast", 2 * PREP_SOLVER.dt, 1, 10)
    assert res["stop_steps"] == 40                      # counted in steps of PREP_SOLVER.dt
    assert res["switch_force"] == pytest.approx(0.05 * res["stop_force"])
    assert res["switch_overlap"] == pytest.approx(4 * res["lid_speed"] * 5e-4)
    # the settle sweeps at least once per network row, with the Chebyshev semi-iteration: 119
    # for the 119 rows of 9,500 grains; no fewer than PREP_SOLVER's (38 and 22 rows keep its 50)
    assert (res["settle_min_iter"], res["settle_max_iter"]) == (50, PREP_SOLVER.max_iter)
    assert res["settle_chebyshev"] == 0.95 and PREP_SOLVER.chebyshev == 0.0
    big = PrepConfig(n_grains=9500, width=4.0)
    assert resolve_protocol(big, square_network(big, 0)[2])["settle_min_iter"] == 119
    mid = PrepConfig(n_grains=300, width=0.7)
    assert resolve_protocol(mid, square_network(mid, 0)[2])["settle_min_iter"] == 50
    fixed = resolve_protocol(PrepConfig(n_grains=950, width=1.25, scaled=False), height)
    assert (fixed["lid_speed"], fixed["stop_force"]) == (0.05, 5.0e4)
    assert "compress_solver" not in fixed               # the fixed protocol: PREP_SOLVER throughout
    assert "settle_min_iter" not in fixed and "settle_chebyshev" not in fixed


@pytest.fixture(scope="module")
def sample300(tmp_path_factory):
    out = tmp_path_factory.mktemp("prep300")
    assert main(["prepare", "--seed", "0", "--n-grains", "300", "--out", str(out)]) == 0
    return validate_sample(json.loads((out / "sample.json").read_text()))


@pytest.mark.slow     # ~10 s of CPU (the preparation), minutes of wall time on a loaded machine
def test_scaled_preparation_of_300_grains(sample300, rest_speed):
    s = sample300
    assert len(s["grains"]) == 300 and s["box"]["width"] == pytest.approx(0.70)
    res = s["prep"]["resolved"]
    height = 22 * 0.05                                # 300 grains on 14 columns: 22 rows
    assert res["lid_speed"] == pytest.approx(0.05 * height / 0.6)
    assert res["stop_force"] == pytest.approx(5.0e4 * (300 / 95) * height / 0.6)
    # the stop force is ~1.4 times the force of setting the whole packing in motion in one step
    assert 1.3 < res["stop_force_over_Mv_dt"] < 1.55
    # jammed, not stopped by a spike: the lid travelled ~2/3 of the network height in the same
    # ~7.5 s as in the paper's box (lid at 0.358 of the height there), and φ is a jammed one
    assert 5.0 < s["log"]["compress_time"] < 10.0
    assert 0.33 < s["log"]["lid_y_jammed"] / height < 0.38
    assert 0.70 < s["phi_top"] < 0.85 and 0.72 < s["phi_cv"] < 0.85
    # the loose packing was compressed fast (5e-4 s, <= 10 sweeps) for most of the way, and the
    # jamming ran with the full solver: the switch came after 5 s and less than 0.5 s before the
    # jam (seed 0: at 7.58 s, jammed at 7.75 s)
    assert res["compress_solver"] == "fast" and res["compress_dt"] == 5e-4
    log = s["log"]
    assert 5.0 < log["compress_precise_from"] < log["compress_time"] < log["compress_precise_from"] + 0.5
    assert abs(log["compress_fast_steps"] - log["compress_precise_from"] / 5e-4) < 1.5   # all at 5e-4 s
    assert s["box"]["height"] - s["top"] == pytest.approx(0.01, abs=1e-9)
    # at rest: every wall fixed, the packing does not move
    assert rest_speed(s, 200) < 1e-4


@pytest.mark.slow     # ~15 s of CPU: one preparation that settles, one that does not
def test_a_deep_narrow_pile_settles_with_sweeps_that_follow_its_depth(monkeypatch, rest_speed):
    """180 grains on 3 columns × 60 rows (0.15 m): the settle sweeps 60 times a step (1 per row)
    with the Chebyshev semi-iteration and the pile is at rest after well under a second (0.28 s
    measured); with 50 plain sweeps, which suit the paper's 12 rows, it is still sagging after
    the same 1 s (and 120 plain ones, 2 per row, brought it to rest after 0.23 s)."""
    cfg = PrepConfig(n_grains=180, width=0.15, max_settle=1.0)
    s = prepare(0, cfg)
    assert s["prep"]["resolved"]["settle_min_iter"] == 60
    assert cfg.min_settle <= s["log"]["settle_time"] < 0.8
    assert rest_speed(s, 100) < 1e-4
    monkeypatch.setattr(prep_module, "SETTLE_SWEEPS_PER_ROW", 0)    # PREP_SOLVER's 50 sweeps
    monkeypatch.setattr(prep_module, "SETTLE_CHEBYSHEV", 0.0)       # plain
    with pytest.raises(PrepError, match="did not come to rest within 1 s"):
        prepare(0, cfg)


def test_a_compression_past_the_jam_stops_there():
    """A stop force no packing reaches (1e12 N on 12 grains): the lid, whose speed is imposed,
    goes on into the jammed grains, and the overlap guard (a tenth of the pitch) stops the
    preparation within about 0.1 s of the jam, in one line, instead of compressing for the
    20-s time limit. Fails if the guard is gone (the time-limit error instead) or fires on a
    preparation that jams (the other preparation tests)."""
    cfg = PrepConfig(n_grains=12, width=0.2, scaled=False, stop_force=1e12)
    with pytest.raises(PrepError, match="went past the jam") as err:
        prepare(1, cfg)
    msg = str(err.value)
    assert "\n" not in msg
    t = float(msg.split("at t = ")[1].split(" s")[0])
    assert t < 0.5 * cfg.max_compress_time


@pytest.mark.parametrize("flag, message", [("--max-compress-time", "did not jam"),
                                           ("--max-settle", "did not come to rest")])
def test_preparation_failure_is_one_line_exit_2_nothing_written(tmp_path, capsys, flag, message):
    out = tmp_path / "p"
    rc = main(["prepare", "--n-grains", "12", "--width", "0.2", flag, "0.05", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("vibro: error: ") and message in err
    assert not out.exists()


def test_packaged_950_grain_sample():
    s = validate_sample(json.loads(BOX950.read_text()))
    assert len(s["grains"]) == 950 and s["box"]["width"] == pytest.approx(1.25)
    assert s["box"]["height"] - s["top"] == pytest.approx(0.01, abs=1e-9)
    assert s["prep"]["resolved"]["stop_force"] == pytest.approx(5.0e4 * 10 * 38 / 12)
    assert 0.72 < s["phi_cv"] < 0.85
    assert len(BOX950.read_bytes()) < 2_000_000


def _params(out):
    return json.loads((out / "params.json").read_text())


def test_drive_scaling_stress_and_force(tmp_path):
    """'stress' multiplies fmax, fmin and wall D's mass by the wall height over the paper's; the
    drive applied is the scaled one; 'force' (the default) keeps them."""
    sample = str(BOX950)
    h = json.loads(BOX950.read_text())["box"]["height"]
    factor = h / PAPER_WALL_HEIGHT
    assert 2.5 < factor < 3.5                          # the 950-grain box is ~3 times as tall
    base = ["run", "--sample", sample, "--duration", "0.005", "--quiet", "--fmin", "1000"]
    assert main(base + ["--out", str(tmp_path / "force")]) == 0
    cfg = tmp_path / "stress.toml"
    cfg.write_text('[run]\ndrive_scaling = "stress"\nfmax = 1.0e4\n')
    assert main(base + ["--config", str(cfg), "--out", str(tmp_path / "stress")]) == 0
    assert main(base + ["--drive-scaling", "stress", "--out", str(tmp_path / "flag")]) == 0
    pf, ps, pg = (_params(tmp_path / k) for k in ("force", "stress", "flag"))
    assert (pf["params"]["fmax"], pf["params"]["fmin"], pf["params"]["wall_mass"]) == (2e4, 1e3, 15.0)
    assert pf["drive"]["scaling"] == "force" and pf["drive"]["factor"] == 1.0
    assert ps["drive"]["scaling"] == "stress" and ps["drive"]["factor"] == pytest.approx(factor)
    assert ps["params"]["fmax"] == pytest.approx(1e4 * factor)
    assert ps["params"]["fmin"] == pytest.approx(1e3 * factor)
    assert ps["params"]["wall_mass"] == pytest.approx(15.0 * factor)
    assert ps["drive"]["stress_fmax"] == pytest.approx(1e4 / PAPER_WALL_HEIGHT)
    assert pg["params"]["fmax"] == pytest.approx(2e4 * factor)
    # the force recorded is the scaled drive: f(0) = (fmax + fmin) / 2
    f0 = [pd.read_csv(tmp_path / k / "timeseries.csv").f.iloc[0] for k in ("force", "stress")]
    assert f0[0] == pytest.approx(0.5 * (2e4 + 1e3))
    assert f0[1] == pytest.approx(0.5 * (1e4 + 1e3) * factor)
    # the paper's own box: "stress" is "force" (factor exactly 1)
    paper = {"box": {"height": PAPER_WALL_HEIGHT}, "grains": [{}] * 95}
    run, drive = RunParams(drive_scaling="stress").for_sample(paper)
    assert drive["factor"] == 1.0 and run == RunParams(nlgs_order="sequential")


def test_drive_scaling_bad_value_is_refused(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('drive_scaling = "pressure"\n')
    assert main(["run", "--config", str(cfg), "--out", str(tmp_path / "r")]) == 2
    assert "drive_scaling" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_bench_on_a_given_sample(capsys):
    assert main(["bench", "--sample", str(BOX950), "--duration", "0.01", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["n_grains"] == 950 and res["steps"] == 40
    for key in ("ms_per_step", "sweeps_per_step", "contacts", "ns_per_contact_sweep",
                "converged_fraction", "first_step_s"):
        assert key in res
    assert res["contacts"] > 1.5 * 950              # a jammed packing: ~2 contacts per grain
    # about half of them carry force (the rest are the margin's near-contacts): a share that is
    # 0, 1 or above 1 (a count divided by the wrong one) fails
    assert 0.3 < res["closed_fraction"] < 0.85
    assert res["ms_per_step"] > 0


@pytest.mark.slow
def test_950_grain_box_jams_unjams_and_compacts_at_5hz(tmp_path):
    """The packaged 950-grain box under the paper's stress (drive_scaling 'stress'), 5 Hz, 1 s:
    the wall unjams and re-jams every period and the packing compacts."""
    sample = json.loads(BOX950.read_text())
    execute(sample, RunParams(duration=1.0, drive_scaling="stress"), tmp_path / "r")
    ts = pd.read_csv(tmp_path / "r" / "timeseries.csv")
    per = cycle.period_table(ts, 5.0)
    steady = per[~per.transient]
    assert len(steady) >= 3
    assert steady.dx_max.notna().all() and (steady.dx_max > 0).all()
    assert (steady.jammed_time > 0.1 * 0.2).all()        # jammed a good part of each period
    # the wall unjams by mm (Δx_max ≈ 3.5 mm here, ~1 mm in the 95-grain box at the same stress)
    assert (steady.dx_max > 1e-3).all() and (steady.dx_max < 1e-2).all()
    # compaction: each period ends with D further in than it started, φ rises
    comp = steady.compaction.dropna()
    assert len(comp) >= 2 and (comp > 0).all()
    assert (np.diff(steady.x_j.to_numpy()) < 0).all()
    assert ts.x.iloc[-1] < -0.01                          # D moved in: the packing compacted
    assert ts.phi.iloc[-1] > ts.phi.iloc[0] + 0.005
    assert ts.converged.mean() > 0.99


def test_the_settle_order_enters_a_packing_and_its_cache_key_from_5000_grains(monkeypatch):
    """From COLOURED_MIN_GRAINS grains the settle sweeps in the coloured order (and its strips,
    which its bits depend on): prep.resolved says so, and so does the packing's cache key, so a
    packing settled in the sequential order before is not served for it; below, the keys (and
    the packings) are what they were. Anderson keeps the sequential order (its only one)."""
    import dataclasses
    from incore.experiment import prepare as prep_mod
    from incore.mechanics.system import COLOURED_MIN_GRAINS
    from studies.running import samples
    n = COLOURED_MIN_GRAINS
    assert prep_mod.settle_order(n - 1) == {}
    assert prep_mod.settle_order(n) == {"settle_nlgs_order": "coloured", "settle_nlgs_strips": 2}
    assert prep_mod.settle_order(n, dataclasses.replace(prep_mod.PREP_SOLVER, anderson=3)) == {}
    cfg = PrepConfig(n_grains=9500)
    assert prep_mod.resolve_protocol(cfg, 5.95)["settle_nlgs_order"] == "coloured"
    assert "settle_nlgs_order" not in prep_mod.resolve_protocol(PrepConfig(n_grains=950), 1.9)
    keys = {m: samples.sample_key(0, PrepConfig(n_grains=m)) for m in (95, 950, 9500)}
    monkeypatch.setattr(samples, "settle_order", lambda n_grains: {})
    before = {m: samples.sample_key(0, PrepConfig(n_grains=m)) for m in (95, 950, 9500)}
    assert keys[95] == before[95] and keys[950] == before[950]
    assert keys[9500] != before[9500]
