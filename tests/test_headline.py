"""The headline numbers of the last changes of defaults, guarded (slow tier):

- the paper study's defaults resolve 60 Hz: on two packings Δx_max(60 Hz) / Δx_max(20 Hz) is
  below 0.2 (ν⁻² gives 0.111; the convergence study's target is 0.15): a creep of the jammed
  wall at 60 Hz, which the step and the solver's tolerances must keep small, raises it;
- a 950-grain box (the size study's largest) prepares: jammed, settled at rest, the lid 1 cm
  above the top, φ as the 95-grain box's.
"""
import numpy as np
import pandas as pd
import pytest

from incore.experiment.params import RunParams
from incore.experiment.prepare import PrepConfig, paper_aspect_width, prepare
from incore.experiment.rundir import execute
from incore.experiment.sample import validate_sample
from studies.analysis import cycle
from studies.running.samples import prepared_sample

RATIO_MAX = 0.2
SEEDS = (0, 1)
DURATION = 1.0          # s, the paper study's shortest run (min_duration)


def steady_dx_max(run_dir, nu):
    """Mean Δx_max over the run's steady periods (cycle.period_table, as the studies do)."""
    per = cycle.period_table(pd.read_csv(run_dir / "timeseries.csv"), nu)
    dx = per.loc[~per["transient"], "dx_max"].dropna()
    assert len(dx) >= 10, len(dx)
    return float(dx.mean())


@pytest.mark.slow
def test_the_defaults_resolve_60_hz(tmp_path):
    """Per packing (seeds 0 and 1, prepared as the paper study prepares them), Δx_max at 60 Hz
    over Δx_max at 20 Hz with every solver setting at its default: below RATIO_MAX on each."""
    ratios = {}
    for seed in SEEDS:
        sample = prepared_sample(seed)
        dx = {nu: None for nu in (20.0, 60.0)}
        for nu in dx:
            out = tmp_path / f"s{seed}-{nu:g}Hz"
            execute(sample, RunParams(nu=nu, duration=DURATION, seed=seed), out)
            dx[nu] = steady_dx_max(out, nu)
        ratios[seed] = dx[60.0] / dx[20.0]
    assert all(0.0 < r < RATIO_MAX for r in ratios.values()), ratios
    print(f"Δx_max(60 Hz) / Δx_max(20 Hz) per packing: {ratios}")


@pytest.mark.slow
def test_a_950_grain_box_prepares(rest_speed):
    """The size study's largest box, seed 0, as `vibro prepare --n-grains 950` makes it (66 s of
    CPU on a free machine): jammed by the lid, settled, at rest under every wall fixed."""
    n = 950
    s = validate_sample(prepare(0, PrepConfig(n_grains=n, width=paper_aspect_width(n))))
    assert len(s["grains"]) == n and s["box"]["width"] == pytest.approx(1.25)
    assert s["box"]["height"] - s["top"] == pytest.approx(0.01, abs=1e-3)
    assert s["log"]["compress_time"] > 5.0 and s["log"]["settle_time"] < PrepConfig().max_settle
    # jammed, not stopped early by a collision spike (a false stop leaves about 0.58): measured
    # φ 0.791 up to the top and 0.812 in the control volume for seed 0 (README, "Bigger boxes")
    assert 0.74 < s["phi_top"] < 0.84 and 0.76 < s["phi_cv"] < 0.86
    assert rest_speed(s, 100) < 1e-4
