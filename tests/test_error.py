"""The natural-map error of a step's local problem (solve.natural_map_error): analytic cases, the
two backends against each other, and NLGS's error tolerance kept at every converged step.

Siconos's fc2d error (fc2d_compute_error): with w = W r + q and the modified velocity
w̃ = (w_n + μ|w_t|, w_t), error = ‖r − proj_K(r − w̃)‖ / (‖q‖ + 1), K the Coulomb cones.
"""
import numpy as np
import pytest

from incore.mechanics import kernels, reference, solve
from incore.mechanics.layout import (CNA, CNB, CTA, CTB, MU, NCF, NX, NY, QN, QT, RN, RT, SHIFT)
from incore.mechanics.system import SolverParams

from test_reference import detect, grid_cluster, restart, settled_pile

BACKENDS = {"numba": solve, "reference": reference}


def one_contact(rn, rt, un, ut, mu=0.4, shift=0.0, qn=0.0, qt=0.0):
    """A floor contact (wall A = body 1, grain B = body 0, normal +y, lever arms 0) whose grain
    moves at (ut·t + un·n): the local velocity is (un, ut) whatever W is."""
    cint = np.array([[1, 0, 0, 0]], np.int64)
    cflt = np.zeros((1, NCF))
    cflt[0, [NX, NY, MU, RN, RT, SHIFT, QN, QT]] = (0.0, 1.0, mu, rn, rt, shift, qn, qt)
    cflt[0, [CNA, CTA, CNB, CTB]] = 0.0
    v = np.zeros((2, 3))
    v[0, :2] = (-ut, un)          # t = (−n_y, n_x) = (−1, 0)
    return v, cint, cflt


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("rn, rt, un, ut", [
    (2.0, 0.5, 0.0, 0.0),        # stick, strictly inside the cone, at rest
    (0.0, 0.0, 3e-3, -1e-3),     # open: no impulse, separating
    (2.0, -0.8, 0.0, 1e-3),      # sliding at +u_t with r_t = −μ r_n
])
def test_exact_solutions_have_zero_error(backend, rn, rt, un, ut):
    v, cint, cflt = one_contact(rn, rt, un, ut)
    assert BACKENDS[backend].natural_map_error(v, cint, cflt, 1) == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("backend", BACKENDS)
def test_error_of_violations_by_hand(backend):
    mod = BACKENDS[backend]
    # sticking but still approaching at 1e-3 m/s: r inside K, so proj(r − w̃) = r − w̃ → |w̃| = 1e-3
    v, cint, cflt = one_contact(2.0, 0.0, -1e-3, 0.0, qn=3.0, qt=4.0)
    assert mod.natural_map_error(v, cint, cflt, 1) == pytest.approx(1e-3 / 6.0, rel=1e-12)
    # an impulse on a separating contact (r_n = 1, w_n = 0.5): x = (0.5, 0) inside K → 0.5
    v, cint, cflt = one_contact(1.0, 0.0, 0.5, 0.0)
    assert mod.natural_map_error(v, cint, cflt, 1) == pytest.approx(0.5, rel=1e-12)
    # r outside the cone (r_t = μ r_n + 1) at rest: x = r, projected on the edge
    mu, rn = 0.4, 2.0
    v, cint, cflt = one_contact(rn, mu * rn + 1.0, 0.0, 0.0, mu=mu)
    pn = (mu * (mu * rn + 1.0) + rn) / (1 + mu ** 2)
    want = np.hypot(rn - pn, mu * rn + 1.0 - mu * pn)
    assert mod.natural_map_error(v, cint, cflt, 1) == pytest.approx(want, rel=1e-12)
    # the gap term counts as velocity: a contact at rest, r_n > 0, with SHIFT = 2e-3
    v, cint, cflt = one_contact(1.0, 0.0, 0.0, 0.0, shift=2e-3)
    assert mod.natural_map_error(v, cint, cflt, 1) == pytest.approx(2e-3, rel=1e-12)


def test_backends_agree_on_a_packing_mid_solve():
    """The same partially converged state of a jostled cluster: both error functions agree."""
    sim = grid_cluster(3, spacing=0.031, params=SolverParams(max_iter=7, min_iter=7))
    p = sim.params
    n, ci, cf = detect(kernels, sim)
    v = sim.v.copy()
    kernels.build_local_problem(sim.q, sim.invm, ci, cf, n)
    kernels.free_velocity(v, sim.invm, sim.fext, p.dt, -1, 0.0)
    solve.free_local_velocity(v, ci, cf, n, p.dt, p.theta, p.beta, p.slop)
    fr = cf.copy()
    reference.free_local_velocity(v, ci, fr, n, p.dt, p.theta, p.beta, p.slop)
    np.testing.assert_allclose(fr[:n, [SHIFT, QN, QT]], cf[:n, [SHIFT, QN, QT]], rtol=1e-12, atol=1e-15)
    stats = np.zeros(sim.stats.shape)
    solve.nlgs(v, sim.invm, ci, cf, n, p.tol, 7, 7, 0.0, 0.0, 1.0, stats)
    ek = solve.natural_map_error(v, ci, cf, n)
    er = reference.natural_map_error(v, ci, cf, n)
    assert ek > 1e-8                                  # not converged after 7 sweeps: a real test
    assert er == pytest.approx(ek, rel=1e-10)


def test_error_is_what_the_step_reports_and_falls_with_more_sweeps():
    """stats[ST_ERROR] is the error of the step's final (v, r); cold-started from a settled pile
    (no warm start), 300 sweeps leave a far smaller error than 3."""
    from incore.mechanics.layout import ST_ERROR
    pile = settled_pile(2, 9, max_steps=3000)
    errs = {}
    for sweeps in (3, 300):
        sim = restart(pile, "numba", SolverParams(tol=1e-300, min_iter=sweeps, max_iter=sweeps))
        sim.step()
        errs[sweeps] = sim.stats[ST_ERROR]
        assert solve.natural_map_error(sim.v, sim.cint, sim.cflt, sim.nc) == errs[sweeps]
    assert errs[300] < 0.1 * errs[3]


@pytest.mark.parametrize("backend", ["numba", "reference"])
def test_converged_steps_keep_the_error_tolerance(backend):
    """With error_tol set, every step NLGS calls converged has error ≤ error_tol."""
    from incore.mechanics.layout import ST_CONV, ST_ERROR, ST_ITER
    etol = 1e-7
    sim = grid_cluster(5, spacing=0.031, backend=backend,
                       params=SolverParams(error_tol=etol, min_iter=1, max_iter=3000))
    seen = 0
    for _ in range(30 if backend == "numba" else 6):
        st = sim.step()
        if st[ST_CONV]:
            seen += 1
            assert st[ST_ERROR] <= etol
            assert st[ST_ITER] % 5 == 0               # checked at every 5th sweep
    assert seen > 0
