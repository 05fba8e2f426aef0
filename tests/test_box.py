"""The confined box: preparation protocol, the drive, accuracy, and the paper's ν⁻² scaling."""
import numpy as np
import pandas as pd
import pytest

from incore.experiment.params import RunParams
from incore.experiment.prepare import PrepConfig, prepare
from incore.experiment.sample import validate_sample
from incore.mechanics.geometry import PAPER_DIAMETERS
from incore.experiment.rundir import execute


@pytest.fixture(scope="module")
def fresh_sample():
    return prepare(seed=3)


def test_preparation_protocol(fresh_sample, rest_speed):
    s = validate_sample(fresh_sample)
    assert len(s["grains"]) == 95
    gap = s["box"]["height"] - s["top"]
    assert gap == pytest.approx(0.01, abs=1e-3)
    # compressed until jammed, not stopped early by a collision spike (a false stop leaves about
    # 0.58); frictional zero-g jamming gives 0.68-0.76 over seeds 0-6
    assert 0.66 < s["phi_top"] < 0.82
    assert 0.62 < s["phi_box"] < s["phi_top"]
    assert 0.62 < s["phi_cv"] < 0.85
    assert s["log"]["compress_time"] > 5.0       # the lid travelled from 0.6 m to ~0.22 m
    # the packing is at rest: the same box with every wall fixed does not move
    assert rest_speed(s, 400) < 1e-4


def test_preparation_is_reproducible_and_seeded():
    cfg = PrepConfig(n_grains=12, width=0.2)
    a, b, c = prepare(1, cfg), prepare(1, cfg), prepare(2, cfg)
    assert a["grains"] == b["grains"]
    assert a["grains"] != c["grains"]


def drive_formula(t, fmax=2e4, fmin=0.0, nu=5.0):
    return 0.5 * (fmax + fmin) - 0.5 * (fmax - fmin) * np.sin(2 * np.pi * nu * t)


def test_recorded_force_is_the_drive_formula(paper_run):
    _, d = paper_run
    assert np.allclose(d.f, drive_formula(d.t), rtol=0, atol=1e-9)


def test_wall_obeys_its_equation_of_motion(paper_run):
    """m Δv/h = f_g − f(t + θh) every step: the wall moves outward only while f < f_g."""
    _, d = paper_run
    h, m = 2.5e-4, RunParams().wall_mass
    acc = m * np.diff(d.v.values) / h
    net = d.f_g.values[1:] - drive_formula(d.t.values[:-1] + 0.5 * h)
    assert np.allclose(acc, net, rtol=1e-9, atol=1e-6 * 2e4)
    speeding_out = acc > 1.0
    assert speeding_out.any() and (net[speeding_out] > 0).all()


def test_wall_is_jammed_most_of_each_period(paper_run):
    _, d = paper_run
    # past the initial contraction: two periods here (with slop 0 the sample's sub-µm overlaps,
    # left by its preparation under slop 0.5 µm, are removed in the first period)
    after = d[d.t > 0.4]
    # jammed: slower than 1 mm/s, 1 % of the unjamming speed (~0.1 m/s); the rest of the time
    # the wall unjams, or creeps during the collective rearrangements at the force peak
    still = (after.v.abs() < 1e-3).mean()
    assert still > 0.5
    # and it does move each period: unjamming near the force minimum
    for k in range(2, 6):
        period = after[(after.t >= k * 0.2) & (after.t < (k + 1) * 0.2)]
        if len(period) > 100:
            assert period.v.max() > 1e-3


def test_overlap_stays_below_one_percent_of_dmin(paper_run):
    _, d = paper_run
    assert d.max_overlap.max() < 0.01 * PAPER_DIAMETERS[0]
    assert d.converged.mean() > 0.99


def test_jammed_wall_carries_the_drive(paper_run):
    _, d = paper_run
    jammed = d[(d.t > 0.2) & (d.v.abs() < 1e-3) & (d.f > 5e3)]
    assert len(jammed) > 1000
    f_mid = drive_formula(jammed.t - 0.5 * 2.5e-4)      # the drive acts at t + θh of the step
    rel = np.abs(jammed.f_g - f_mid) / f_mid
    assert np.median(rel) < 0.005 and np.percentile(rel, 95) < 0.05


def dx_max_per_period(d, nu, skip=1):
    T = 1.0 / nu
    out = []
    for k in range(skip, int(round(d.t.max() * nu))):
        p = d[(d.t >= k * T) & (d.t < (k + 1) * T)]
        out.append(p.x.max() - p.x.iloc[0])
    return np.array(out)


@pytest.mark.slow
def test_dx_max_scales_as_inverse_square_frequency(paper_sample, paper_run, tmp_path):
    """The paper's Δx_max ∝ ν⁻² on this packing: the least-squares exponent over 5, 10 and 20 Hz
    (1.2 s each, the first 0.2 s left out) is −1.81 (the paper −2; our 7-packing study −1.82
    [−1.89, −1.75]). Bounds ±0.3 around −1.9: a regression to −1.3 or to −2.7 (what the old
    bounds on Δx5/Δx10 alone, 2.5 to 6.5, accepted) fails. Between 5 and 10 Hz alone this packing
    gives 2.51, an exponent of −1.33 (5-Hz transients; the YADE cross-check says the same)."""
    _, d5 = paper_run
    runs = {5.0: d5}
    for nu in (10.0, 20.0):
        execute(paper_sample, RunParams(nu=nu, duration=1.2), tmp_path / f"nu{nu:g}")
        runs[nu] = pd.read_csv(tmp_path / f"nu{nu:g}" / "timeseries.csv")
    dx = [dx_max_per_period(d, nu, skip=max(1, int(round(0.2 * nu)))).mean() for nu, d in runs.items()]
    assert dx[0] > dx[1] > dx[2] > 0
    slope = np.polyfit(np.log(list(runs)), np.log(dx), 1)[0]
    assert -2.2 < slope < -1.6, (dx, slope)
