"""Anderson-accelerated NLGS (incore/mechanics/accel.py): the kernel against its numpy reference,
the requested error reached in fewer sweeps than plain NLGS, impulses in the Coulomb cone, and
the analytic and at-rest cases of test_physics under the accelerated solver."""

import numpy as np
import pytest

from clitools import vibro_main

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.mechanics import accel, detect, kernels, layout as L, reference_accel, solve
from incore.mechanics.layout import SLIDE, STICK
from incore.mechanics.system import FIXED, SolverParams

from test_physics import G, block_on_incline

AA = dict(anderson=5, min_iter=1, error_tol=2e-5)      # the settings measured in the README


@pytest.fixture(scope="module")
def jammed_problem(paper_sample):
    """The local problem of the packaged box 300 steps into a 5 Hz run (jammed, warm started),
    as the flat arrays nlgs receives: (invm, cint, cflt, v, nc)."""
    sim = build_run(paper_sample, RunParams())
    for _ in range(300):
        sim.step()
    p = sim.par
    h, th = p[L.P_H], p[L.P_THETA]
    qm, vworld, cint, cflt, v = sim.qm, sim.vworld, sim.cint, sim.cflt, sim.v.copy()
    kernels.predict_positions(sim.q, v, h, th, qm)
    detect.transform_vertices(qm, sim.kind, sim.voff, sim.vbody, vworld)
    nc = detect.detect_contacts(qm, sim.kind, sim.voff, vworld, sim.radius, sim.wnorm, sim.mat,
                                sim.mutab, p[L.P_MARGIN], cint, cflt)
    solve.build_local_problem(qm, sim.invm, cint, cflt, nc)
    fd = -kernels.drive_force(p[L.P_T] + th * h, p[L.P_FMEAN], p[L.P_FAMP], p[L.P_OMEGA])
    kernels.free_velocity(v, sim.invm, sim.fext, h, int(p[L.P_DRIVEN]), fd)
    solve.free_local_velocity(v, cint, cflt, nc, h, th, p[L.P_BETA], p[L.P_SLOP])
    solve.warm_start(v, sim.invm, cint, cflt, nc, sim.wkeys, sim.wr, sim.wcount[0])
    return sim.invm, cint[:nc].copy(), cflt[:nc].copy(), v, nc


def solve_copy(problem, fn, *args):
    invm, cint, cflt, v, nc = problem
    cint, cflt, v = cint.copy(), cflt.copy(), v.copy()
    stats = np.zeros(L.NSTAT)
    conv = fn(v, invm, cint, cflt, nc, *args, stats)
    return cint, cflt, v, stats, conv


@pytest.mark.parametrize("sweeps", [1, 2, 7, 40])
def test_kernel_is_its_numpy_reference(jammed_problem, sweeps):
    """The same iterates (extrapolations, restarts) from the kernel on body velocities and from
    the reference on the assembled W, to round-off."""
    args = (1e-300, sweeps, sweeps, 0.0, 0.0, 1.0, 4)
    _, cf1, v1, st1, _ = solve_copy(jammed_problem, accel.anderson_nlgs, *args)
    _, cf2, v2, st2, _ = solve_copy(jammed_problem, reference_accel.anderson_nlgs, *args)
    r1, r2 = cf1[:, [L.RN, L.RT]], cf2[:, [L.RN, L.RT]]
    assert st1[L.ST_ITER] == st2[L.ST_ITER] == sweeps
    assert np.abs(r1 - r2).max() <= 1e-9 * np.abs(r1).max()
    assert np.abs(v1 - v2).max() <= 1e-9 * np.abs(v1).max()
    assert np.allclose(cf1[:, [L.UN, L.UT]], cf2[:, [L.UN, L.UT]], rtol=0, atol=1e-9)


@pytest.mark.parametrize("depth", [1, 3, 5])
def test_reaches_the_requested_error_in_fewer_sweeps_inside_the_cones(jammed_problem, depth):
    etol = 1e-6
    _, cf, v, st, conv = solve_copy(jammed_problem, accel.anderson_nlgs, 1.666e-4, 1, 2000,
                                    etol, 0.0, 1.0, depth)
    invm, cint, _, _, nc = jammed_problem
    err = solve.natural_map_error(v, cint, cf, nc)
    assert conv and err <= etol
    rn, rt, mu = cf[:, L.RN], cf[:, L.RT], cf[:, L.MU]
    assert (rn >= 0).all() and (np.abs(rt) <= mu * rn * (1 + 1e-12)).all()
    # v carries the impulses: v − M⁻¹Hᵀ r is the same free velocity for both solvers
    _, cf0, v0, st0, conv0 = solve_copy(jammed_problem, solve.nlgs, 1.666e-4, 1, 5000, etol, 0.0, 1.0)
    assert conv0 and solve.natural_map_error(v0, cint, cf0, nc) <= etol
    assert st[L.ST_ITER] * 2 <= st0[L.ST_ITER]       # measured: 4–6× fewer
    # both answers solve the same problem: each contact's law holds to a few µm/s (the size-free
    # measure), and the wall forces agree. Not to the error's precision: a jammed network is
    # hyperstatic and its impulses are not unique; two answers with residual velocities of 2e-6
    # and 4e-6 m/s put 0.16-0.39 % apart on the walls (measured, depths 1-5). Catches a solver
    # that answers another problem (a wrong free velocity or W moves the walls' forces by O(1)).
    assert solve.residual_rms(v, cint, cf, nc) < 1e-5 and solve.residual_rms(v0, cint, cf0, nc) < 1e-5
    react, react0 = np.zeros((len(invm), 2)), np.zeros((len(invm), 2))
    solve.contact_reactions(cint, cf, nc, react)
    solve.contact_reactions(cint, cf0, nc, react0)
    walls = slice(int((invm[:, 2] > 0).sum()), None)
    assert np.abs(react[walls] - react0[walls]).max() <= 1e-2 * np.abs(react0).max()


def test_reference_backend_stops_on_the_error(jammed_problem):
    """The reference on W reaches the requested error by its own measure, and the kernel's
    error of that answer agrees."""
    _, cf, v, st, conv = solve_copy(jammed_problem, reference_accel.anderson_nlgs, 1.666e-4, 1,
                                    500, 1e-5, 0.0, 1.0, 5)
    invm, cint, _, _, nc = jammed_problem
    assert conv and st[L.ST_ITER] % L.ERROR_EVERY == 0
    assert solve.natural_map_error(v, cint, cf, nc) <= 1e-5


def accelerated(sim):
    """The simulation switched to the accelerated solver (AA), as Simulation(params=...) does."""
    p = SolverParams(**AA)
    sim.par[L.P_ANDERSON], sim.par[L.P_MINIT], sim.par[L.P_ETOL] = p.anderson, p.min_iter, p.error_tol
    return sim


@pytest.mark.parametrize("backend", ["numba", "reference"])
def test_block_on_incline_sticks_and_slides_as_coulomb_says(backend):
    alpha = np.arctan(0.3)
    sim = accelerated(block_on_incline(alpha, 0.4, backend))
    steps = 2000 if backend == "numba" else 400      # 0.5 s, 0.1 s (the reference is slow)
    start = sim.q[0, :2].copy()
    for _ in range(steps):
        sim.step()
    assert np.linalg.norm(sim.q[0, :2] - start) < 1e-9
    assert (sim.contacts()["status"] == STICK).all()
    alpha, mu = np.arctan(0.9), 0.4
    sim = accelerated(block_on_incline(alpha, mu, backend))
    down = np.array([-np.cos(alpha), -np.sin(alpha)])
    t, s = [], []
    for _ in range(steps):
        sim.step()
        t.append(sim.t)
        s.append(sim.q[0, :2] @ down)
    a = np.polyfit(np.array(t), np.array(s), 2)[0] * 2
    assert a == pytest.approx(G * (np.sin(alpha) - mu * np.cos(alpha)), rel=0.01)
    c = sim.contacts()
    assert (c["status"] == SLIDE).all()
    assert np.allclose(np.abs(c["rt"]), mu * c["rn"], rtol=1e-9)


def test_settled_pile_stays_at_rest(paper_sample):
    sim = build_run(paper_sample, RunParams(fmax=0.0, slop=paper_sample["solver"]["slop"], **AA))
    sim.set_wall_control("right", 0, FIXED)
    start = sim.q[: sim.n_grains].copy()
    weight = sim.mass[: sim.n_grains].sum() * G
    vmax, sweeps = 0.0, []
    for _ in range(2000):                     # 0.5 s
        st = sim.step()
        vmax = max(vmax, sim.grain_speed().max())
        sweeps.append(st[L.ST_ITER])
        assert st[L.ST_CONV] == 1.0 and st[L.ST_ERROR] <= AA["error_tol"]
    assert vmax < 1e-4
    assert np.abs(sim.q[: sim.n_grains, :2] - start[:, :2]).max() < 1e-5
    assert -sim.wall_force("floor")[1] == pytest.approx(weight, rel=0.01)
    assert np.mean(sweeps) < 100              # plain NLGS: ≥ 200 (min_iter)


def test_bad_depth_is_refused_in_one_line(tmp_path):
    res = vibro_main("run", "--anderson", "21", "--duration", "0.01", "--out", tmp_path / "r")
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "anderson" in res.stderr
    assert not (tmp_path / "r").exists()
