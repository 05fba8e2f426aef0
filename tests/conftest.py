"""Shared fixtures: the packaged paper box and one driven run of it (made once per session)."""
import json
from importlib import resources

import pytest

from incore.experiment.params import RunParams
from incore.experiment.rundir import execute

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
