"""The solver at scale and on several threads (issue 12): the coloured NLGS order (coloured.py),
big tiled packings (experiment/tile.py) and the broad phase's capacity.

The coloured order must give the same bits on 1 and 2 threads, reduce to the sequential order
with one strip, obey the same physics (a pile at rest stays at rest, impulses in the Coulomb cone,
the same error tolerance reached); detection must find every contact of a packing with more than
30,000 of them."""
import hashlib
import json
import os
import subprocess
import sys
from importlib import resources

import numpy as np
import pytest
from numba import njit
from scipy.spatial import cKDTree

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.experiment.sample import validate_sample
from incore.experiment.tile import tile_sample
from incore.mechanics import closest, coloured, detect, jit, layout, rows
from incore.mechanics.kernels import _drop_stale_cache
from incore.mechanics.layout import (A, B, FID, GAP, GRAIN, MU, NX, NY, P_MARGIN, PX, PY,
                                     ST_CONV, ST_ERROR, WALL, contact_key)
from incore.mechanics.system import FIXED

BOX950 = resources.files("incore").joinpath("data/box950_seed0.json")


def state_hash(sim):
    keys, r = sim.impulse_memory()
    return hashlib.sha256(sim.q.tobytes() + sim.v.tobytes() + keys.tobytes()
                          + r.tobytes()).hexdigest()


@pytest.mark.slow
def test_one_strip_is_the_sequential_order_bit_for_bit(paper_sample):
    """With K = 1 every contact is in one group, in detection order: coloured.py's copy of the
    update must then compute exactly what solve.nlgs computes."""
    sims = [build_run(paper_sample, RunParams(nlgs_order=o, nlgs_strips=1))
            for o in ("sequential", "coloured")]
    for sim in sims:
        for _ in range(40):
            sim.step()
    assert state_hash(sims[0]) == state_hash(sims[1])
    two = build_run(paper_sample, RunParams(nlgs_order="coloured", nlgs_strips=2))
    for _ in range(40):
        two.step()
    assert state_hash(two) != state_hash(sims[0])   # two strips: another order, other bits


def test_groups_of_a_phase_share_no_mobile_body(paper_sample):
    """strip_groups' promise on a 9,500-grain packing, K = 2 and 5: every contact in exactly one
    group; the groups run side by side (all internals; even interfaces; odd interfaces) never
    touch the same mobile body."""
    sim = build_run(tile_sample(paper_sample, 10, 10), RunParams())
    sim.step()
    nc = sim.nc
    mobile = (sim.invm > 0).any(axis=1)
    for k in (2, 5):
        perm = np.empty(nc, np.int64)
        goff = np.zeros(2 * k + 1, np.int64)
        coloured.strip_groups(sim.qm, sim.invm, sim.kind, sim.cint, nc, k, perm, goff)
        assert goff[-1] == nc and np.array_equal(np.sort(perm), np.arange(nc))
        groups = [perm[goff[g]:goff[g + 1]] for g in range(2 * k)]
        phases = [range(k), range(k, 2 * k - 1, 2), range(k + 1, 2 * k - 1, 2)]
        for phase in phases:
            owner = {}
            for g in phase:
                bodies = np.unique(sim.cint[groups[g]][:, [A, B]])
                for b in bodies[mobile[bodies]]:
                    assert owner.setdefault(int(b), g) == g, f"body {b} in groups {owner[b]}, {g}"
        assert sum(len(groups[g]) for g in range(k)) > 0.8 * nc   # most run side by side


RUN_THREADS = """
import hashlib, json, sys
import numba
from importlib import resources
from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.experiment.tile import tile_sample
from incore.mechanics.layout import ST_ITER, ST_THREADED
s = json.loads(resources.files("incore").joinpath("data/paper_box_seed0.json").read_text())
sim = build_run(tile_sample(s, 3, 3), RunParams(nlgs_order="coloured"))
sim.adapt_threads = False      # the count given, whatever the load (the bits would not change)
for _ in range(15):
    sim.step()
keys, r = sim.impulse_memory()
print(hashlib.sha256(sim.q.tobytes() + sim.v.tobytes() + r.tobytes()).hexdigest(),
      numba.get_num_threads(), int(sim.stats[ST_THREADED]), sim.nc, int(sim.stats[ST_ITER]))
"""


@pytest.mark.slow
def test_same_bits_on_one_and_two_threads():
    """855 grains (the paper box tiled 3 × 3: ~2,500 contacts, enough for the strips to run on
    threads), 15 steps, in fresh processes with NUMBA_NUM_THREADS = 1 and 2."""
    out = {}
    for n in (1, 2):
        env = dict(os.environ, NUMBA_NUM_THREADS=str(n))
        res = subprocess.run([sys.executable, "-c", RUN_THREADS], env=env, capture_output=True,
                             text=True, check=True, timeout=600)
        out[n] = res.stdout.split()
    assert out[1][1] == "1" and out[2][1] == "2"
    # the strips did run on threads: in the last step, a phase of every sweep at least, and the
    # Chebyshev pass after the sweeps (chebyshev_extrapolate_coloured) as well
    assert int(out[1][2]) == 0 and int(out[2][2]) >= RunParams().min_iter
    assert int(out[2][2]) > int(out[2][4]) + RunParams().min_iter // 2
    assert out[1][0] == out[2][0]


def test_coloured_pile_stays_at_rest(paper_sample):
    """The settled packing, every wall fixed, 0.25 s in the coloured order: it does not move."""
    s = paper_sample
    sim = build_run(s, RunParams(fmax=0.0, slop=s["solver"]["slop"], nlgs_order="coloured"))
    sim.set_wall_control("right", 0, FIXED)
    start = sim.q[: sim.n_grains].copy()
    vmax = 0.0
    for _ in range(1000):
        sim.step()
        vmax = max(vmax, sim.grain_speed().max())
    assert vmax < 1e-4
    assert np.abs(sim.q[: sim.n_grains, :2] - start[:, :2]).max() < 1e-5


def test_coloured_impulses_in_the_cone_and_error_tolerance_reached(paper_sample):
    """The driven box through its initial contraction: every step converged, to the same
    natural-map error tolerance as the sequential order, with r_n ≥ 0 and |r_t| ≤ μ r_n."""
    run = RunParams(nlgs_order="coloured", nlgs_strips=3)
    sim = build_run(paper_sample, run)
    for _ in range(300):
        st = sim.step()
        assert st[ST_CONV] == 1.0 and st[ST_ERROR] <= run.error_tol
        c = sim.contacts()
        assert (c["rn"] >= 0).all()
        assert (np.abs(c["rt"]) <= c["mu"] * c["rn"] * (1 + 1e-12) + 1e-18).all()


@njit(cache=True)
def _narrow_phase_of(pairs, walls, grains, qm, kind, wnorm, vworld, voff, margin, cint, cflt):
    edges = np.empty((vworld.shape[0], 3))
    inner = np.empty(qm.shape[0])
    detect.edge_normals(qm, voff, vworld, kind, edges, inner)
    nc = 0
    for k in range(pairs.shape[0]):
        nc = detect.collide_polygons(pairs[k, 0], pairs[k, 1], qm, vworld, edges, inner, voff,
                                     margin, 0.4, cint, cflt, nc)
    for w in walls:
        for i in grains:
            nc = detect.collide_wall(w, i, qm, wnorm, vworld, voff, margin, 0.4, cint, cflt, nc)
    return nc


# numba keys this cache on this file alone, but the function inlines the narrow phase: stamped
# with the sources it inlines, as the package's kernels are (a stale copy hid an edit of detect)
_drop_stale_cache(_narrow_phase_of, (sys.modules[__name__], detect, closest, layout, jit))


def test_detection_finds_every_contact_of_a_30000_contact_packing():
    """The 950-grain box tiled 4 × 3 (11,400 grains): the cell grid's contacts are exactly those
    of the narrow phase run on every pair a k-d tree finds within the bounding radii (and every
    grain against every wall), and the step stores them all."""
    s = validate_sample(tile_sample(json.loads(BOX950.read_text()), 4, 3))
    sim = build_run(s, RunParams())
    sim.step()
    assert sim.nc > 30_000 and sim.cint.shape[0] >= sim.nc
    q, margin = sim.qm, sim.par[P_MARGIN]
    nc = detect.detect_contacts(q, sim.kind, sim.voff, sim.vworld, sim.radius, sim.wnorm,
                                sim.mat, sim.mutab, margin, sim.cint, sim.cflt)
    got = np.sort(contact_key(sim.cint[:nc, A], sim.cint[:nc, B],
                                            sim.cint[:nc, FID], len(q)))
    grains = np.flatnonzero(sim.kind == GRAIN)
    tree = cKDTree(q[grains, :2])
    pairs = tree.query_pairs(2 * sim.radius.max() + margin, output_type="ndarray")
    pairs = grains[pairs]
    d = np.hypot(*(q[pairs[:, 1], :2] - q[pairs[:, 0], :2]).T)
    pairs = np.sort(pairs[d < sim.radius[pairs].sum(axis=1) + margin], axis=1)
    cint, cflt = np.zeros_like(sim.cint), np.zeros_like(sim.cflt)
    n2 = _narrow_phase_of(pairs, np.flatnonzero(sim.kind == WALL), grains, q, sim.kind,
                          sim.wnorm, sim.vworld, sim.voff, margin, cint, cflt)
    want = np.sort(contact_key(cint[:n2, A], cint[:n2, B], cint[:n2, FID], len(q)))
    assert n2 == nc and np.array_equal(got, want)


def test_detection_on_threads_gives_the_one_thread_contacts_in_order(paper_sample):
    """The vertices and edges in shares of the bodies and the broad phase's row bands, on 1 and
    2 threads: the same vertices and edges as transform_vertices and edge_normals, and the same
    rows, bit for bit and in the same order (so even the sequential NLGS order keeps its
    bits)."""
    import numba
    sim = build_run(tile_sample(paper_sample, 10, 10), RunParams())
    sim.step()
    assert numba.get_num_threads() == 2 or numba.config.NUMBA_NUM_THREADS < 2
    out = []
    vworld, edges, inner = sim.vworld.copy(), np.empty((sim.vworld.shape[0], 3)), np.empty(len(sim.q))
    detect.transform_vertices(sim.qm, sim.kind, sim.voff, sim.vbody, vworld)
    detect.edge_normals(sim.qm, sim.voff, vworld, sim.kind, edges, inner)
    grains = sim.kind == GRAIN
    for threads in (1, 2):
        vw, ed, inn = np.full_like(vworld, np.nan), np.full_like(edges, np.nan), np.empty_like(inner)
        rows.vertices_and_edges(sim.qm, sim.kind, sim.voff, sim.vbody, vw, ed, inn, threads)
        assert np.array_equal(vw.view(np.int64), vworld.view(np.int64))
        assert np.array_equal(ed.view(np.int64), edges.view(np.int64))
        assert np.array_equal(inn[grains].view(np.int64), inner[grains].view(np.int64))
        cint, cflt = np.zeros_like(sim.cint), np.full_like(sim.cflt, np.nan)
        nc = rows.detect_contacts_threaded(sim.qm, sim.kind, sim.voff, vw, ed, inn, sim.radius,
                                             sim.wnorm, sim.mat, sim.mutab, sim.par[P_MARGIN],
                                             cint, cflt, threads)
        out.append((nc, cint[:nc].copy(), cflt[:nc, :MU + 1].copy()))
    cint, cflt = np.zeros_like(sim.cint), np.full_like(sim.cflt, np.nan)
    nc = detect.detect_contacts(sim.qm, sim.kind, sim.voff, sim.vworld, sim.radius, sim.wnorm,
                                sim.mat, sim.mutab, sim.par[P_MARGIN], cint, cflt)
    out.append((nc, cint[:nc].copy(), cflt[:nc, :MU + 1].copy()))
    assert out[0][0] == out[1][0] == out[2][0] > detect.DETECT_PAR_MIN
    assert np.array_equal(out[0][1], out[2][1])
    assert np.array_equal(out[0][1], out[1][1])
    cols = [NX, NY, GAP, PX, PY, MU]
    assert np.array_equal(out[0][2][:, cols].view(np.int64), out[1][2][:, cols].view(np.int64))


def test_the_order_left_to_the_rule_follows_the_box_alone(paper_sample):
    """nlgs_order "auto" (the default): the coloured order from COLOURED_MIN_GRAINS grains, the
    sequential one below, resolved from the box before a run starts (params.json records the
    order run, never "auto"), so a seed's bits do not depend on the machine; an order a run names
    is kept. Fails if the rule reads anything but the grains, or if "auto" reaches the solver."""
    from incore.mechanics.system import COLOURED_MIN_GRAINS
    n = COLOURED_MIN_GRAINS
    assert RunParams().for_grains(n - 1).nlgs_order == "sequential"
    assert RunParams().for_grains(n).nlgs_order == "coloured"
    assert RunParams(nlgs_order="sequential").for_grains(10 * n).nlgs_order == "sequential"
    assert RunParams(nlgs_order="coloured").for_grains(95).nlgs_order == "coloured"
    assert RunParams(anderson=5).for_grains(n).nlgs_order == "sequential"   # its only order
    assert build_run(paper_sample, RunParams()).params.nlgs_order == "sequential"
    big = tile_sample(paper_sample, 10, 10)
    assert len(big["grains"]) >= n
    assert build_run(big, RunParams()).params.nlgs_order == "coloured"
    assert RunParams().for_sample(big)[0].nlgs_order == "coloured"
    with pytest.raises(ValueError, match="resolved"):
        RunParams().solver()
    with pytest.raises(ValueError, match="nlgs_order must be one of"):
        RunParams(nlgs_order="red-black").validate()


def _kernel_steps(sim, kernel, steps, threads):
    """`steps` steps of sim by `kernel` (kernels.step or step_threaded) on `threads` threads."""
    import numba
    from incore.mechanics import layout as L
    allowed = numba.get_num_threads()
    numba.set_num_threads(threads)
    sim.par[L.P_THREADS] = threads
    try:
        for _ in range(steps):
            nc = kernel(sim.q, sim.v, sim.invm, sim.fext, sim.kind, sim.mat, sim.voff, sim.vbody,
                        sim.radius, sim.wnorm, sim.mutab, sim.par, sim.qm, sim.vworld, sim.cint,
                        sim.cflt, sim.wkeys, sim.wr, sim.wcount, sim.react, sim.stats)
            assert nc >= 0
    finally:
        numba.set_num_threads(allowed)
    return nc


def test_the_threaded_steps_row_passes_give_the_one_thread_steps_bits(paper_sample):
    """The paper box tiled 3 × 3 (859 bodies, ~2,500 contacts: every pass of rows.py in shares)
    in the sequential order: kernels.step_threaded on 2 threads and on 1, and kernels.step,
    give the same q, v, reactions, statistics, impulse memory and rows, bit for bit (catches
    what depends on where a share starts: a share that sums in its own order, a pass that reads
    a row another share is writing, a one-share result the shares do not rebuild; the warm
    start's own search and pushes: test_step_stages); and the coloured order on 1 and 2
    threads (its error check in shares: coloured._accurate)."""
    import numba
    from incore.mechanics import kernels, layout as L
    from incore.mechanics.rows import ROWS_PAR_MIN
    assert numba.config.NUMBA_NUM_THREADS >= 2, "the test needs two threads"
    sample = tile_sample(paper_sample, 3, 3)
    out = []
    for kernel, threads in ((kernels.step, 1), (kernels.step_threaded, 1),
                            (kernels.step_threaded, 2)):
        sim = build_run(sample, RunParams())
        nc = _kernel_steps(sim, kernel, 12, threads)
        stats = np.delete(sim.stats, L.ST_THREADED)
        n = int(sim.wcount[0])
        out.append([a.copy() for a in (sim.q, sim.v, sim.react, stats, sim.wkeys[:n], sim.wr[:n],
                                       sim.cint[:nc], sim.cflt[:nc])])
    assert len(sample["grains"]) >= ROWS_PAR_MIN and nc >= ROWS_PAR_MIN
    for other in out[1:]:
        for a, b in zip(out[0], other):
            assert np.array_equal(a.view(np.uint8), b.view(np.uint8))
    # the coloured order (its error check's terms in shares as well) on 1 and 2 threads
    col = []
    for threads in (1, 2):
        sim = build_run(sample, RunParams(nlgs_order="coloured"))
        nc = _kernel_steps(sim, kernels.step_threaded, 12, threads)
        col.append([a.copy() for a in (sim.q, sim.v, np.delete(sim.stats, L.ST_THREADED),
                                       sim.cflt[:nc])])
    for a, b in zip(*col):
        assert np.array_equal(a.view(np.uint8), b.view(np.uint8))
    assert not np.array_equal(col[0][0], out[0][0])       # another order: other bits
