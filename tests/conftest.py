"""Shared fixtures: the packaged paper box and one driven run of it (made once per session);
the outside tools a test needs, and CI's rule that none of them may be skipped.

`@pytest.mark.needs("yade")` (or "siconos", "vtk", "distributed"): the test is skipped with
the install command as the reason when the tool is missing. With VIBRO_REQUIRE=yade,siconos,...
(what .ci/run sets; "all" names every tool) a missing required tool fails the test instead, and
so does any other skip (pytest.skip, importorskip, a skipif): a CI whose install failed cannot
go green by skipping. Tools not named stay skippable. A test that needs YADE or Siconos belongs
to the full tier (marked slow here).
"""
import importlib.util
import json
import os
import re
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


# --------------------------------------------------------------------------- outside tools
def _yade():
    from studies.running.yade_engine import INSTALL_HINT, yade_available
    return yade_available(), INSTALL_HINT


def _siconos():
    from studies.running.siconos_engine import MISSING, siconos_available
    return siconos_available(), MISSING


def _module(name, hint):
    return lambda: (importlib.util.find_spec(name) is not None, hint)


TOOLS = {"yade": _yade, "siconos": _siconos,
         "vtk": _module("vtk", "the vtk wheel is not installed (pip install -e '.[test]')"),
         "distributed": _module("distributed", "dask.distributed is not installed (pip install -e '.[test]')")}
_TAG = re.compile(r"\[needs (\w+)\]$")


def required() -> set:
    names = {t.strip() for t in os.environ.get("VIBRO_REQUIRE", "").split(",") if t.strip()}
    return set(TOOLS) if "all" in names else names


def pytest_configure(config):
    config.addinivalue_line("markers", "needs(tool): the test needs an outside tool "
                            f"({', '.join(TOOLS)}); skipped without it unless VIBRO_REQUIRE names it")
    unknown = required() - set(TOOLS)
    if unknown:
        raise pytest.UsageError(f"VIBRO_REQUIRE names unknown tools {sorted(unknown)} "
                                f"(known: {', '.join(TOOLS)}, all)")


FULL_TIER_TOOLS = {"yade", "siconos"}     # a test that needs one is in the full tier (slow)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if any(FULL_TIER_TOOLS & set(m.args) for m in item.iter_markers("needs")):
            item.add_marker(pytest.mark.slow)


_available: dict = {}


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    for mark in item.iter_markers("needs"):
        for tool in mark.args:
            if tool not in _available:
                _available[tool] = TOOLS[tool]()
            ok, hint = _available[tool]
            if not ok:
                pytest.skip(f"{hint} [needs {tool}]")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Under VIBRO_REQUIRE every skip fails, but those of a tool it does not name."""
    rep = (yield).get_result()
    req = required()
    if not req or not rep.skipped or hasattr(rep, "wasxfail"):
        return
    reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
    tag = _TAG.search(reason)
    if tag and tag.group(1) not in req:
        return
    rep.outcome = "failed"
    req_text = f"VIBRO_REQUIRE={os.environ.get('VIBRO_REQUIRE')}"
    rep.longrepr = (f"{req_text} requires {tag.group(1)}, which is missing: {reason}" if tag else
                    f"a skip under {req_text}, where no skip may hide a test: {reason}")
