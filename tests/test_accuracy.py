"""The size-free accuracy measure of a step (solve.velocity_residual, layout.ST_RES).

Per contact, e_c = ‖s − proj_K(s − w̃)‖ [m/s] with s = W_nn r and w̃ = (w_n + μ|w_t|, w_t): the
natural map of Signorini–Coulomb with the contact's own ρ = 1/W_nn, in velocity units. A step's
measure is res = √(Σ e_c² / closed contacts) / (G0 h). Unlike Siconos's fc2d error (divided by
‖q‖ + 1, and ‖q‖ is mostly the gap terms g/(θh) of the open contacts the margin catches), it does
not change when open contacts are added, nor when a packing is repeated side by side.
"""
import json
from importlib import resources

import numpy as np
import pytest

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.mechanics import reference, solve
from incore.mechanics.layout import (G0, MU, RN, RT, UN, UT, ST_CONV, ST_COULOMB, ST_ERROR, ST_ITER,
                                     ST_RES, ST_RES_MAX, WNN)
from incore.mechanics.system import SolverParams

from test_error import one_contact
from test_reference import grid_cluster

BACKENDS = {"numba": solve, "reference": reference}


def residual(mod, v, cint, cflt, n):
    if mod is solve:
        return solve.velocity_residual(v, cint, cflt, n, np.empty(0))
    return reference.velocity_residual(v, cint, cflt, n)


@pytest.mark.parametrize("backend", BACKENDS)
def test_residual_velocities_by_hand(backend):
    mod = BACKENDS[backend]

    def e_of(rn, rt, un, ut, wnn=2.0, **kw):
        v, cint, cflt = one_contact(rn, rt, un, ut, **kw)
        cflt[0, WNN] = wnn
        s2, emax, nclosed, cex = residual(mod, v, cint, cflt, 1)
        assert s2 == pytest.approx(emax * emax, rel=1e-12, abs=1e-300)
        return emax, nclosed, cex

    # exact solutions: stick at rest, open and separating, sliding against its impulse
    for case in ((2.0, 0.5, 0.0, 0.0), (0.0, 0.0, 3e-3, -1e-3), (2.0, -0.8, 0.0, 1e-3)):
        assert e_of(*case)[0] == pytest.approx(0.0, abs=1e-15)
    # sticking but still approaching at 1e-3 m/s (r inside K): e = |w̃| = 1e-3 m/s, one closed
    assert e_of(2.0, 0.0, -1e-3, 0.0)[:2] == (pytest.approx(1e-3, rel=1e-12), 1)
    # the gap term counts as velocity: at rest with SHIFT = 2e-3 m/s, r_n > 0
    assert e_of(1.0, 0.0, 0.0, 0.0, shift=2e-3)[0] == pytest.approx(2e-3, rel=1e-12)
    # force on an open, separating contact at 0.5 m/s with W_nn r_n = 2 m/s: s − w̃ inside K,
    # so e = |w̃| = 0.5 m/s; W_nn r_n = 0.2 m/s instead: s − w̃ in the polar cone, e = |s| = 0.2
    assert e_of(1.0, 0.0, 0.5, 0.0)[0] == pytest.approx(0.5, rel=1e-12)
    assert e_of(1.0, 0.0, 0.5, 0.0, wnn=0.2)[0] == pytest.approx(0.2, rel=1e-12)
    # an open contact that is open adds nothing and is not counted
    assert e_of(0.0, 0.0, 1e-2, 5e-3)[:2] == (0.0, 0)
    # the Coulomb excess of an impulse outside its cone: (|r_t| − μ r_n)/r_n
    assert e_of(2.0, 1.0, 0.0, 0.0)[2] == pytest.approx((1.0 - 0.8) / 2.0, rel=1e-12)


def test_backends_agree_mid_solve():
    """A jostled cluster after 7 sweeps (not converged): both backends' measures agree."""
    sim = grid_cluster(3, spacing=0.031, params=SolverParams(max_iter=7, min_iter=7))
    sim.step()
    n = sim.nc
    k = solve.velocity_residual(sim.v, sim.cint, sim.cflt, n, np.empty(0))
    r = reference.velocity_residual(sim.v, sim.cint, sim.cflt, n)
    assert k[1] > 1e-6                                 # a real residual
    assert k[2] == r[2] > 0
    np.testing.assert_allclose(k[:2], r[:2], rtol=1e-10)
    assert sim.stats[ST_RES] == pytest.approx(np.sqrt(k[0] / k[2]) / (G0 * sim.dt), rel=1e-12)
    assert sim.stats[ST_RES_MAX] == k[1]
    assert sim.stats[ST_COULOMB] <= 1e-12              # NLGS's impulses lie in the cones


@pytest.fixture(scope="module")
def paper():
    return json.loads(resources.files("incore").joinpath("data/paper_box_seed0.json").read_text())


def one_step(sample, **solver):
    run = RunParams(**{"min_iter": 60, "max_iter": 60, "error_tol": 0.0, **solver})
    sim = build_run(sample, run)
    sim.step()
    return sim


def test_open_contacts_change_the_error_not_the_measure(paper):
    """The paper box's first step, and the same answer with every contact repeated as an open
    near-contact 0.5 mm further (what a wider margin catches: r = 0, gap term g/(θh) = 4 m/s):
    the measure is the same to the last bit, while Siconos's normalised error falls to a
    half (its ‖q‖ is swollen by the gap terms). Catches a measure that counts open
    contacts or divides by ‖q‖."""
    from incore.mechanics.layout import GAP, QN, SHIFT
    sim = one_step(paper)
    n = sim.nc
    ci = np.concatenate([sim.cint[:n], sim.cint[:n]])
    cf = np.concatenate([sim.cflt[:n], sim.cflt[:n]])
    extra = slice(n, 2 * n)
    shift = 5e-4 / (sim.params.theta * sim.dt)
    cf[extra, GAP] = 5e-4
    cf[extra, RN] = cf[extra, RT] = 0.0
    cf[extra, QN] += shift - cf[extra, SHIFT]
    cf[extra, SHIFT] = shift
    for mod in BACKENDS.values():
        a = residual(mod, sim.v, sim.cint, sim.cflt, n)
        b = residual(mod, sim.v, ci, cf, 2 * n)
        assert a == b and a[1] > 0
        err_a = mod.natural_map_error(sim.v, sim.cint, sim.cflt, n)
        err_b = mod.natural_map_error(sim.v, ci, cf, 2 * n)
        assert err_b < 0.7 * err_a                     # measured: 0.52×


def replicate(sim, k):
    """k independent copies of sim's last local problem side by side as one problem: bodies
    renumbered copy by copy, contacts in copy order (a block-diagonal W)."""
    from incore.mechanics.layout import A, B
    n, nb = sim.nc, sim.q.shape[0]
    ci = np.concatenate([sim.cint[:n] + np.array([j * nb, j * nb, 0, 0]) for j in range(k)])
    cf = np.concatenate([sim.cflt[:n]] * k)
    return (np.concatenate([sim.v] * k), np.concatenate([sim.invm] * k), ci, cf, k * n)


def test_copies_of_a_packing_have_the_measure_of_one(paper):
    """Nine independent copies of the paper box's first local problem solved as one problem:
    the same 40 sweeps leave each copy as the single box, so Σ e_c² is nine times the single
    box's and the measure is the single box's to the last bit. Catches a measure that sums over
    the contacts instead of averaging over the closed ones. (The box tiled into one wide box,
    tile.py, is another problem: its copies lose the walls between them and rearrange at the
    seams for the first steps, so its measure is larger, as it should be.)"""
    sim = one_step(paper, min_iter=1, max_iter=1)
    one = replicate(sim, 1)
    nine = replicate(sim, 9)
    for v, invm, ci, cf, n in (one, nine):
        for c in range(n):
            cf[c, UN], cf[c, UT] = solve.local_velocity(v, ci, cf, c)
        for _ in range(40):
            solve.sweep(v, invm, ci, cf, n, 1.0)
    r1 = solve.velocity_residual(one[0], one[2], one[3], one[4], np.empty(0))
    r9 = solve.velocity_residual(nine[0], nine[2], nine[3], nine[4], np.empty(0))
    assert r9[2] == 9 * r1[2] and r9[1] == r1[1] > 0
    assert r9[0] == pytest.approx(9 * r1[0], rel=1e-12)
    assert np.sqrt(r9[0] / r9[2]) == pytest.approx(np.sqrt(r1[0] / r1[2]), rel=1e-12)


@pytest.mark.parametrize("backend", ["numba", "reference"])
def test_converged_steps_keep_the_measure_within_res_tol(paper, backend):
    """The paper box's first steps (the wall falling in) with res_tol = 0.02 and no error_tol:
    every step called converged has res ≤ 0.02, checked at every ERROR_EVERY-th sweep
    (without the bound, 'Quad' stops these steps at res 0.08–0.8 after 25–100 sweeps)."""
    rtol = 0.02
    sim = build_run(paper, RunParams(error_tol=0.0, res_tol=rtol, min_iter=1),
                    backend=backend)
    for _ in range(8 if backend == "numba" else 2):
        st = sim.step()
        assert st[ST_CONV] and st[ST_RES] <= rtol
        assert st[ST_ITER] % 5 == 0
