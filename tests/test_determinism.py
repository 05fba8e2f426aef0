"""The same seed gives the same bits: a short run's timeseries.csv pinned by its SHA-256.

As Box2D v3 tests its cross-platform determinism: the kernels are compiled without fastmath (no
reassociation, no FMA contraction, so the CPU's vector width cannot change a sum), and the
Python side takes cos/sin from libm and avoids BLAS for the numbers that enter the dynamics or
the recorded columns. The hash below was made on x86-64 (AVX-512 machine) with

    Python 3.11.7, numpy 2.4.6, numba 0.68.1 / llvmlite 0.50.0, scipy 1.17.1, glibc 2.36

(the versions of constraints.txt, which the README's install command and .ci/run use) and holds
wherever the same libm results and the same compiled arithmetic are had; a change of the
solver's defaults or of the recorded columns changes it on purpose (then update it here, with
the reason in the commit). Other versions of those packages may change the last bits: the test
says so, naming them, before it compares. A mismatch on another machine with these versions is
a bug.
"""
import hashlib
import json
import os
import subprocess
import sys
from importlib import metadata, resources
from pathlib import Path

import numba
import numpy as np
import pytest

from incore.experiment.params import RunParams
from incore.experiment.rundir import execute

CONSTRAINTS = Path(__file__).resolve().parents[1] / "constraints.txt"
HASH_VERSIONS = {"numpy": "2.4.6", "numba": "0.68.1", "llvmlite": "0.50.0", "scipy": "1.17.1"}
PINNED_SHA256 = "cd6bc15446a09ad193648ba6eb9a7af78b42b2bb367b02b3c64161e2755870ce"
RUN = dict(duration=0.2)           # 800 steps of the packaged box at the paper's defaults
# the same run in plain sweeps, as the defaults were before the Chebyshev semi-iteration
# (catches a change of the plain NLGS hidden behind the new default); re-pinned with the default
# when the local solve took W's inverses per step (layout INN … ISM) instead of dividing
PLAIN_SHA256 = "cc0045294bc7ab158156fb58308a4c08b8c77e2210690af5b18626f9e5d4e5b5"
PLAIN = dict(duration=0.2, chebyshev=0.0, min_iter=200)


def sha256(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    sample = json.loads(resources.files("incore").joinpath("data/paper_box_seed0.json").read_text())
    out = tmp_path_factory.mktemp("det")
    execute(sample, RunParams(**RUN), out)
    return sample, out


def test_same_run_twice_same_bits(short_run, tmp_path):
    sample, out = short_run
    execute(sample, RunParams(**RUN), tmp_path / "again")
    assert sha256(tmp_path / "again" / "timeseries.csv") == sha256(out / "timeseries.csv")


def constraints() -> dict:
    """{package: version} of constraints.txt's `name==version` lines."""
    pins = {}
    for line in CONSTRAINTS.read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[name.strip().lower()] = version.strip()
    return pins


def other_versions() -> dict:
    """{package: (the hash's version, the installed one)} where they differ."""
    got = {name: metadata.version(name) for name in HASH_VERSIONS}
    return {n: (v, got[n]) for n, v in HASH_VERSIONS.items() if got[n] != v}


def test_constraints_pin_the_versions_of_the_hash():
    assert constraints() == HASH_VERSIONS


def test_timeseries_hash_is_pinned(short_run):
    wrong = other_versions()
    assert not wrong, ("the pinned hash was made with " + ", ".join(f"{n} {v}" for n, v in HASH_VERSIONS.items())
                       + "; installed here: " + ", ".join(f"{n} {w[1]}" for n, w in wrong.items())
                       + f" (other bits may follow): pip install -e '.[test]' -c {CONSTRAINTS.name}")
    _, out = short_run
    got = sha256(out / "timeseries.csv")
    versions = f"numpy {np.__version__}, numba {numba.__version__}"
    assert got == PINNED_SHA256, f"timeseries.csv of {RUN} hashes to {got} ({versions})"


def test_plain_sweeps_keep_their_hash(tmp_path):
    sample = json.loads(resources.files("incore").joinpath("data/paper_box_seed0.json").read_text())
    execute(sample, RunParams(**PLAIN), tmp_path / "plain")
    got = sha256(tmp_path / "plain" / "timeseries.csv")
    assert got == PLAIN_SHA256, f"timeseries.csv of {PLAIN} hashes to {got}"


# The coloured order (2 strips), with the semi-iteration and in plain sweeps: pinned at 3254f55
# (catches a change of the order's arithmetic that the sequential hashes cannot see); with the
# semi-iteration re-pinned when its pass went by strips (coloured.chebyshev_extrapolate_coloured:
# a body's clipping pushes strip's first, the restart test's sum per group)
COLOURED_SHA256 = {
    0.95: "67c310ae539cc496a314361830f4fcb4da455b698eac2915757e3b51d0f3c4cd",
    0.0: "288f864c922c303e7b806cd93e9044d51116ec8f578295e6a5449cac2f202184"}


@pytest.mark.parametrize("rho", sorted(COLOURED_SHA256))
def test_the_coloured_order_keeps_its_hash(tmp_path, rho):
    sample = json.loads(resources.files("incore").joinpath("data/paper_box_seed0.json").read_text())
    kw = dict(duration=0.2, nlgs_order="coloured", chebyshev=rho)
    if rho == 0.0:
        kw["min_iter"] = 200
    execute(sample, RunParams(**kw), tmp_path / "coloured")
    got = sha256(tmp_path / "coloured" / "timeseries.csv")
    assert got == COLOURED_SHA256[rho], f"timeseries.csv of {kw} hashes to {got}"


# Over-relaxed (ω = 1.3) in both orders, pinned at a99da28, before an update whose contact starts
# and stays open ended early (solve.sweep_range): the same bits since (catches an early exit that
# differs from the full update where the relaxation step runs; the hashes above all have ω = 1)
RELAXED_SHA256 = {
    "sequential": "ebb7c3ad693e2c212aaec22030729e0bbfba2c8ba7ce25d7d07142a90dacb6a3",
    "coloured": "b52e8814610eb4c81becc23e6e42c959fade509a0101e5ba21e54aabe8746d8c"}


@pytest.mark.parametrize("order", sorted(RELAXED_SHA256))
def test_an_over_relaxed_run_keeps_its_hash(tmp_path, order):
    sample = json.loads(resources.files("incore").joinpath("data/paper_box_seed0.json").read_text())
    kw = dict(duration=0.2, relax=1.3, nlgs_order=order)
    execute(sample, RunParams(**kw), tmp_path / order)
    got = sha256(tmp_path / order / "timeseries.csv")
    assert got == RELAXED_SHA256[order], f"timeseries.csv of {kw} hashes to {got}"


FRESH = """
import json, sys
from importlib import resources
from incore.experiment.params import RunParams
from incore.experiment.rundir import execute
sample = json.loads(resources.files("incore").joinpath("data/paper_box_seed0.json").read_text())
execute(sample, RunParams(**json.loads(sys.argv[1])), sys.argv[2])
"""


@pytest.mark.slow
def test_a_freshly_compiled_process_gives_the_same_bits(short_run, tmp_path):
    """numba compiles anew in an empty cache folder: the bits must not depend on whether the
    kernels were just compiled or loaded from the cache (with fastmath they did: the first
    study on a fresh checkout prepared other packings than the next ones)."""
    _, out = short_run
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    subprocess.run([sys.executable, "-c", FRESH, json.dumps(RUN), str(tmp_path / "fresh")],
                   env=env, check=True, timeout=600)
    assert any((tmp_path / "numba").rglob("*.nbi"))            # it did compile there
    assert sha256(tmp_path / "fresh" / "timeseries.csv") == sha256(out / "timeseries.csv")
