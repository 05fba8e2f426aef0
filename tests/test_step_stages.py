"""The step's stages as the speed work of issue 21 left them: each a faster way to the same
answer, checked against a plain one.

  * the bench's stage-by-stage step (studies.bench.staged_step) is the step, bit for bit;
  * the warm start finds last step's impulses whatever the memory's order, with contacts gone
    and contacts new, as the reference backend's dictionary does;
  * the coloured order's threads leave fixed walls' velocities unwritten;
  * NLGS, which sweeps a compact table and iterate, leaves in the contacts' rows what sweeps on
    the rows themselves leave, and checks its accuracy on its current iterate;
  * the broad phase's grid stays small with a grain flung far, and a position that is not a
    number stops the step with a clear error;
  * numba's cache is dropped when the sources a kernel inlines change, whatever their times;
  * the per-contact loops compile without numba's reference counting (jit.kernel), and a
    step still frees every array it allocates.
"""
import numpy as np
import pytest

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.mechanics import detect, impulse, kernels, layout as L, reference, solve
from studies.bench import STAGES, local_problem, staged_step


@pytest.mark.parametrize("order", ["sequential", "coloured"])
def test_staged_step_is_the_step_bit_for_bit(paper_sample, order):
    a = build_run(paper_sample, RunParams(nlgs_order=order))
    b = build_run(paper_sample, RunParams(nlgs_order=order))
    for _ in range(20):
        a.step()
        cost = staged_step(b)
    assert set(cost) == set(STAGES)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.v, b.v)
    np.testing.assert_array_equal(a.stats, b.stats)
    for x, y in zip(a.impulse_memory(), b.impulse_memory()):
        np.testing.assert_array_equal(x, y)


def _pre_warm(sim):
    """The step's stages up to the warm start, on sim's state: (nc, v)."""
    p = sim.par
    kernels.predict_positions(sim.q, sim.v, p[L.P_H], p[L.P_THETA], sim.qm)
    detect.transform_vertices(sim.qm, sim.kind, sim.voff, sim.vbody, sim.vworld)
    nc = detect.detect_contacts(sim.qm, sim.kind, sim.voff, sim.vworld, sim.radius, sim.wnorm,
                                sim.mat, sim.mutab, p[L.P_MARGIN], sim.cint, sim.cflt)
    solve.build_local_problem(sim.qm, sim.invm, sim.cint, sim.cflt, nc)
    return nc, sim.v.copy()


def test_warm_start_finds_the_memory_in_any_order(paper_sample):
    """Memory in contact order, sorted, reversed, shuffled with a tenth of it gone and keys of
    contacts that are not there: the same impulses as the reference's dictionary lookup (a
    search that trusted the row after the last match, or skipped the key check, would not)."""
    sim = build_run(paper_sample, RunParams())
    for _ in range(5):
        sim.step()
    n = int(sim.wcount[0])
    keys, r = sim.wkeys[:n].copy(), sim.wr[:n].copy()          # contact order
    nc, v0 = _pre_warm(sim)
    rng = np.random.default_rng(0)
    keep = rng.permutation(n)[: int(0.9 * n)]
    nb = sim.q.shape[0]
    ghosts = L.contact_key(np.arange(5), np.arange(5) + 1, np.full(5, 3), nb)  # grain pairs
    ghosts = ghosts[~np.isin(ghosts, keys)]
    o = np.argsort(keys)
    memories = {"contact order": (keys, r), "sorted": (keys[o], r[o]), "reversed": (keys[::-1], r[::-1]),
                "shuffled, gaps, strangers": (np.concatenate([keys[keep], ghosts]),
                                              np.concatenate([r[keep], np.ones((len(ghosts), 2))]))}
    found = 0
    for name, (wk, wr) in memories.items():
        cf_k, cf_r = sim.cflt.copy(), sim.cflt.copy()
        vk, vr = v0.copy(), v0.copy()
        solve.warm_start(vk, sim.invm, sim.cint, cf_k, nc, wk.copy(), wr.copy(), len(wk))
        reference.warm_start(vr, sim.invm, sim.cint, cf_r, nc, wk.copy(), wr.copy(), len(wk))
        np.testing.assert_array_equal(cf_k[:nc, [L.RN, L.RT]], cf_r[:nc, [L.RN, L.RT]],
                                      err_msg=name)
        np.testing.assert_allclose(vk, vr, rtol=0, atol=1e-14 * np.abs(v0).max(), err_msg=name)
        found = max(found, int((cf_k[:nc, L.RN] != 0).sum()))
    assert found > nc / 2                       # the memory did carry impulses


def test_impulse_memory_is_sorted_and_round_trips(paper_sample):
    sim = build_run(paper_sample, RunParams())
    for _ in range(3):
        sim.step()
    keys, r = sim.impulse_memory()
    assert np.all(np.diff(keys) > 0)
    other = build_run(paper_sample, RunParams())
    for _ in range(3):
        other.step()
    other.set_impulse_memory(keys[::-1], r[::-1])
    sim.step()
    other.step()
    np.testing.assert_array_equal(sim.q, other.q)


def _row_sweep(v, invm, cint, cflt, nc):
    """One NLGS sweep in plain Python on the contacts' rows alone, with its local velocities:
    the update as it was written before the sweep table (the same operations in the same order,
    so the same bits as the compiled sweep)."""
    for c in range(nc):
        a, b = cint[c, L.A], cint[c, L.B]
        f = cflt[c]
        nx, ny = f[L.NX], f[L.NY]
        dvx, dvy = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1]
        un = nx * dvx + ny * dvy + f[L.CNB] * v[b, 2] - f[L.CNA] * v[a, 2]
        ut = -ny * dvx + nx * dvy + f[L.CTB] * v[b, 2] - f[L.CTA] * v[a, 2]
        rn0, rt0 = f[L.RN], f[L.RT]
        bn = un - f[L.WNN] * rn0 - f[L.WNT] * rt0
        bt = ut - f[L.WNT] * rn0 - f[L.WTT] * rt0
        rn, rt, st = solve.solve_local_inverse(f[L.INN], f[L.INT], f[L.ITT], f[L.ISP], f[L.ISM],
                                               f[L.WNN], f[L.WNT], f[L.WTT], f[L.MU],
                                               bn + f[L.SHIFT], bt)
        drn, drt = rn - rn0, rt - rt0
        px, py = nx * drn - ny * drt, ny * drn + nx * drt
        v[a, 0] -= invm[a, 0] * px
        v[a, 1] -= invm[a, 1] * py
        v[a, 2] -= invm[a, 2] * (f[L.CNA] * drn + f[L.CTA] * drt)
        v[b, 0] += invm[b, 0] * px
        v[b, 1] += invm[b, 1] * py
        v[b, 2] += invm[b, 2] * (f[L.CNB] * drn + f[L.CTB] * drt)
        f[L.RN], f[L.RT] = rn, rt
        cint[c, L.STATUS] = st
        f[L.UN] = f[L.WNN] * rn + f[L.WNT] * rt + bn
        f[L.UT] = f[L.WNT] * rn + f[L.WTT] * rt + bt


def _problem(paper_sample):
    """A local problem of the paper box after 5 steps, with a warm start: (invm, cint, cflt, nc,
    v_free)."""
    sim = build_run(paper_sample, RunParams())
    for _ in range(5):
        sim.step()
    _, cint, cflt, nc, v0 = local_problem(sim)
    cflt[:nc, L.RN] = 1e-3 / cflt[:nc, L.WNN] * (cflt[:nc, L.GAP] < 0)
    return sim.invm, cint, cflt, nc, v0


def _row_nlgs(invm, cint, cflt, nc, v, rho, sweeps, max_iter):
    """`sweeps` plain-Python sweeps on the rows with the semi-iteration's pass after each but the
    last (as nlgs with max_iter has them); yields (sweep, v, cint, cflt) after each."""
    from incore.mechanics import chebyshev
    xh, mu, vh, state = chebyshev.chebyshev_buffers(nc, v.shape[0], cflt, rho)
    for it in range(1, sweeps + 1):
        _row_sweep(v, invm, cint, cflt, nc)
        yield it, v, cint, cflt
        if it < sweeps:
            hat = np.ascontiguousarray(cflt[:nc, [L.RN, L.RT]])
            omega = chebyshev.chebyshev_next(it, rho, max_iter, state)
            a = int(state[3])          # the sweep's change, from the slot x_{s−1} lies in
            change = 0.0
            for c in range(nc if omega > 1.0 else 0):
                dn, dt = hat[c, 0] - xh[c, 2 * a], hat[c, 1] - xh[c, 2 * a + 1]
                change += dn * dn + dt * dt
            chebyshev.chebyshev_after_sweep(v, invm, solve.sweep_table(cflt, nc), cint, nc, it,
                                            omega, change, hat, xh, mu, vh, state)
            cflt[:nc, L.RN], cflt[:nc, L.RT] = hat[:, 0], hat[:, 1]


@pytest.mark.parametrize("rho", [0.0, 0.95])
def test_nlgs_leaves_in_the_rows_what_sweeps_on_the_rows_leave(paper_sample, rho):
    """nlgs sweeps a compact table of the contacts' fields and a compact iterate (r, u) and
    writes the iterate back into the rows at the end. Sixteen of its sweeps (Quad sums every
    sweep; with ρ the iterate recorded after sweeps 9 and 10 and extrapolated after 11–15)
    against sixteen plain-Python sweeps on the rows themselves with the same passes between:
    the same rows, statuses and velocities bit for bit. Fails if the write-back misses RN, RT,
    UN or UT, if a table column is not the row's, or if a sweep starts from anything but the
    last iterate."""
    invm, cint, cflt, nc, v0 = _problem(paper_sample)
    va, ca, fa = v0.copy(), cint.copy(), cflt.copy()
    stats = np.zeros(L.NSTAT)
    solve.nlgs(va, invm, ca, fa, nc, 1e-300, 1, 16, 0.0, 0.0, 1.0, stats, rho)
    assert stats[L.ST_ITER] == 16
    for _, vb, cb, fb in _row_nlgs(invm, cint.copy(), cflt.copy(), nc, v0.copy(), rho, 16, 16):
        pass
    assert np.any(fa[:nc, L.RN] != cflt[:nc, L.RN])                    # it moved
    np.testing.assert_array_equal(va, vb)
    np.testing.assert_array_equal(fa[:nc], fb[:nc])
    np.testing.assert_array_equal(ca[:nc], cb[:nc])


def test_nlgs_checks_its_accuracy_on_the_iterate_it_has(paper_sample):
    """The accuracy check reads nlgs's current iterate (residual.iterate_error, from the sweep
    table): with error_tol set between the plain-Python sweeps' errors after sweeps 15 and 20, nlgs (Quad
    always met, checks every ERROR_EVERY sweeps from min_iter 8, the Quad sums from sweep 7
    only) stops after exactly 20 sweeps with the rows of those sweeps. A check that read the
    warm start still in the rows would not stop there."""
    invm, cint, cflt, nc, v0 = _problem(paper_sample)
    err = {}
    for it, vb, cb, fb in _row_nlgs(invm, cint.copy(), cflt.copy(), nc, v0.copy(), 0.95, 20, 40):
        if it % L.ERROR_EVERY == 0:
            err[it] = solve.natural_map_error(vb, cb, fb, nc)
    etol = err[20] * (1.0 + 1e-9)
    assert err[10] > etol and err[15] > etol                          # it must go to 20
    va, ca, fa = v0.copy(), cint.copy(), cflt.copy()
    stats = np.zeros(L.NSTAT)
    assert solve.nlgs(va, invm, ca, fa, nc, 1e300, 8, 40, etol, 0.0, 1.0, stats, 0.95)
    assert stats[L.ST_ITER] == 20
    np.testing.assert_array_equal(va, vb)
    np.testing.assert_array_equal(fa[:nc], fb[:nc])


def test_the_check_on_the_table_is_the_error_of_the_rows_bit_for_bit(paper_sample):
    """residual.iterate_error (the stopping rule's check: the iterate and the sweep table, in
    contact order or in a permuted table's order with its row map, ‖q‖ once a step) gives the
    very number natural_map_error gives once the iterate is in the rows. Fails if a table
    column, the row map, the order of the sum or the scale differs from the rows' error."""
    invm, cint, cflt, nc, v = _problem(paper_sample)
    rng = np.random.default_rng(3)
    hat = np.ascontiguousarray(cflt[:nc, [L.RN, L.RT]]) * rng.uniform(0.5, 1.5, (nc, 2))
    rows = cflt.copy()
    rows[:nc, L.RN], rows[:nc, L.RT] = hat[:, 0], hat[:, 1]
    want = solve.natural_map_error(v, cint, rows, nc)
    qnorm = solve.free_term_norm(cflt, nc)
    assert solve.iterate_error(v, solve.sweep_table(cflt, nc), cint, None, hat, nc, qnorm) == want
    perm = rng.permutation(nc)
    row = np.empty(nc, np.int64)
    row[perm] = np.arange(nc)
    tab, ab = solve.sweep_table(cflt, nc, perm), impulse.table_bodies(cint, perm)
    hp = hat[perm]                      # the iterate in the table's order, as the sweeps keep it
    assert solve.iterate_error(v, tab, ab, row, hp, nc, qnorm) == want
    assert solve.iterate_error(v, tab, ab, np.arange(nc), hp, nc, qnorm) != want   # not the map
    assert solve.iterate_error(v, tab, ab, row, hat, nc, qnorm) != want    # nor the iterate's


@pytest.mark.parametrize("nc", [1, 7, 95, 2900])
def test_the_sweep_tables_rows_start_on_a_cache_line(nc):
    """impulse.sweep_table lays each 128-byte row on two 64-byte lines (numba's arrays are
    aligned to 32 bytes only, where a row spans three), with what an open contact reads in the
    first (layout.TAB_LINE). Fails when the table goes back to a plain allocation (for some nc)
    or a column the open update reads moves to the second line; the bits do not see it."""
    cflt = np.random.default_rng(nc).normal(size=(nc, L.NCF))
    for perm in (None, np.arange(nc)[::-1].copy()):
        tab = impulse.sweep_table(cflt, nc, perm)
        assert tab.ctypes.data % (8 * L.TAB_LINE) == 0 and tab.strides == (8 * L.NTAB, 8)
        order = np.arange(nc) if perm is None else perm
        np.testing.assert_array_equal(tab[:, L.T_SHIFT], cflt[order, L.SHIFT])
    first = [L.T_NX, L.T_NY, L.T_CNA, L.T_CTA, L.T_CNB, L.T_CTB, L.T_SHIFT]
    assert max(first) < L.TAB_LINE


def test_a_sweep_sums_its_change_of_the_impulses_in_the_rows_order(paper_sample):
    """sweep_range's change (the Chebyshev pass's restart test, Σ|x̂_s − x_{s−1}|², summed as
    the sweep goes instead of from the iterate's slot in the pass) is the very sum of a loop over
    the rows in order, from what the sweep started from to what it left: bit for bit, with the
    open contacts that stay open left out (they add 0). Fails if the sweep sums another
    difference, skips a contact that moved, or sums in another order."""
    invm, cint, cflt, nc, v = _problem(paper_sample)
    hat, uh, status = impulse.iterate_buffers(v, cint, cflt, nc)
    tab = solve.sweep_table(cflt, nc)
    for _ in range(3):                               # a few sweeps in: contacts open and close
        solve.sweep_range(v, invm, status, tab, cint, 0, nc, 1.0, True, hat, uh, False)
    start = hat.copy()
    out = solve.sweep_range(v, invm, status, tab, cint, 0, nc, 1.0, True, hat, uh, False, True)
    want = 0.0
    for c in range(nc):
        dn, dt = hat[c, 0] - start[c, 0], hat[c, 1] - start[c, 1]
        want += dn * dn + dt * dt
    assert want > 0.0 and out[6] == want
    assert solve.sweep_range(v, invm, status, tab, cint, 0, nc, 1.0, True, hat, uh, False)[6] == 0


def test_coloured_sweep_leaves_fixed_walls_unwritten(paper_sample):
    """The coloured order's sweeps never write a fixed wall's velocity (several strips touch
    the floor: with writes, a race on its row between threads, harmless only because each writes
    back what it read). Seen through the sign of zero: -0 less a -0 update is +0, so a written
    row of -0 turns +0; the sequential sweep, which does write it, shows that the probe works."""
    from incore.mechanics.coloured import nlgs_coloured
    sim = build_run(paper_sample, RunParams())
    for _ in range(3):
        sim.step()
    nc, _ = _pre_warm(sim)
    fixed = [i for i in range(sim.n_grains, sim.q.shape[0]) if not sim.invm[i].any()]
    assert fixed
    p = sim.params
    signs = {}
    for order in ("sequential", "coloured"):
        v, ci, cf, st = sim.v.copy(), sim.cint.copy(), sim.cflt.copy(), np.zeros(L.NSTAT)
        cf[:nc, [L.RN, L.RT, L.SHIFT]] = 0.0
        v[fixed] = -0.0
        if order == "coloured":
            nlgs_coloured(v, sim.invm, sim.kind, sim.qm, ci, cf, nc, p.tol, 20, 20, 0.0, 0.0, 1.0, 2,
                          1, st)
        else:
            solve.nlgs(v, sim.invm, ci, cf, nc, p.tol, 20, 20, 0.0, 0.0, 1.0, st)
        assert (cf[:nc, L.RN] > 0).sum() > nc / 4          # the walls did push
        signs[order] = np.signbit(v[fixed]).all()
    assert signs["coloured"] and not signs["sequential"]


def _contact_set(n, ci, cf):
    o = np.lexsort((ci[:n, L.FID], ci[:n, L.B], ci[:n, L.A]))
    return ci[:n][o], cf[:n][o][:, [L.NX, L.NY, L.GAP, L.PX, L.PY]]


def test_a_grain_flung_far_keeps_the_grid_small_and_the_contacts(paper_sample):
    """One grain 1e9 m away: the grid still has the pile's small cells (before, it grew its
    cells until all the pile shared one: O(N²) pairs), and the contacts are the all-pairs ones."""
    sim = build_run(paper_sample, RunParams())
    sim.q[7, :2] = (1e9, -3e8)
    sim.qm[:] = sim.q
    detect.transform_vertices(sim.qm, sim.kind, sim.voff, sim.vbody, sim.vworld)
    start, order, gx, gy = detect._cell_grid(sim.qm, sim.kind, sim.radius, sim.params.margin)
    assert np.diff(start).max() <= 6 and gx * gy <= 4 * sim.n_grains + 16
    assert sorted(order) == list(range(sim.n_grains))
    out = {}
    for mod in (detect, reference):
        ci, cf = np.zeros((4000, 4), np.int64), np.zeros((4000, L.NCF))
        n = mod.detect_contacts(sim.qm, sim.kind, sim.voff, sim.vworld, sim.radius, sim.wnorm,
                                sim.mat, sim.mutab, sim.params.margin, ci, cf)
        out[mod] = _contact_set(n, ci, cf)
    assert len(out[detect][0]) > 200
    np.testing.assert_array_equal(out[detect][0], out[reference][0])
    np.testing.assert_allclose(out[detect][1], out[reference][1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_position_that_is_not_a_number_stops_the_step_with_a_clear_error(paper_sample, bad):
    sim = build_run(paper_sample, RunParams())
    sim.step()
    sim.q[3, 1] = bad
    with pytest.raises(FloatingPointError, match="not finite"):
        sim.step()


def test_a_stale_numba_cache_is_dropped_by_the_sources_not_their_times(tmp_path):
    """kernels._drop_stale_cache: an index is kept while the sources it was compiled from are
    the same, and dropped when a dependency's contents change even though its file time does
    not (an archive or `cp -p` keeps old times; the check by file times missed that)."""
    import os
    from types import SimpleNamespace
    flushed = []
    index = tmp_path / "mod.step-10.py311.nbi"
    cache = SimpleNamespace(_cache_file=SimpleNamespace(_index_path=str(index)),
                            flush=lambda: flushed.append(1))
    disp = SimpleNamespace(_cache=cache)
    mod, dep = tmp_path / "mod.py", tmp_path / "dep.py"
    mod.write_text("x = 1\n")
    dep.write_text("A = 0\n")
    modules = (SimpleNamespace(__file__=str(mod)), SimpleNamespace(__file__=str(dep)))
    kernels._drop_stale_cache(disp, modules)          # no index yet: nothing to drop, stamped
    assert flushed == []
    index.write_text("compiled")
    kernels._drop_stale_cache(disp, modules)          # the same sources: kept
    assert flushed == []
    t = dep.stat().st_mtime
    dep.write_text("A = 1\n")                         # an edit that keeps the file's time
    os.utime(dep, (t - 100, t - 100))
    os.utime(index, (t + 100, t + 100))
    kernels._drop_stale_cache(disp, modules)
    assert flushed == [1]
    kernels._drop_stale_cache(disp, modules)          # stamped anew: kept
    assert flushed == [1]


def test_the_loops_of_the_step_compile_without_reference_counting():
    """jit.kernel: the step's per-contact loops are compiled with numba's runtime off (no atomic
    reference counts on the arrays their inlined helpers receive: half of detection's time at
    950 grains). Fails when one of them goes back to plain njit; the bits are the same either way
    (test_determinism), so only this test sees it."""
    from incore.mechanics import chebyshev, coloured, impulse, memory, residual, rows
    loops = [detect.transform_vertices, detect.edge_normals, detect._cell_contacts,
             detect._wall_contacts, solve.build_local_problem, solve.free_local_velocity,
             rows.vertex_rows, rows._join_bands, rows._contact_share, rows.end_rows,
             rows.end_sums, memory.match_rows, memory.push_matched, memory.has_negative_zero,
             memory._misses, memory._look_up_misses, coloured._record_strip,
             coloured._error_terms,
             solve.sweep_range, solve.stopping_rule, solve.store_impulses,
             impulse.store_iterate, impulse.store_status, impulse.contact_reactions, residual.natural_map_error,
             residual.velocity_residual, chebyshev.extrapolate_range,
             chebyshev.combine_velocities, chebyshev.chebyshev_record, coloured._sweep_group,
             kernels.predict_positions, kernels.update_positions, kernels.free_velocity]
    counted = [f.__name__ for f in loops if f.targetoptions.get("_nrt", True)]
    assert not counted, f"compiled with reference counting: {counted}"


@pytest.mark.parametrize("params", [{}, {"nlgs_order": "coloured"}, {"anderson": 5},
                                    {"res_tol": 0.05, "error_tol": 1e-5}, {"tile": 3},
                                    {"tile": 3, "nlgs_order": "coloured"}],
                         ids=["sequential", "coloured", "anderson", "res_tol", "threaded",
                              "threaded-coloured"])
def test_a_step_frees_every_array_it_allocates_and_no_kernel_returns_one(paper_sample, params):
    """With reference counting off in the kernels (jit.kernel), numba no longer balances what a
    kernel might allocate through a plain njit callee it finds already compiled, nor a returned
    array. Counted by numba's own statistics over ten steps of each solver path: as many frees
    as allocations (a leak, or a double free, would show); and no compiled kernel returns an
    array (whose reference its caller would drop without having had it)."""
    from numba.core.registry import CPUDispatcher
    from numba.core.runtime import _nrt_python, rtsys
    from numba.core import types
    from incore.experiment.tile import tile_sample
    from incore.mechanics import chebyshev, coloured, impulse, memory, residual, rows
    _nrt_python.memsys_enable_stats()
    params = dict(params)
    tile = params.pop("tile", 0)          # the 3 × 3 tile: the threaded step's row passes and
    sample = tile_sample(paper_sample, tile, tile) if tile else paper_sample   # its bands
    sim = build_run(sample, RunParams(**params))
    sim.step()
    before = rtsys.get_allocation_stats()
    for _ in range(10):
        sim.step()
    after = rtsys.get_allocation_stats()
    assert after.alloc - before.alloc == after.free - before.free > 0
    assert after.mi_alloc - before.mi_alloc == after.mi_free - before.mi_free
    returns = [(f"{m.__name__}.{n}", str(c.signature.return_type))
               for m in (detect, solve, impulse, residual, chebyshev, coloured, kernels, rows,
                         memory)
               for n, f in vars(m).items()
               if isinstance(f, CPUDispatcher) and f.targetoptions.get("_nrt") is False
               for c in f.overloads.values()
               if any(isinstance(t, types.Array) for t in
                      (c.signature.return_type, *getattr(c.signature.return_type, "types", ())))]
    assert not returns, returns


def _warm_start_as_before(v, invm, cint, cflt, nc, wkeys, wr, nw, skip_zero=False):
    """The warm start as it was before match_rows (the row after the last match, else a dict of
    the memory), every matched impulse pushed, in contact order: the bits to keep (skip_zero:
    zero impulses not pushed, whatever v holds)."""
    rows = {int(k): i for i, k in enumerate(wkeys[:nw])}
    last = -1
    for c in range(nc):
        key = int(L.contact_key(cint[c, L.A], cint[c, L.B], cint[c, L.FID], v.shape[0]))
        k = last + 1 if last + 1 < nw and wkeys[last + 1] == key else rows.get(key, -1)
        cflt[c, L.RN], cflt[c, L.RT] = (wr[k, 0], wr[k, 1]) if k >= 0 else (0.0, 0.0)
        if k >= 0:
            last = k
            if not (skip_zero and wr[k, 0] == 0.0 and wr[k, 1] == 0.0):
                impulse.apply_impulse(v, invm, cint, cflt, c, wr[k, 0], wr[k, 1])


@pytest.mark.parametrize("shares", [1, 3])
def test_warm_start_keeps_the_bits_of_every_push(paper_sample, shares):
    """warm_start and match_rows in `shares` shares of the rows (as threads search them) with
    warm_start_matched, on the memories of the test above, with v as it is and with a −0 in
    the velocity of a body whose contact's memory is a zero impulse: the same impulses and the
    same v, bit for bit, as every matched impulse pushed in contact order (catches a row found
    that is not the key's, a share that starts lost, and a zero push skipped where a −0 makes
    it change v)."""
    sim = build_run(paper_sample, RunParams())
    for _ in range(5):
        sim.step()
    n = int(sim.wcount[0])
    keys, r = sim.wkeys[:n].copy(), sim.wr[:n].copy()
    nc, v0 = _pre_warm(sim)
    rng = np.random.default_rng(1)
    keep = np.sort(rng.permutation(n)[: int(0.9 * n)])
    a, b, _ = L.split_key(keys, sim.q.shape[0])
    counts = np.bincount(np.concatenate([a, b]), minlength=sim.q.shape[0])
    body = np.flatnonzero(sim.kind == L.GRAIN)[counts[sim.kind == L.GRAIN].argmax()]
    r_zero = r.copy()           # the grain with the most contacts: its memory made zero
    r_zero[(a == body) | (b == body)] = 0.0               # impulses, its velocity −0
    v_neg = v0.copy()
    v_neg[body] = -0.0
    skipped, f = v_neg.copy(), sim.cflt.copy()
    _warm_start_as_before(skipped, sim.invm, sim.cint, f, nc, keys, r_zero, n, skip_zero=True)
    pushed = v_neg.copy()
    _warm_start_as_before(pushed, sim.invm, sim.cint, f, nc, keys, r_zero, n)
    assert not np.array_equal(skipped.view(np.int64), pushed.view(np.int64))  # the case bites
    cases = {"contact order": (keys, r, v0), "reversed": (keys[::-1], r[::-1], v0),
             "a tenth gone": (keys[keep], r[keep], v0), "a −0 in v": (keys, r_zero, v_neg)}
    for name, (wk, wr, v_start) in cases.items():
        wk, wr = np.ascontiguousarray(wk), np.ascontiguousarray(wr)
        want_v, want_f = v_start.copy(), sim.cflt.copy()
        _warm_start_as_before(want_v, sim.invm, sim.cint, want_f, nc, wk, wr, len(wk))
        got_v, got_f = v_start.copy(), sim.cflt.copy()
        if shares == 1:
            solve.warm_start(got_v, sim.invm, sim.cint, got_f, nc, wk, wr, len(wk))
        else:
            found = np.empty(nc, np.int64)
            for k in range(shares):
                solve.match_rows(sim.cint, got_f, k * nc // shares, (k + 1) * nc // shares, wk,
                                 wr, len(wk), sim.q.shape[0], found)
            solve.warm_start_matched(got_v, sim.invm, sim.cint, got_f, nc, wk, wr, len(wk), found)
        assert np.array_equal(got_f[:nc].view(np.int64), want_f[:nc].view(np.int64)), name
        assert np.array_equal(got_v.view(np.int64), want_v.view(np.int64)), name


@pytest.mark.parametrize("shares", [1, 2])
def test_the_warm_starts_search_finds_its_way_back_after_a_jump(paper_sample, shares):
    """match_rows on a memory with 70 rows of keys no contact has inserted in its first half
    (contacts gone since the last step: every later row 70 further on, and a second share's
    start 70 off its own): every contact still found without the table (catches a search that
    moves only on a hit, which then misses every later contact; it is the table that finds
    them then, with the same bits but ten times the time)."""
    sim = build_run(paper_sample, RunParams())
    for _ in range(5):
        sim.step()
    n = int(sim.wcount[0])
    keys, r = sim.wkeys[:n].copy(), sim.wr[:n].copy()
    nc, _ = _pre_warm(sim)
    nb = sim.q.shape[0]
    current = L.contact_key(sim.cint[:nc, L.A], sim.cint[:nc, L.B], sim.cint[:nc, L.FID], nb)
    held = np.isin(current, keys)             # the contacts the memory holds (not the new ones)
    assert held.mean() > 0.9
    gone = L.contact_key(np.zeros(70, np.int64), np.arange(70) + nb // 2, np.full(70, 5), nb)
    gone = gone[~np.isin(gone, keys)]
    at = n // 4
    wk = np.concatenate([keys[:at], gone, keys[at:]])
    wr = np.concatenate([r[:at], np.zeros((len(gone), 2)), r[at:]])
    found = np.empty(nc, np.int64)
    cflt = sim.cflt.copy()
    for k in range(shares):
        solve.match_rows(sim.cint, cflt, k * nc // shares, (k + 1) * nc // shares, wk, wr,
                         len(wk), nb, found)
    from incore.mechanics.memory import MATCH_WINDOW
    assert len(gone) > MATCH_WINDOW
    assert (found[held] != solve.MISS).all(), f"{int((found[held] == solve.MISS).sum())} misses"
    assert np.array_equal(wk[found[held]], current[held]) and (found[~held] == solve.MISS).all()

