"""The numpy reference backend (`incore.mechanics.reference`) against the numba kernels.

Three levels, as in trackpy's kernel/reference tests:
  * stages: the same contact set from the cell-grid and the all-pairs broad phase, the same
    lever arms, Delassus blocks and NLGS result on the same contact list, the same 2×2 local
    solves (and both satisfy the Signorini–Coulomb conditions);
  * whole steps: trajectories of `Simulation(..., backend=...)` on the two backends;
  * a documented discrepancy of the kernel's local solve at the edge of the Coulomb cone.

Contact order: the kernels sweep the polygon pairs in cell-grid order, the reference in
(lower, higher) pair order (see the reference module docstring); both orders coincide when all
grain centres lie in one grid cell. Trajectories are compared to round-off where the orders
coincide, and at the NLGS tolerance where they do not.
"""
import numpy as np
import pytest

from incore.mechanics import kernels, reference, solve
from incore.mechanics.geometry import make_grains, mass_properties, regular_polygon
from incore.mechanics.layout import (A, B, CNA, CNB, CTA, CTB, FID, GAP, INN, INT, ISM, ISP, ITT, MU, NCF, NX, NY, OPEN, PX, PY,
                           RN, RT, SLIDE, STATUS, STICK, UN, UT, WALL, WNN, WNT, WTT, ST_ITER,
                           ST_CONV, ST_NACT, NSTAT)
from incore.mechanics.system import (MAT_HWALL, MAT_VWALL, Grain, Simulation, SolverParams, Wall)

# kernels.py imports the stages the step calls (detect_contacts, nlgs, ...), so both backends
# answer to the same names; solve_local, which only nlgs calls, is solve.solve_local
BACKENDS = {"numba": kernels, "reference": reference}
LOCAL_SOLVE = {"numba": solve, "reference": reference}
GEOMETRY_COLS = [NX, NY, GAP, PX, PY, MU]


# ----------------------------------------------------------------------------- set-ups
def box_walls(width, height):
    return [Wall("floor", (0.0, 0.0), (0.0, 1.0), MAT_HWALL),
            Wall("lid", (0.0, height), (0.0, -1.0), MAT_HWALL),
            Wall("left", (0.0, 0.0), (1.0, 0.0), MAT_VWALL),
            Wall("right", (width, 0.0), (-1.0, 0.0), MAT_VWALL)]


def grain(verts, x, y, theta):
    m, inertia = mass_properties(verts)
    return Grain(verts, x, y, theta, m, inertia)


def grid_cluster(seed, n=20, cols=5, spacing=0.032, backend="numba", params=SolverParams()):
    """n grains of the paper's mix on a jittered square grid of pitch `spacing` (m) in a box
    that fits it: at 0.030–0.034 m neighbours overlap by up to a few mm or just touch."""
    rng = np.random.default_rng(seed)
    polys, _, _ = make_grains(n, rng)
    grains = [grain(p, (i % cols + 0.5) * spacing + rng.uniform(-2e-3, 2e-3),
                    (i // cols + 0.5) * spacing + rng.uniform(-2e-3, 2e-3),
                    rng.uniform(0.0, 2 * np.pi)) for i, p in enumerate(polys)]
    return Simulation(grains, box_walls(cols * spacing, -(-n // cols) * spacing),
                      backend=backend, params=params)


def settled_pile(seed, n, cols=3, width=0.12, max_steps=10_000):
    """n grains dropped from a loose grid into a box and left to settle until every grain is
    slower than 1 µm/s (numba backend)."""
    rng = np.random.default_rng(seed)
    polys, _, _ = make_grains(n, rng)
    grains = [grain(p, 0.025 + 0.035 * (i % cols) + rng.uniform(-3e-3, 3e-3),
                    0.027 + 0.052 * (i // cols), rng.uniform(0.0, 2 * np.pi))
              for i, p in enumerate(polys)]
    sim = Simulation(grains, box_walls(width, 1.0))
    while sim.steps < max_steps and not (sim.steps > 1000 and sim.grain_speed().max() < 1e-6):
        sim.step()
    assert sim.grain_speed().max() < 1e-6
    return sim


def restart(src, backend, params=SolverParams()):
    """A fresh simulation, at rest, at the positions of `src` (no warm-start memory)."""
    grains = [Grain(src.vbody[src.voff[i]: src.voff[i + 1]], *src.q[i], src.mass[i],
                    src.inertia[i]) for i in range(src.n_grains)]
    return Simulation(grains, src.walls, backend=backend, params=params)


def world_vertices(sim):
    return np.concatenate([sim.world_vertices(i) for i in range(sim.n_grains)])


def detect(mod, sim, capacity=2000):
    """Contacts that backend `mod` finds at sim.q, in the backend's own order."""
    cint = np.zeros((capacity, 4), np.int64)
    cflt = np.zeros((capacity, NCF))
    vworld = np.zeros_like(sim.vbody)
    mod.transform_vertices(sim.q, sim.kind, sim.voff, sim.vbody, vworld)
    n = mod.detect_contacts(sim.q, sim.kind, sim.voff, vworld, sim.radius, sim.wnorm, sim.mat,
                            sim.mutab, sim.params.margin, cint, cflt)
    return n, cint[:min(n, capacity)], cflt[:min(n, capacity)]


def by_feature(cint):
    """The permutation that sorts contacts by (A, B, FID): the order-free form of a set."""
    return np.lexsort((cint[:, FID], cint[:, B], cint[:, A]))


# ----------------------------------------------------------------------------- (a) contacts
CLUSTERS = {
    "overlapping-seed0": lambda: grid_cluster(0, spacing=0.030),
    "overlapping-seed1": lambda: grid_cluster(1, spacing=0.030),
    "touching-seed2": lambda: grid_cluster(2, spacing=0.034),
    "touching-seed3": lambda: grid_cluster(3, spacing=0.034),
    "settled-pile": lambda: settled_pile(4, n=20),
}


@pytest.mark.parametrize("case", CLUSTERS)
def test_grid_and_all_pairs_broad_phase_find_the_same_contacts(case):
    sim = CLUSTERS[case]()
    vw_k, vw_r = np.zeros_like(sim.vbody), np.zeros_like(sim.vbody)
    kernels.transform_vertices(sim.q, sim.kind, sim.voff, sim.vbody, vw_k)
    reference.transform_vertices(sim.q, sim.kind, sim.voff, sim.vbody, vw_r)
    np.testing.assert_allclose(vw_r, vw_k, rtol=0, atol=1e-15)

    nk, ck, fk = detect(kernels, sim)
    nr, cr, fr = detect(reference, sim)
    assert nk == nr
    # the case is not trivial: grain pairs, wall contacts, overlaps and open gaps
    walls = sim.kind[ck[:, A]] == WALL
    assert nk >= 10 and walls.any() and not walls.all()
    assert (fk[:, GAP] < 0).any() and (fk[:, GAP] > -sim.params.slop).any()
    ok, orf = by_feature(ck), by_feature(cr)
    np.testing.assert_array_equal(cr[orf], ck[ok])   # same pairs, normal sense, features, OPEN
    np.testing.assert_allclose(fr[orf][:, GEOMETRY_COLS], fk[ok][:, GEOMETRY_COLS],
                               rtol=0, atol=1e-12)


def test_face_to_face_squares_clip_to_the_overlap():
    """Analytic case: square B (side 2 cm) 0.4 mm above square A, shifted right by 1 cm. Both
    backends: two points on A's top face at the ends of the overlap [x0, x0 + 1 cm]."""
    sq = regular_polygon(4, 0.02 * np.sqrt(2), np.pi / 4)        # axis-aligned, side 0.02
    sim = Simulation([grain(sq, 0.05, 0.05, 0.0), grain(sq, 0.06, 0.0704, 0.0)], [])
    for mod in BACKENDS.values():
        n, ci, cf = detect(mod, sim)
        assert n == 2
        ci, cf = ci[by_feature(ci)], cf[by_feature(ci)]
        np.testing.assert_array_equal(ci[:, [A, B]], [[0, 1], [0, 1]])
        np.testing.assert_allclose(cf[:, [NX, NY]], [[0, 1], [0, 1]], atol=1e-12)
        np.testing.assert_allclose(cf[:, GAP], 4e-4, atol=1e-12)
        np.testing.assert_allclose(np.sort(cf[:, PX]), [0.05, 0.06], atol=1e-12)
        np.testing.assert_allclose(cf[:, PY], 0.0602, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_detect_contacts_counts_past_capacity(backend):
    sim = grid_cluster(0, spacing=0.030)
    n_all, _, _ = detect(BACKENDS[backend], sim)
    n, _, _ = detect(BACKENDS[backend], sim, capacity=5)
    assert n == n_all > 5


@pytest.mark.parametrize("backend", BACKENDS)
def test_step_past_capacity_returns_minus_n_and_advances_nothing(backend):
    sim = grid_cluster(0, spacing=0.030, backend=backend)     # at rest: q_m = q
    n_all, _, _ = detect(kernels, sim)
    before = [a.copy() for a in (sim.q, sim.v, sim.par, sim.wkeys, sim.wr, sim.wcount)]
    nc = sim._step(sim.q, sim.v, sim.invm, sim.fext, sim.kind, sim.mat, sim.voff, sim.vbody,
                   sim.radius, sim.wnorm, sim.mutab, sim.par, sim.qm, sim.vworld,
                   sim.cint[:3], sim.cflt[:3], sim.wkeys, sim.wr, sim.wcount, sim.react,
                   sim.stats)
    assert nc == -n_all
    for a, b in zip(before, (sim.q, sim.v, sim.par, sim.wkeys, sim.wr, sim.wcount)):
        np.testing.assert_array_equal(a, b)


def test_local_problem_and_nlgs_agree_on_the_same_contact_list():
    """Given the same contacts in the same order, the stages after detection agree to
    round-off: lever arms, W blocks, the free velocity, and NLGS's impulses and statistics."""
    sim = grid_cluster(1, spacing=0.031)
    p = sim.params
    n, ci0, cf0 = detect(kernels, sim)
    out = {}
    for name, mod in BACKENDS.items():
        ci, cf, v = ci0.copy(), cf0.copy(), sim.v.copy()
        stats = np.zeros(NSTAT)
        mod.build_local_problem(sim.q, sim.invm, ci, cf, n)
        mod.free_velocity(v, sim.invm, sim.fext, p.dt, -1, 0.0)
        mod.free_local_velocity(v, ci, cf, n, p.dt, p.theta, p.beta, p.slop)
        mod.warm_start(v, sim.invm, ci, cf, n, sim.wkeys, sim.wr, 0)
        mod.nlgs(v, sim.invm, ci, cf, n, p.tol, p.min_iter, p.max_iter, p.error_tol,
                 p.res_tol * 9.81 * p.dt, p.relax, stats)
        out[name] = ci, cf, v, stats
    (ck, fk, vk, sk), (cr, fr, vr, sr) = out["numba"], out["reference"]
    scale = np.abs(fk[:, [WNN, WNT, WTT]]).max()
    np.testing.assert_allclose(fr[:, [CNA, CTA, CNB, CTB]], fk[:, [CNA, CTA, CNB, CTB]],
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(fr[:, [WNN, WNT, WTT]], fk[:, [WNN, WNT, WTT]],
                               rtol=0, atol=1e-13 * scale)
    # the inverses the kernels' local solve multiplies by: W⁻¹ and 1/(W_nn ∓ μ W_nt), in both
    # backends (catches a wrong entry or sign: the kernels would solve another local problem)
    for f in (fk, fr):
        w = np.stack([f[:, [WNN, WNT]], f[:, [WNT, WTT]]], axis=1)
        winv = np.stack([f[:, [INN, INT]], f[:, [INT, ITT]]], axis=1)
        assert (f[:, INN] > 0).all()
        np.testing.assert_allclose(w @ winv, np.broadcast_to(np.eye(2), w.shape), atol=1e-9)
        for col, s in ((ISP, 1.0), (ISM, -1.0)):
            np.testing.assert_allclose(f[:, col] * (f[:, WNN] - s * f[:, MU] * f[:, WNT]), 1.0,
                                       rtol=1e-12)
    np.testing.assert_allclose(fr[:, [INN, INT, ITT, ISP, ISM]], fk[:, [INN, INT, ITT, ISP, ISM]],
                               rtol=1e-12)
    assert sk[ST_CONV] == 1.0 and sk[ST_ITER] > 10
    np.testing.assert_array_equal(sr[[ST_ITER, ST_CONV, ST_NACT]], sk[[ST_ITER, ST_CONV, ST_NACT]])
    np.testing.assert_allclose(sr, sk, rtol=1e-8)
    np.testing.assert_array_equal(cr[:, STATUS], ck[:, STATUS])
    r_scale = np.abs(fk[:, RN]).max()
    np.testing.assert_allclose(fr[:, [RN, RT]], fk[:, [RN, RT]], rtol=0, atol=1e-9 * r_scale)
    np.testing.assert_allclose(fr[:, [UN, UT]], fk[:, [UN, UT]], rtol=0,
                               atol=1e-9 * np.abs(fk[:, [UN, UT]]).max())
    np.testing.assert_allclose(vr, vk, rtol=0, atol=1e-9 * np.abs(vk).max())


# ----------------------------------------------------------------------------- (b) local solve
def random_local_problems(n, seed):
    """n problems (W_nn, W_nt, W_tt, μ, b_n, b_t): W = L Lᵀ + ε I symmetric positive definite
    with condition numbers up to ~10³, μ uniform in [0, 1], b normal (half of them open)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        low = rng.normal(size=(2, 2)) * np.exp(rng.uniform(-2, 2, size=(2, 1)))
        w = low @ low.T + 1e-3 * np.trace(low @ low.T) * np.eye(2)
        out.append((w[0, 0], w[0, 1], w[1, 1], rng.uniform(0.0, 1.0), *rng.normal(size=2)))
    return out


def check_signorini_coulomb(wnn, wnt, wtt, mu, bn, bt, rn, rt, status):
    un = wnn * rn + wnt * rt + bn
    ut = wnt * rn + wtt * rt + bt
    tol = 1e-12 * (abs(bn) + abs(bt) + (abs(wnn) + abs(wnt) + abs(wtt)) * (abs(rn) + abs(rt)))
    assert rn >= 0.0
    assert abs(rt) <= mu * rn * (1 + 1e-12)
    assert un >= -tol and abs(rn * un) <= tol * rn               # 0 ≤ r_n ⊥ u_n ≥ 0
    if status == OPEN:
        assert rn == 0.0 and rt == 0.0 and bn >= 0.0
    elif status == STICK:
        assert abs(un) <= tol and abs(ut) <= tol
    else:                                                         # r_t = −μ r_n sign(u_t)
        assert status == SLIDE and rn > 0
        assert abs(abs(rt) - mu * rn) <= 1e-12 * rn
        assert rt * ut <= tol * abs(rt)


def test_local_solves_agree():
    seen = set()
    for prob in random_local_problems(2000, seed=7):
        rk = solve.solve_local(*prob)
        rr = reference.solve_local(*prob)
        assert rr[2] == rk[2], prob
        np.testing.assert_allclose(rr[:2], rk[:2], rtol=1e-12, atol=1e-300, err_msg=str(prob))
        seen.add("open" if rk[2] == OPEN else "stick" if rk[2] == STICK else
                 "slide+" if rk[1] < 0 else "slide-")
    # slide− is the case where the kernel tries slide− first and the reference slide+ first
    assert seen == {"open", "stick", "slide+", "slide-"}


@pytest.mark.parametrize("backend", BACKENDS)
def test_local_solve_satisfies_signorini_coulomb(backend):
    for prob in random_local_problems(2000, seed=8):
        check_signorini_coulomb(*prob, *LOCAL_SOLVE[backend].solve_local(*prob))


@pytest.mark.parametrize("backend", BACKENDS)
def test_local_solve_on_the_cone_edge(backend):
    """Problems built so that r = (r_n, ∓μ r_n) on the cone edge solves them with u = 0
    (b = −W r, and b_n < 0 so that the open solution does not): stick and slide coincide there,
    and the returned impulse must satisfy the contact laws."""
    rng = np.random.default_rng(11)
    n = 0
    for wnn, wnt, wtt, mu, _, _ in random_local_problems(400, seed=12):
        rn_edge = rng.uniform(0.1, 2.0)
        rt_edge = rng.choice([-1.0, 1.0]) * mu * rn_edge
        bn = -(wnn * rn_edge + wnt * rt_edge)
        bt = -(wnt * rn_edge + wtt * rt_edge)
        if bn < 0:
            n += 1
            check_signorini_coulomb(wnn, wnt, wtt, mu, bn, bt,
                                    *LOCAL_SOLVE[backend].solve_local(wnn, wnt, wtt, mu, bn, bt))
    assert n > 300


# ----------------------------------------------------------------------------- (c) trajectories
def run_both(make, steps, record):
    """Run `make(backend)` on both backends for `steps` steps; record(sim) after every step."""
    out = {}
    for name in BACKENDS:
        sim = make(name)
        out[name] = []
        for _ in range(steps):
            sim.step()
            out[name].append(record(sim))
    return out


def test_square_dropped_on_a_floor_same_trajectory():
    """A 2 cm square released 2 mm above the floor, tilted by 0.3 rad: it lands on a corner,
    rocks down onto a face and comes to rest. Walls are swept after polygon pairs and a wall's
    two points closest first by both backends, so the orders agree and so must the numbers."""
    side = 0.02
    sq = regular_polygon(4, side * np.sqrt(2), np.pi / 4)
    y0 = 0.5 * side * np.sqrt(2) * np.cos(np.pi / 4 - 0.3) + 2e-3

    def make(backend):
        return Simulation([grain(sq, 0.1, y0, 0.3)], [Wall("floor", (0, 0), (0, 1), MAT_HWALL)],
                          backend=backend)

    runs = run_both(make, 400, lambda s: (s.q[0].copy(), s.v[0].copy(), s.stats[ST_ITER]))
    qk, vk, ik = (np.array(x) for x in zip(*runs["numba"]))
    qr, vr, ir = (np.array(x) for x in zip(*runs["reference"]))
    np.testing.assert_allclose(qr[:, :2], qk[:, :2], rtol=0, atol=1e-9)          # m
    np.testing.assert_allclose(qr[:, 2] * side, qk[:, 2] * side, rtol=0, atol=1e-9)
    np.testing.assert_allclose(vr, vk, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(ir, ik)
    # and it did what a square does: at rest on a face, half a side above the floor
    assert abs(np.sin(2 * qk[-1, 2])) < 1e-6 and abs(qk[-1, 1] - side / 2) < 1e-5
    assert np.abs(vk[-1]).max() < 1e-6


def test_three_grains_in_one_grid_cell_same_trajectory():
    """Two small grains on the floor and a large one dropped on them, in a box 5.6 cm wide: all
    centres stay within one cell of the kernel's grid (2 r_max + margin), where the kernel visits
    the pairs in (lower, higher) order like the reference. Same order, same numbers."""
    rng = np.random.default_rng(0)
    polys, d, _ = make_grains(3, rng, diameters=(0.025, 0.05), fractions=(2 / 3, 1 / 3))
    small, large = [polys[i] for i in np.flatnonzero(d < 0.03)], polys[int(np.argmax(d))]
    placed = [(small[0], 0.016, 0.014), (small[1], 0.040, 0.014), (large, 0.028, 0.045)]
    angles = rng.uniform(0, 2 * np.pi, 3)

    def make(backend):
        return Simulation([grain(p, x, y, a) for (p, x, y), a in zip(placed, angles)],
                          box_walls(0.056, 0.3), backend=backend)

    def record(sim):
        centres = sim.qm[:sim.n_grains, :2]         # where this step detected its contacts
        cell = 2 * sim.radius.max() + sim.params.margin
        assert np.all(centres.max(axis=0) - centres.min(axis=0) < cell)
        return (world_vertices(sim), sim.cint[:sim.nc].copy(), sim.stats[ST_ITER])

    runs = run_both(make, 600, record)
    for (xk, ck, ik), (xr, cr, ir) in zip(runs["numba"], runs["reference"]):
        np.testing.assert_array_equal(cr, ck)          # same contacts in the same order
        np.testing.assert_allclose(xr, xk, rtol=0, atol=1e-9)
        assert ir == ik
    met = np.concatenate([c for _, c, _ in runs["numba"]])
    assert (met[:, A] < 3).any() and (met[:, A] >= 3).any()   # grain pairs and walls were met


@pytest.mark.slow
def test_settled_pile_same_state_to_the_solver_tolerance():
    """A settled pile of 12 grains spans several grid cells, so the two backends sweep the
    contacts in different orders. Gauss–Seidel then converges to solutions that differ by the
    NLGS tolerance (both satisfy the contact laws to it). Measured over 200 steps from rest
    (no warm start): at the default tol = 1.7e-4 the vertices differ by ~3e-8 m while the pile
    creeps by ~2e-7 m on either backend; the difference scales with tol (~1e-10 m at 1e-6,
    ~1e-12 m at 1e-8). So at tol = 1e-8 both must agree to 1e-9 m, far below the slop (5e-7 m)
    and any length that matters to a grain of 2.5 cm."""
    src = settled_pile(0, n=12)
    # under the slop 5e-7 m this was measured with: with slop 0 (the run default) the β
    # correction of round-off overlaps moves the pile by a few nm over 200 steps (3.4e-9 m)
    params = SolverParams(tol=1e-8, max_iter=100_000, slop=5.0e-7)
    weight = src.mass[:src.n_grains].sum() * 9.81

    def record(sim):
        return world_vertices(sim), sim.cint[:sim.nc].copy(), sim.wall_force("floor")[1]

    runs = run_both(lambda backend: restart(src, backend, params), 200, record)
    for (xk, ck, _), (xr, cr, _) in zip(runs["numba"], runs["reference"]):
        np.testing.assert_array_equal(cr[by_feature(cr), :3], ck[by_feature(ck), :3])
        np.testing.assert_allclose(xr, xk, rtol=0, atol=1e-9)
    # the premise: the same contacts, swept in different orders
    assert len(ck) > 20 and not np.array_equal(cr[:, :3], ck[:, :3])
    # the pile stays at rest: it creeps by 1.08e-9 m over the 200 steps on either backend and at
    # any tol from 1e-8 to 1e-10 (the pile settled since 9f8b5f8; under 1e-9 on the one before),
    # while the backends agree to 2e-12 m: the relaxation of its settling overlaps, not the solver
    assert np.abs(xk - world_vertices(src)).max() < 5e-9
    for name in BACKENDS:   # frictionless side walls: the floor carries the whole weight
        floor = np.mean([f for _, _, f in runs[name][-100:]])
        assert abs(floor + weight) < 1e-6 * weight


def test_corner_facing_corner_gets_the_true_distance():
    """Analytic case (the ghost contact): 1 cm squares, B up and right of A by 0.5 mm in x and
    0.3 mm in y beyond A's corner. SAT's largest separation is 0.5 mm, on A's right face, but B's
    left face lies wholly above that face's extent: the closest points are the two corners,
    0.583 mm apart. Both backends: one point, gap √(0.5² + 0.3²) mm, normal along the diagonal,
    midway between the corners. Regression: clipping extrapolated the incident edge to the face's
    end and reported a point at 0.5 mm with the x normal (a false constraint on sliding past)."""
    sq = regular_polygon(4, 0.01 * np.sqrt(2), np.pi / 4)        # axis-aligned, side 0.01
    gx, gy = 5e-4, 3e-4
    sim = Simulation([grain(sq, 0.05, 0.05, 0.0), grain(sq, 0.06 + gx, 0.06 + gy, 0.0)], [])
    d = np.hypot(gx, gy)
    for mod in BACKENDS.values():
        n, ci, cf = detect(mod, sim)
        assert n == 1
        np.testing.assert_allclose(cf[0, GAP], d, rtol=0, atol=1e-12)
        np.testing.assert_allclose(cf[0, [NX, NY]], [gx / d, gy / d], rtol=0, atol=1e-9)
        np.testing.assert_allclose(cf[0, [PX, PY]], [0.055 + gx / 2, 0.055 + gy / 2], atol=1e-12)
    # beyond the margin (1 mm), corners facing each other give no contact at all
    far = Simulation([grain(sq, 0.05, 0.05, 0.0), grain(sq, 0.06 + 8e-4, 0.06 + 7e-4, 0.0)], [])
    assert all(detect(mod, far)[0] == 0 for mod in BACKENDS.values())


def test_a_corner_on_a_face_keeps_its_feature_id_when_it_turns():
    """A diamond (a square turned 45°) standing on a square's top face with its corner 0.2 mm
    above it, turned by −1 and +1 mrad: its incident edge flips from one side of the corner to
    the other, and the contact keeps its id (ref edge·8 + the corner's vertex), so the warm start
    finds last step's impulse. Regression: FIDs keyed by the incident edge changed here."""
    sq = regular_polygon(4, 0.01 * np.sqrt(2), np.pi / 4)        # axis-aligned, side 0.01
    diamond = regular_polygon(4, 0.01 * np.sqrt(2), 0.0)         # a corner pointing down
    ids = []
    for turn in (-1e-3, 1e-3):
        sim = Simulation([grain(sq, 0.05, 0.05, 0.0),
                          grain(diamond, 0.05, 0.055 + 2e-4 + 0.01 / np.sqrt(2), turn)], [])
        for mod in BACKENDS.values():
            n, ci, cf = detect(mod, sim)
            assert n == 1 and cf[0, GAP] > 0
            ids.append(tuple(ci[0, [A, B, FID]]))
    assert len(set(ids)) == 1, ids
