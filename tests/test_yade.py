"""The YADE engine (yade_scripts/, studies/yade_engine.py) and the compare-results suite.

Without YADE only the first group runs (geometry of yade_scripts/polygons.py against incore, the
CLI's one-line refusal); the rest is skipped with the install command as the reason. CI
(.ci/run) installs YADE, so there everything runs. The compare-results tests are marked
`crosscheck` (select them with `-m crosscheck`); they share six 1-s runs (incore and YADE at
5, 10 and 20 Hz, the paper's fmax = 2e4 N, on the packaged seed-0 packing) made once per
session (about 3 minutes, YADE's three runs one after the other).
"""
from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import incore
from incore.experiment.params import RunParams
from incore.experiment.rundir import execute
from studies.running.yade_engine import (INSTALL_HINT, execute_yade, friction_test, yade_available)

REPO = Path(__file__).resolve().parents[1]
SAMPLE = Path(incore.__file__).resolve().parent / "data" / "paper_box_seed0.json"
BOX950 = SAMPLE.with_name("box950_seed0.json")
needs_yade = pytest.mark.needs("yade")     # conftest: skipped without YADE, failed in CI
FREQS = (5.0, 10.0, 20.0)     # the runs; Δx_max of the engines is compared at 5 and 10 Hz
COMPARED = (5.0, 10.0)
DURATION = 1.0
T_CONTRACTION = 0.1           # s: the fast initial contraction (top gap) is left out


def load_polygons():
    """yade_scripts/polygons.py, imported by path (it is not part of the package)."""
    spec = importlib.util.spec_from_file_location("yade_polygons", REPO / "yade_scripts" / "polygons.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# --------------------------------------------------------------------------- Δx_max and friends
def periods(ts: pd.DataFrame, nu: float, t_from: float = T_CONTRACTION):
    """Index ranges [a, b) of each whole drive period [k/ν, (k+1)/ν) after the first one and
    after the initial contraction (k/ν ≥ t_from)."""
    t = ts["t"].to_numpy()
    n = int(np.floor(t[-1] * nu + 1e-9))
    for k in range(max(1, int(np.ceil(t_from * nu - 1e-9))), n):
        a, b = np.searchsorted(t, [k / nu - 1e-9, (k + 1) / nu - 1e-9])
        yield k, a, b


def dx_max(ts: pd.DataFrame, nu: float) -> np.ndarray:
    """Δx_max per period after the first: max of x in the period minus x at its start, where
    f = (fmax+fmin)/2 is falling and D is still jammed from the previous period (x_j)."""
    x = ts["x"].to_numpy()
    return np.array([x[a:b].max() - x[a] for _, a, b in periods(ts, nu)])


def x_j(ts: pd.DataFrame, nu: float) -> np.ndarray:
    x = ts["x"].to_numpy()
    return np.array([x[a] for _, a, b in periods(ts, nu)])


def jammed(ts: pd.DataFrame, nu: float, fmax: float) -> np.ndarray:
    """Per record, D jammed: at rest (|v| below 2 % of the largest |v| after the first period and
    the initial contraction) with the grains carrying the drive (|f_g − f| < 5 % fmax)."""
    v, f, fg = (ts[c].to_numpy() for c in ("v", "f", "f_g"))
    first = next(periods(ts, nu))[1]
    vtol = 0.02 * np.abs(v[first:]).max()
    return (np.abs(v) < vtol) & (np.abs(fg - f) < 0.05 * fmax)


def jammed_fraction(ts: pd.DataFrame, nu: float, fmax: float) -> np.ndarray:
    """Per period, the fraction of the time D is jammed."""
    jam = jammed(ts, nu, fmax)
    return np.array([jam[a:b].mean() for _, a, b in periods(ts, nu)])


def elastic_part(ts: pd.DataFrame, nu: float, fmax: float) -> np.ndarray:
    """Per period, the elastic part of D's motion: fmax·|dx/df| fitted while the jammed packing is
    unloaded (f from fmax at t = (k − 1/4)/ν down to 0.2 fmax at (k + 0.2)/ν; no plastic flow)."""
    t, x, f = (ts[c].to_numpy() for c in ("t", "x", "f"))
    out = []
    for k, a, b in periods(ts, nu, T_CONTRACTION + 0.25 / nu):
        m = (t >= (k - 0.25) / nu) & (t <= (k + 0.2) / nu)
        out.append(-np.polyfit(f[m], x[m], 1)[0] * fmax)
    return np.array(out)


# --------------------------------------------------------------------------- without YADE
def test_phi_of_yade_scripts_matches_incore_on_the_sample():
    poly = load_polygons()
    sample = json.loads(SAMPLE.read_text())
    assert abs(poly.solid_fraction(sample, None) - sample["phi_cv"]) < 1e-9


def test_batch_clipping_matches_one_by_one_and_handles_outside_and_inside():
    poly = load_polygons()
    rng = np.random.default_rng(3)
    polys = []
    for _ in range(200):
        n = rng.integers(3, 8)
        a = np.sort(rng.uniform(0, 2 * np.pi, n))
        polys.append(np.column_stack([np.cos(a), np.sin(a)]) * rng.uniform(0.1, 1.0)
                     + rng.uniform(-1.5, 1.5, 2))
    K = max(len(p) for p in polys)
    P = np.zeros((len(polys), K, 2))
    cnt = np.array([len(p) for p in polys])
    for i, p in enumerate(polys):
        P[i, :len(p)] = p
    rect = (-0.5, 0.7, -0.3, 0.9)
    Pc, cc = poly.clip_rect_batch(P, cnt, *rect)
    batch = poly.area_batch(Pc, cc)
    one = np.array([poly.area(poly.clip_rect(p, *rect)) for p in polys])
    np.testing.assert_allclose(batch, one, atol=1e-14)
    # a square half inside: exactly half its area
    sq = np.array([[0.2, 0.0], [1.2, 0.0], [1.2, 1.0], [0.2, 1.0]])
    assert abs(poly.area(poly.clip_rect(sq, 0.0, 0.7, -1.0, 2.0)) - 0.5) < 1e-15


def test_clump_outline_lies_on_the_polygon():
    """Outline spheres of radius r on the polygon shrunk by r: every sphere lies inside the
    polygon and touches its edge line (distance to the edge exactly r); corner spheres are
    tangent to both edges."""
    poly = load_polygons()
    sample = json.loads(SAMPLE.read_text())
    r = 0.15 * 0.025
    for g in sample["grains"][:20]:
        v = np.asarray(g["vertices"])
        e = np.roll(v, -1, axis=0) - v
        nrm = np.column_stack([e[:, 1], -e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]
        h = (nrm * v).sum(axis=1)
        c = poly.outline_centres(v, r, 1.3)
        dist = h[None, :] - c @ nrm.T                    # distance to each edge line, inside > 0
        assert dist.min() > r - 1e-12
        assert np.all(np.abs(dist.min(axis=1) - r) < 1e-12)
        gaps = np.linalg.norm(np.diff(np.vstack([c, c[:1]]), axis=0), axis=1)
        assert gaps.max() <= 1.3 * r + 1e-12
        cc = poly.corner_centres(v, 0.2 * r)
        dc = h[None, :] - cc @ nrm.T
        assert dc.min() > 0.2 * r - 1e-12


def test_cli_yade_without_yade_says_how_to_install(tmp_path):
    env = dict(os.environ, PATH=str(Path(sys.executable).parent), VIBRO_CACHE=str(tmp_path / "c"))
    env.pop("VIBRO_YADE", None)
    res = subprocess.run([sys.executable, "-m", "studies.cli", "run", "--engine", "yade",
                          "--sample", str(SAMPLE), "--out", str(tmp_path / "r")], cwd=REPO,
                         env=env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and "apt-get install" in lines[0] and lines[0].startswith("vibro: error:")
    assert not (tmp_path / "r").exists()


def test_yade_record_of_the_950_box_holds_the_drive_as_applied():
    """What confined_box.py reads from params.json: with drive_scaling "stress" on the 950-grain
    box, fmax, fmin and wall_mass multiplied once by its wall height over the paper's (the script
    uses `params` as given); "force" leaves them as given. The settings are the defaults."""
    from incore.experiment.params import PAPER_WALL_HEIGHT
    from studies.running.yade_engine import DEFAULT_OPTIONS, yade_record
    sample = json.loads(BOX950.read_text())
    factor = sample["box"]["height"] / PAPER_WALL_HEIGHT
    assert 2.9 < factor < 3.1
    rec = yade_record(RunParams(fmin=1e3, drive_scaling="stress"), sample)
    p = rec["params"]
    assert rec["engine"] == "yade" and rec["yade"] == DEFAULT_OPTIONS and rec["n_grains"] == 950
    assert p["drive_scaling"] == "force" and rec["drive"]["factor"] == factor
    assert (p["fmax"], p["fmin"], p["wall_mass"]) == (2e4 * factor, 1e3 * factor, 15.0 * factor)
    p = yade_record(RunParams(fmin=1e3), sample)["params"]
    assert (p["fmax"], p["fmin"], p["wall_mass"]) == (2e4, 1e3, 15.0)


def test_cli_help_lists_the_yade_engine():
    res = subprocess.run([sys.executable, "-m", "studies.cli", "run", "--help"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert "yade" in res.stdout


# --------------------------------------------------------------------------- friction (YADE)
@needs_yade
@pytest.mark.parametrize("push, slides", [(0.3, False), (0.5, True)])
def test_two_blocks_friction_is_coulomb_per_contact(tmp_path, push, slides):
    """Block A on block B on the floor, per-contact μ = 0.4: pushed at 0.3 m_A g neither moves;
    at 0.5 m_A g A slides over B (B stays) and every sliding sphere contact has f_t/f_n = 0.400."""
    res = friction_test("push", tmp_path / "f.json", push=push, mu_contact_gg=0.4, time=0.15)
    r = 0.15 * 0.025
    if slides:
        assert res["dx_A"] > 2 * r
        assert abs(res["dx_B"]) < 0.01 * res["dx_A"]       # B rocks on the bumps, never slides
        assert res["n_sliding_contact_samples"] > 0
    else:
        assert abs(res["dx_A"]) < 0.05 * r and abs(res["dx_B"]) < 0.05 * r
    if res["n_sliding_contact_samples"]:
        assert abs(res["ratio_min"] - 0.4) < 1e-6 and abs(res["ratio_max"] - 0.4) < 1e-6


@needs_yade
def test_effective_grain_friction_of_the_clumps_is_calibrated_to_mu(tmp_path):
    """The bumpy sphere outline raises the friction of two grains' faces above the per-contact
    value: with the default calibration (per-contact 0.75·μ) the static friction of a block on a
    block, averaged over four relative positions of the bumps, is μ = 0.4 within 0.05."""
    vals = [friction_test("ramp", tmp_path / f"r{i}.json", offset=off, rate=1.0)["mu_static"]
            for i, off in enumerate((0.0, 0.33, 0.66, 1.0))]
    assert None not in vals
    assert abs(np.mean(vals) - 0.4) < 0.05, vals


# --------------------------------------------------------------------------- the runs (shared)
PROGRESS: dict = {}     # ν -> the (done, total) calls of the YADE run's progress callback


@pytest.fixture(scope="session")
def xruns(tmp_path_factory):
    """{(engine, ν): (run dir, timeseries)} for incore and YADE at 5, 10 and 20 Hz, 1 s each."""
    if not yade_available():
        pytest.skip(f"{INSTALL_HINT} [needs yade]")
    sample = json.loads(SAMPLE.read_text())
    root = tmp_path_factory.mktemp("xcheck")
    out = {}
    for nu in FREQS:
        run = RunParams(nu=nu, duration=DURATION)
        for engine in ("incore", "yade"):
            d = root / f"{engine}-{nu:g}Hz"
            if engine == "yade":
                calls = PROGRESS.setdefault(nu, [])
                execute_yade(sample, run, d, progress=lambda done, total: calls.append((done, total)))
            else:
                execute(sample, run, d)
            out[engine, nu] = (d, pd.read_csv(d / "timeseries.csv"))
    return out


@pytest.mark.crosscheck       # it uses the shared runs: -m "not crosscheck" does not build them
@needs_yade
def test_yade_run_directory_follows_the_contract(xruns):
    d, ts = xruns["yade", 5.0]
    for name in ("params.json", "sample.json", "timeseries.csv", "snapshots.npz", "run.json", "DONE"):
        assert (d / name).exists(), name
    rec = json.loads((d / "params.json").read_text())
    inc = json.loads((xruns["incore", 5.0][0] / "params.json").read_text())
    assert rec["engine"] == "yade" and rec["params"] == inc["params"]
    assert rec["params"] == dataclasses.asdict(RunParams(nu=5.0, duration=DURATION).for_grains(95))
    for c in ("t", "x", "v", "f", "f_g", "phi"):
        assert c in ts.columns
    assert np.isfinite(ts[["t", "x", "v", "f", "phi"]].to_numpy()).all()
    inc_ts = xruns["incore", 5.0][1]
    np.testing.assert_allclose(ts["t"].to_numpy(), inc_ts["t"].to_numpy(), atol=1e-9)
    np.testing.assert_allclose(ts["f"].to_numpy(), inc_ts["f"].to_numpy(), atol=1e-6)
    info = json.loads((d / "run.json").read_text())
    assert abs(info["phi_sample"] - inc_ts["phi"].iloc[0]) < 1e-9       # same sample, same clipping
    z = np.load(d / "snapshots.npz")
    S, N = z["q"].shape[:2]
    assert z["q"].shape == z["v"].shape == (S, N, 3) and z["t"].shape == z["wall_x"].shape == (S,)
    off = z["contact_offset"]
    assert off.shape == (S + 1,) and off[0] == 0 and off[-1] == len(z["a"]) and np.all(np.diff(off) >= 0)
    a, b = z["a"], z["b"]
    assert np.all(b < N) and np.all((a >= N) | (a < b))                # a wall is always a
    np.testing.assert_allclose(np.hypot(z["nx"], z["ny"]), 1.0, atol=1e-9)
    assert np.all(z["fn"] >= 0) and set(np.unique(z["status"])) <= {0, 1, 2}
    # the force network carries the weight and the drive: floor contacts ≈ weight at rest
    mtot = sum(g["mass"] for g in json.loads((d / "sample.json").read_text())["grains"])
    fl = (a == N)
    s0 = slice(off[0], off[1])
    assert 0.5 * mtot * 9.81 < (z["fn"][s0] * fl[s0]).sum() < 2.0 * mtot * 9.81 + 2e4
    # progress covers the settle (before t = 0) and the drive, in YADE steps
    assert info["settle_steps"] > 0 and info["cpu_time_s"] > 0 and info["settle_cpu_time_s"] > 0
    calls = PROGRESS[5.0]
    total = info["settle_steps"] + info["steps"]
    assert calls and all(t == total for _, t in calls)
    done = [c for c, _ in calls]
    assert done == sorted(done) and done[0] < info["settle_steps"] <= done[-1] <= total
    # a finished run is skipped
    mtime = (d / "DONE").stat().st_mtime
    execute_yade(json.loads(SAMPLE.read_text()), RunParams(nu=5.0, duration=DURATION), d)
    assert (d / "DONE").stat().st_mtime == mtime


@pytest.mark.crosscheck
@needs_yade
def test_dx_max_scales_as_nu_to_minus_two_in_both_engines(xruns):
    """Least-squares exponent over 5, 10 and 20 Hz (between 5 and 10 Hz alone this packing gives
    −1.5 in incore: one packing and 1-s windows, see the README)."""
    for engine in ("incore", "yade"):
        d = [dx_max(xruns[engine, nu][1], nu).mean() for nu in FREQS]
        slope = np.polyfit(np.log(FREQS), np.log(d), 1)[0]
        assert abs(slope + 2.0) < 0.4, (engine, d, slope)


@pytest.mark.crosscheck
@needs_yade
def test_both_engines_compact_over_the_run(xruns):
    for (engine, nu), (d, ts) in xruns.items():
        xj = x_j(ts, nu)
        assert xj[-1] < xj[0], (engine, nu, xj)
        t, phi = ts["t"].to_numpy(), ts["phi"].to_numpy()
        first = (t >= 1 / nu) & (t < 2 / nu)
        last = t >= t[-1] - 1 / nu
        assert phi[last].mean() > phi[first].mean(), (engine, nu)


@pytest.mark.crosscheck
@needs_yade
def test_both_engines_jam_in_every_period(xruns):
    """Every period after the initial contraction holds a jammed phase: D at rest under f_g = f
    for at least a tenth of the period (typically 0.3–0.7; the least, 0.15, is YADE's first
    period after 0.1 s at 20 Hz, still at the end of the contraction)."""
    for (engine, nu), (d, ts) in xruns.items():
        jam = jammed_fraction(ts, nu, 2e4)
        assert jam.min() >= 0.1, (engine, nu, jam)


@pytest.mark.crosscheck
@needs_yade
def test_dx_max_of_the_engines_agree_within_a_third(xruns):
    """YADE's Δx_max over incore's on the same packing, at 5 and 10 Hz: their mean within
    (0.8, 1.3), each within (0.67, 1.5). One packing's 4 or 9 periods move with the last bit of
    the solver (chaos): 1.24 and 0.88 at 5 and 10 Hz at 38c43e4, 1.37 and 1.03 once the local
    solve multiplied by W's inverses (0.99 to 1.08 under older defaults, README), so each ratio
    alone gets a wide bound and their mean the tight one. Ten times softer YADE contacts (kn 3e8
    N/m) give 1.34 and 1.44, a mean of 1.39, and fail."""
    ratios = []
    for nu in COMPARED:
        a, b = (dx_max(xruns[e, nu][1], nu).mean() for e in ("incore", "yade"))
        assert 0.67 < b / a < 1.5, (nu, a, b)
        ratios.append(b / a)
    assert 0.8 < np.mean(ratios) < 1.3, ratios


@pytest.mark.crosscheck
@needs_yade
def test_yade_contacts_are_rigid_enough(xruns):
    """The elastic part of D's motion stays below 10 % of Δx_max at the compared frequencies
    (median over periods of fmax·|dx/df| on the unloading branch; about 20 µm at kn = 3e9 N/m)."""
    for nu in COMPARED:
        ts = xruns["yade", nu][1]
        ratio = np.median(elastic_part(ts, nu, 2e4)) / dx_max(ts, nu).mean()
        assert ratio < 0.1, (nu, ratio)


@needs_yade
def test_cli_yade_run_writes_a_run_and_restarts_an_interrupted_one(tmp_path):
    """`vibro run --engine yade` with the incore flags: a complete folder; a folder left without
    DONE (interrupted) is run again from the start; a finished one is skipped."""
    out = tmp_path / "r"
    args = [sys.executable, "-m", "studies.cli", "run", "--engine", "yade", "--sample", str(SAMPLE),
            "--nu", "10", "--duration", "0.05", "--quiet", "--out", str(out)]
    env = dict(os.environ, VIBRO_CACHE=str(tmp_path / "c"))
    res = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert (out / "DONE").exists() and "YADE steps" in res.stdout
    rows = len(pd.read_csv(out / "timeseries.csv"))
    assert rows == 201                                   # t = 0 and every 2.5e-4 s, as incore
    (out / "DONE").unlink()                              # as if killed before the end
    (out / "timeseries.csv").write_text("t,x\n0,0\n")
    res = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert len(pd.read_csv(out / "timeseries.csv")) == rows
    mtime = (out / "DONE").stat().st_mtime
    res = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and (out / "DONE").stat().st_mtime == mtime
    # an incore run in the same folder is refused (another engine), in one line
    res = subprocess.run(args[:5] + ["incore"] + args[6:], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 2 and len(res.stderr.splitlines()) == 1
