"""The recorder's compiled columns keep the bits of their numpy definitions.

The determinism hash covers p and phi too, but a mismatch there names no culprit; these tests do.
Regressions caught: a compiled p that sums its terms in another order than numpy's pairwise sum
(or drops a wall's side of a contact), and a solid fraction whose shortcut for grains wholly
inside the control volume changes their shoelace sum, or takes a grain on the edge as inside."""
import json
from importlib import resources

import numpy as np
import pytest

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.experiment.recorder import mean_pressure, mean_pressure_numpy
from incore.mechanics.geometry import clipped_area, solid_fraction


@pytest.fixture(scope="module")
def running_sim():
    sample = json.loads(resources.files("incore").joinpath("data/paper_box_seed0.json").read_text())
    run = RunParams().for_sample(sample)[0]
    return build_run(sample, run), sample


def solid_fraction_clipping_all(sim, xmin, xmax, ymin, ymax):
    """solid_fraction as it was: every grain through clipped_area."""
    total = 0.0
    for i in range(sim.n_grains):
        c, s = np.cos(sim.q[i, 2]), np.sin(sim.q[i, 2])
        vb = sim.vbody[sim.voff[i]: sim.voff[i + 1]]
        px = np.array([sim.q[i, 0] + c * bx - s * by for bx, by in vb])
        py = np.array([sim.q[i, 1] + s * bx + c * by for bx, by in vb])
        total += clipped_area(px, py, xmin, xmax, ymin, ymax)
    return total / ((xmax - xmin) * (ymax - ymin))


def test_compiled_pressure_and_fraction_keep_the_numpy_bits(running_sim):
    sim, sample = running_sim
    cv = sample["control_volume"]
    rects = [(cv["xmin"], cv["xmax"], cv["ymin"], cv["ymax"]),     # cuts the grains at its edges
             (-1.0, 2.0, -1.0, 2.0),                                # holds every grain
             (0.1, 0.25, 0.05, 0.12)]                               # inside the packing
    seen_walls = False
    for step in range(60):
        sim.step()
        if step % 10:
            continue
        area = float(sim.q[sim.wall_index["right"], 0]) * 0.3
        p, ref = mean_pressure(sim, area), mean_pressure_numpy(sim, area)
        assert p > 0 and p == ref                      # the same bits, not close
        seen_walls |= bool((sim.cint[:sim.nc, :2] >= sim.n_grains).any())
        for r in rects:
            assert solid_fraction(sim.q, sim.voff, sim.vbody, sim.n_grains, *r) == \
                solid_fraction_clipping_all(sim, *r)
    assert seen_walls                                  # wall contacts were in the sums
