"""The issue-12 measurement tools (scripts/cpg_*.py, mprgp_proto.py; README "Projected conjugate
gradient"): the captured problem is the one the step's NLGS solves, and the two projected
conjugate gradients solve small problems to round-off inside the Coulomb cone."""
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.mechanics import layout as L, solve
from incore.mechanics.problem import natural_map_error

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import cpg_capture  # noqa: E402
import cpg_proto  # noqa: E402
import mprgp_proto  # noqa: E402


def in_cone(r, mu):
    rn, rt = r[0::2], r[1::2]
    return bool(np.all(rn >= 0.0) and np.all(np.abs(rt) <= mu * rn * (1 + 1e-12) + 1e-300))


@pytest.fixture(scope="module")
def captured(paper_sample):
    """A warm-started problem 60 steps into a 5 Hz run, and the real step's statistics."""
    sim = build_run(paper_sample, RunParams())
    for _ in range(60):
        sim.step()
    q, v, t = sim.q.copy(), sim.v.copy(), sim.par[L.P_T]
    nc = cpg_capture.pre_nlgs(sim)
    prob = dict(nc=nc, cint=sim.cint[:nc].copy(), cflt=sim.cflt[:nc].copy(), v=sim.v.copy())
    sim.q[:], sim.v[:], sim.par[L.P_T] = q, v, t
    st = sim.step().copy()
    return sim, prob, st


def test_captured_problem_is_the_one_the_step_solves(captured):
    """NLGS with the defaults on the captured arrays: the step's sweeps, error and impulses, bit
    for bit."""
    sim, prob, st = captured
    p = sim.params
    cint, cflt, v, nc = prob["cint"].copy(), prob["cflt"].copy(), prob["v"].copy(), prob["nc"]
    stats = np.zeros(L.NSTAT)
    solve.nlgs(v, sim.invm, cint, cflt, nc, p.tol, p.min_iter, p.max_iter, p.error_tol,
               p.res_tol * 9.81 * p.dt, p.relax, stats, p.chebyshev)
    assert nc == sim.nc and stats[L.ST_ITER] == st[L.ST_ITER]
    assert solve.natural_map_error(v, cint, cflt, nc) == st[L.ST_ERROR]
    assert np.array_equal(cflt[:, L.RN], sim.cflt[:nc, L.RN])


def test_both_gradients_reduce_the_error_inside_the_cone(captured):
    """From the step's warm start, both methods stay in K and lower the natural-map error."""
    sim, prob, _ = captured
    W, q, mu, r0 = cpg_proto.local(prob, sim.invm)
    e0 = natural_map_error(W, q, mu, r0)
    r1, errs = cpg_proto.cpg(W, q, mu, r0, 100)
    r2, hist = mprgp_proto.mprgp(W, q, mu, r0, 200, shift_every=5, scaled=True)
    assert in_cone(r1, mu) and in_cone(r2, mu)
    assert min(errs) < 0.5 * e0 and hist[-1][1] < 0.5 * e0


@pytest.mark.parametrize("scaled", [False, True])
def test_mprgp_solves_a_random_frictional_problem(scaled):
    """A random positive definite W (100 contacts, a tenth frictionless): the Coulomb problem to
    1e-12 within 400 W products, the answer in the cone."""
    rng = np.random.default_rng(1)
    nc = 100
    A = rng.normal(size=(2 * nc, 2 * nc))
    W = sp.csr_matrix(A @ A.T / (2 * nc) + 0.05 * np.eye(2 * nc))
    q = rng.normal(size=2 * nc)
    mu = np.full(nc, 0.5)
    mu[:10] = 0.0
    r, hist = mprgp_proto.mprgp(W, q, mu, np.zeros(2 * nc), 400, shift_every=5, scaled=scaled)
    assert in_cone(r, mu) and np.all(r[1:20:2] == 0.0)
    assert natural_map_error(W, q, mu, r) < 1e-12
