"""Shared fixtures: the packaged paper box and one driven run of it (made once per session)."""
import json
from importlib import resources

import pytest

from incore.experiment.box import build_run, highest_point
from incore.experiment.params import RunParams
from incore.experiment.rundir import execute
from incore.mechanics.system import FIXED

import pandas as pd


@pytest.fixture(scope="session")
def paper_sample():
    return json.loads(resources.files("incore").joinpath("data/paper_box_seed0.json").read_text())


@pytest.fixture(scope="session")
def paper_run(paper_sample, tmp_path_factory):
    """1.2 s of the paper's run (ν = 5 Hz, fmax = 2e4 N) recorded every step."""
    out = tmp_path_factory.mktemp("run5hz")
    execute(paper_sample, RunParams(duration=1.2), out)
    return out, pd.read_csv(out / "timeseries.csv")


@pytest.fixture(scope="session")
def rest_speed():
    """rest_speed(sample, steps): the largest grain speed over `steps` steps of a prepared
    packing with every wall fixed, under the contact law it was prepared with (its slop); first
    checks that the packing's top is where sample.json says."""
    def speed(sample, steps):
        sim = build_run(sample, RunParams(fmax=0.0, slop=sample["solver"]["slop"]))
        sim.set_wall_control("right", 0, FIXED)
        assert abs(highest_point(sim) - sample["top"]) < 1e-12
        vmax = 0.0
        for _ in range(steps):
            sim.step()
            vmax = max(vmax, sim.grain_speed().max())
        return vmax
    return speed
