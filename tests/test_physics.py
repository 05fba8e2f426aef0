"""Physics validation of the solver: analytic cases, invariants, reproducibility.

Each test that runs small systems runs on both backends (numba kernels and the numpy
reference)."""
import numpy as np
import pytest

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.mechanics.geometry import irregular_polygon, centred, mass_properties, regular_polygon
from incore.mechanics.layout import SLIDE, STICK
from incore.mechanics.system import (FIXED, MAT_HWALL, Friction, Grain, Simulation, SolverParams, Wall)

G = 9.81
BACKENDS = ["numba", pytest.param("reference", marks=pytest.mark.slow)]   # numpy: 15-35 s a case


def block_on_incline(alpha, mu, backend, side=0.04):
    """A square block resting face-down on a floor tilted by alpha (rad), released at rest."""
    sq = regular_polygon(4, side * np.sqrt(2), phase=np.pi / 4)   # axis-aligned square
    m, inertia = mass_properties(sq, 2700.0)
    n = np.array([-np.sin(alpha), np.cos(alpha)])                  # floor's inward normal
    pos = 0.5 * side * n
    grain = Grain(sq, pos[0], pos[1], alpha, m, inertia)
    floor = Wall("floor", (0.0, 0.0), tuple(n), MAT_HWALL)
    return Simulation([grain], [floor], gravity=(0.0, -G), friction=Friction(grain_hwall=mu),
                      backend=backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_block_sticks_below_friction_angle(backend):
    alpha = np.arctan(0.3)                     # tan α = 0.3 < μ = 0.4
    sim = block_on_incline(alpha, 0.4, backend)
    start = sim.q[0, :2].copy()
    for _ in range(4000):                      # 1 s
        sim.step()
    assert np.linalg.norm(sim.q[0, :2] - start) < 1e-9
    c = sim.contacts()
    assert (c["status"] == STICK).all()
    assert np.all(np.abs(c["rt"]) <= 0.4 * c["rn"])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("tan_alpha", [0.6, 0.9])
def test_block_slides_with_coulomb_acceleration(backend, tan_alpha):
    alpha, mu = np.arctan(tan_alpha), 0.4
    sim = block_on_incline(alpha, mu, backend)
    down = np.array([-np.cos(alpha), -np.sin(alpha)])   # down the slope
    t, s = [], []
    for _ in range(2000):                               # 0.5 s
        sim.step()
        t.append(sim.t)
        s.append(sim.q[0, :2] @ down)
    a = np.polyfit(np.array(t), np.array(s), 2)[0] * 2
    expected = G * (np.sin(alpha) - mu * np.cos(alpha))
    assert a == pytest.approx(expected, rel=0.01)
    assert abs(sim.q[0, 2] - alpha) < 1e-9              # slides flat, no tipping
    c = sim.contacts()
    assert (c["status"] == SLIDE).all()
    assert np.allclose(np.abs(c["rt"]), mu * c["rn"], rtol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shape", ["square", "heptagon"])
def test_dropped_grain_does_not_bounce_and_rests_without_overlap(backend, shape):
    rng = np.random.default_rng(11)
    poly = (regular_polygon(4, 0.05, np.pi / 4) if shape == "square"
            else centred(irregular_polygon(rng, 7, 0.05)))
    m, inertia = mass_properties(poly, 2700.0)
    y0 = -poly[:, 1].min() + 0.02                       # lowest vertex 2 cm above the floor
    sim = Simulation([Grain(poly, 0.0, y0, 0.0, m, inertia)],
                     [Wall("floor", (0.0, 0.0), (0.0, 1.0), MAT_HWALL)], backend=backend)
    impact = None
    ke = lambda: 0.5 * m * (sim.v[0, 0]**2 + sim.v[0, 1]**2) + 0.5 * inertia * sim.v[0, 2]**2
    for k in range(4000):
        ke_before = ke()
        sim.step()
        lowest = sim.world_vertices(0)[:, 1].min()
        if impact is None and (sim.contacts()["rn"] > 0).any():
            impact = k
            if shape == "square":   # flat impact, no restitution: the kinetic energy is gone
                assert ke() < 1e-3 * ke_before   # a restitution e would leave e²
        if impact is not None:
            # no bounce: never lifts off again (by e² · 2 cm = 2 µm at a restitution e = 0.01;
            # 1e-8 m is the θ-prediction error of a rolling grain)
            assert lowest < 1e-7
    assert impact is not None
    assert np.hypot(*sim.v[0, :2]) < 1e-6 and abs(sim.v[0, 2]) < 1e-5
    overlap = -(sim.world_vertices(0)[:, 1].min())
    assert overlap < 1e-6


def fixed_box(sample, **kw):
    """The sample's box with every wall fixed, under the contact law it was prepared with (its
    slop: a run's slop 0 would first remove the sub-slop overlaps the preparation left)."""
    kw.setdefault("slop", sample["solver"]["slop"])
    sim = build_run(sample, RunParams(fmax=0.0, **kw))
    sim.set_wall_control("right", 0, FIXED)
    return sim


def test_settled_pile_stays_at_rest_and_floor_carries_the_weight(paper_sample):
    sim = fixed_box(paper_sample)
    start = sim.q[: sim.n_grains].copy()
    weight = sim.mass[: sim.n_grains].sum() * G
    vmax, floor = 0.0, []
    for _ in range(4000):                     # 1 s
        sim.step()
        vmax = max(vmax, sim.grain_speed().max())
        floor.append(-sim.wall_force("floor")[1])
    assert vmax < 1e-4
    assert np.abs(sim.q[: sim.n_grains, :2] - start[:, :2]).max() < 1e-5
    assert np.mean(floor) == pytest.approx(weight, rel=0.01)
    assert floor[-1] == pytest.approx(weight, rel=0.01)
    # vertical walls are frictionless: they carry no vertical load
    assert abs(sim.wall_force("left")[1]) < 1e-9 * weight


def test_contact_impulses_satisfy_signorini_coulomb_at_convergence(paper_sample):
    sim = build_run(paper_sample, RunParams())
    checked = 0
    for k in range(600):                      # through the initial contraction, sliding contacts
        st = sim.step()
        if st[3] != 1.0:
            continue
        c = sim.contacts()
        rn, rt, mu = c["rn"], c["rt"], c["mu"]
        assert (rn >= 0).all()
        assert (np.abs(rt) <= mu * rn * (1 + 1e-12) + 1e-18).all()
        sl = c["status"] == SLIDE
        # sliding contacts: on the cone's edge, friction against the slip
        assert np.allclose(np.abs(rt[sl]), mu[sl] * rn[sl], rtol=1e-9)
        moving = sl & (np.abs(c["ut"]) > 1e-9)
        assert (rt[moving] * c["ut"][moving] <= 0).all()
        # open contacts carry nothing
        assert (rn[c["status"] == 0] == 0).all()
        checked += int(sl.sum())
    assert checked > 100                      # the test did see sliding contacts


def test_momentum_balance_of_a_free_collision():
    """Two grains collide in zero gravity with no walls: linear and angular momentum kept."""
    rng = np.random.default_rng(2)
    polys = [centred(irregular_polygon(rng, 6, 0.05)), centred(irregular_polygon(rng, 5, 0.04))]
    grains = []
    for k, p in enumerate(polys):
        m, inertia = mass_properties(p)
        grains.append(Grain(p, 0.06 * k, 0.005 * k, 0.3 * k, m, inertia))
    sim = Simulation(grains, [], gravity=(0.0, 0.0))
    sim.v[0] = (0.5, 0.0, 1.0)
    sim.v[1] = (-0.3, 0.1, -2.0)

    def momenta():
        p = (sim.mass[:, None] * sim.v[:, :2]).sum(axis=0)
        l = (sim.inertia * sim.v[:, 2] + sim.mass * (sim.q[:, 0] * sim.v[:, 1] - sim.q[:, 1] * sim.v[:, 0])).sum()
        return p, l
    p0, l0 = momenta()
    touched = False
    for _ in range(800):
        sim.step()
        touched |= bool((sim.contacts()["rn"] > 0).any())
        p, l = momenta()
        assert np.allclose(p, p0, atol=1e-12 * np.abs(p0).max())
        assert l == pytest.approx(l0, rel=1e-9, abs=1e-12)
    assert touched


def test_same_seed_same_numbers_bit_identical(paper_sample):
    runs = []
    for _ in range(2):
        sim = build_run(paper_sample, RunParams())
        for _ in range(400):
            sim.step()
        runs.append((sim.q.copy(), sim.v.copy()))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])


def test_iteration_limit_is_counted_not_silent(paper_sample):
    sim = build_run(paper_sample, RunParams(min_iter=1, max_iter=2))
    for _ in range(100):
        st = sim.step()
    assert sim.unconverged_steps > 50
    assert st[2] <= 2


def test_warm_start_cuts_sweeps(paper_sample):
    """Impulses carried over by feature id: after a cold first step, a resting pile needs far
    fewer sweeps; and the sample's stored force network makes even the first step warm."""
    cold = {k: v for k, v in paper_sample.items() if k != "impulses"}
    sim = fixed_box(cold, min_iter=1)
    first = sim.step()[2]
    assert fixed_box(paper_sample, min_iter=1).step()[2] < first / 5
    later = [sim.step()[2] for _ in range(20)][-1]
    assert later < first / 5


def test_polygons_beyond_feature_id_range_are_refused():
    """Feature ids encode (reference edge · 8 + incident edge): a 9-gon would alias another pair."""
    p = regular_polygon(9, 0.05)
    m, inertia = mass_properties(p)
    with pytest.raises(ValueError, match="3 to 8 vertices"):
        Simulation([Grain(p, 0.0, 0.1, 0.0, m, inertia)], [])
