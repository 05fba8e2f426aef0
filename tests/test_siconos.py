"""The FCLIB export (incore/mechanics/problem.py, incore/experiment/fclib.py, `--fclib-every`)
and Siconos on the exported problems (siconos_scripts/solve_fclib.py via
studies/running/siconos_engine.py).

The export tests always run. The Siconos ones are marked `siconos` and skipped, with the
install command as the reason, when Debian's python3 has no Siconos (CI installs it). They share
problems exported once per session from the packaged seed-0 packing: at 5 Hz an impact (t =
0.01 s, wall D falling in at 0.7 m/s), an unjamming (t = 0.24 s) and a jammed step (t = 0.305 s),
and at 50 Hz the first step and t = 0.02 s, each solved twice by incore from the same state: at
the default accuracy (Quad 1.666e-4 from sweep 200, error_tol 1e-4) and tightly (error_tol 1e-8, max_iter 20000).
With VIBRO_SICONOS_REPORT=FILE.json the comparison is also written there.
"""
from __future__ import annotations

import copy
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.sparse as sp

import incore
from incore.experiment import fclib
from incore.experiment.box import build_run
from incore.experiment.params import LATER_FIELDS, RunParams, without_later_defaults
from incore.experiment.rundir import check_out, execute, params_record
from incore.experiment.sample import load_sample
from incore.mechanics.layout import P_ETOL, P_MAXIT, ST_ERROR, WNN, WNT, WTT
from incore.mechanics.problem import ProblemError, check_blocks, local_problem, natural_map_error
from incore.mechanics.system import MAT_HWALL, Grain, Simulation, Wall
from studies.running.siconos_engine import (INSTALL_HINT, compare, siconos_available, solve_fclib)
from studies.running.study import run_key

from clitools import vibro_main

REPO = Path(__file__).resolve().parents[1]
SAMPLE = Path(incore.__file__).resolve().parent / "data" / "paper_box_seed0.json"
needs_siconos = pytest.mark.needs("siconos")     # conftest: skipped without it, failed in CI
TIGHT = dict(error_tol=1e-9, max_iter=200000)     # the jammed step stalls near 1e-8
# step numbers, h = 2.5e-4 s. The jammed step is one whose tight solve converges: of the jammed
# steps 1160, 1170, …, 1310 of this run about half stall at 1e-8–3e-7 within 200,000 sweeps, in
# plain sweeps as with the Chebyshev semi-iteration (measured at bfed113; 1200, the step before
# it, stalls at 6.8e-8 in both); 1220 converges in 16,855. The unjamming step is one on which
# Siconos's NSGS converges within SICONOS_MAX_ITER: since the local solve took W's inverses
# (38de832), of the steps 960–1040 of the unjamming (wall D leaving at 3–53 mm/s) only 960 does
# (9e-12); on the others NSGS stops at 2.5e-8–1e-7, where its answer is no longer much closer to
# the tight one than to the default (1000: 2.7e-5 against 1.5e-4 m/s, and 980: 6.4e-6 against
# 2.2e-5, fail the check below).
CASES = {5.0: {"impact": 40, "unjamming": 960, "jammed": 1220},
         50.0: {"first_50hz": 1, "t0.02_50hz": 80}}


def tiny_pile(steps=30, n=3):
    """n ≤ 3 squares on a floor (two side by side, one on top): small hyperstatic problems."""
    sq = np.array([[-0.02, -0.02], [0.02, -0.02], [0.02, 0.02], [-0.02, 0.02]])
    inertia = 4.3 * 0.04 ** 2 / 6
    grains = [Grain(sq, 0.0, 0.02, 0.0, 4.3, inertia), Grain(sq, 0.0405, 0.02, 0.0, 4.3, inertia),
              Grain(sq, 0.02, 0.0602, 0.0, 4.3, inertia)]
    sim = Simulation(grains[:n], [Wall("floor", (0.0, 0.0), (0.0, 1.0), MAT_HWALL)])
    for _ in range(steps):
        sim.step()
    return sim


@pytest.fixture(scope="module")
def box_at_impact():
    sim = build_run(load_sample(SAMPLE), RunParams())
    for _ in range(40):
        sim.step()
    return sim


# --------------------------------------------------------------------------- W, q, r, u
@pytest.mark.parametrize("which", ["box", "tiny"])
def test_exported_W_is_H_Minv_Ht_with_the_kernels_blocks(which, box_at_impact):
    sim = box_at_impact if which == "box" else tiny_pile()
    p = local_problem(sim)
    nc = sim.nc
    assert nc > 0 and p.W.shape == (2 * nc, 2 * nc)
    # the diagonal 2×2 blocks are the kernels' W_αα
    Wd = p.W.toarray()
    cf = sim.cflt[:nc]
    blocks = np.array([[Wd[2 * c, 2 * c], Wd[2 * c, 2 * c + 1], Wd[2 * c + 1, 2 * c + 1]]
                       for c in range(nc)])
    np.testing.assert_allclose(blocks, cf[:, [WNN, WNT, WTT]], rtol=1e-12, atol=1e-14)
    # H M⁻¹ Hᵀ, symmetric to the bit, positive semi-definite
    H = p.H.toarray()
    np.testing.assert_allclose(Wd, H @ np.diag(sim.invm.ravel()) @ H.T, rtol=0, atol=1e-13 * np.abs(Wd).max())
    assert (Wd == Wd.T).all()
    ev = np.linalg.eigvalsh(Wd)
    assert ev.min() >= -1e-12 * ev.max()
    # incore's answer: u = W r + q to round-off, and the error is the kernels'
    np.testing.assert_allclose(p.u, p.W @ p.r + p.q, rtol=0, atol=1e-12 * max(1.0, np.abs(p.u).max()))
    assert natural_map_error(p.W, p.q, p.mu, p.r) == pytest.approx(sim.stats[ST_ERROR], rel=1e-8, abs=1e-15)


def test_a_block_that_disagrees_with_the_kernels_is_refused(box_at_impact):
    p = local_problem(box_at_impact)
    cflt = box_at_impact.cflt.copy()
    cflt[3, WNT] += 1e-6 * cflt[3, WNN]
    with pytest.raises(ProblemError, match="contact 3"):
        check_blocks(p.W, cflt, box_at_impact.nc)


# --------------------------------------------------------------------------- the HDF5 file
def test_fclib_layout_and_read_back_bit_for_bit(box_at_impact, tmp_path):
    sim = box_at_impact
    p = local_problem(sim)
    path = tmp_path / "step.hdf5"
    info = {"run": "box", "t": sim.t, "step": sim.steps, "error": float(sim.stats[ST_ERROR])}
    fclib.write_problem(path, p, info, RunParams(), [w.name for w in sim.walls])
    nc, m = sim.nc, 2 * sim.nc
    with h5py.File(path, "r") as f:
        loc = f["fclib_local"]
        for name, val in (("spacedim", 2), ("W/m", m), ("W/n", m), ("W/nz", -1), ("W/nzmax", p.W.nnz)):
            assert loc[name].dtype == np.int32 and loc[name].shape == (1,), name
            assert int(loc[name][0]) == val, name
        assert loc["W/p"].dtype == np.int32 and loc["W/p"].shape == (m + 1,)
        assert loc["W/i"].dtype == np.int32 and loc["W/i"].shape == (p.W.nnz,)
        assert loc["W/x"].dtype == np.float64 and loc["W/x"].shape == (p.W.nnz,)
        assert loc["vectors/q"].shape == (m,) and loc["vectors/mu"].shape == (nc,)
        for name in ("title", "description", "math_info"):
            ds = loc["info"][name]
            tid = ds.id.get_type()
            assert ds.shape == () and tid.get_strpad() == h5py.h5t.STR_NULLTERM
            assert tid.get_cset() == h5py.h5t.CSET_ASCII
            assert tid.get_size() == len(ds[()].rstrip(b"\0")) + 1
        assert "N s" in loc["info/description"][()].decode() and "m/s" in loc["info/description"][()].decode()
        assert loc["info"].attrs["step"] == sim.steps and loc["info"].attrs["t"] == sim.t
        assert f["solution/r"].shape == (m,) and f["solution/u"].shape == (m,)
        assert "v" not in f["solution"] and "l" not in f["solution"]
    d = fclib.read_problem(path)
    assert isinstance(d["W"], sp.csc_matrix)
    for a, b in ((d["W"].indptr, p.W.indptr), (d["W"].indices, p.W.indices), (d["W"].data, p.W.data),
                 (d["q"], p.q), (d["mu"], p.mu), (d["r"], p.r), (d["u"], p.u)):
        assert a.tobytes() == b.astype(a.dtype).tobytes()
    assert d["info"]["run"] == "box" and d["info"]["step"] == sim.steps
    assert d["info"]["title"].startswith("vibro")
    assert d["contacts"]["walls"] == ["floor", "left", "right", "lid"]
    np.testing.assert_array_equal(d["contacts"]["a"], p.a)
    # the same problem written twice gives the same bytes
    fclib.write_problem(tmp_path / "again.hdf5", p, info, RunParams(), [w.name for w in sim.walls])
    assert (tmp_path / "again.hdf5").read_bytes() == path.read_bytes()
    assert not [q for q in tmp_path.iterdir() if q.name.endswith(".tmp")]


@pytest.mark.parametrize("nz", [5, -2])
def test_reader_takes_fclibs_other_matrix_forms(tmp_path, nz):
    A = sp.random(6, 6, density=0.4, random_state=1, format="csr")
    A = A + A.T
    with h5py.File(tmp_path / "m.hdf5", "w") as f:
        g = f.create_group("W")
        if nz >= 0:
            c = A.tocoo()
            nz = c.nnz
            vals = (nz, 6, 6, nz, c.row, c.col, c.data)
        else:
            vals = (A.nnz, 6, 6, -2, A.indptr, A.indices, A.data)
        for k, v in zip(("nzmax", "m", "n", "nz"), vals[:4]):
            g.create_dataset(k, data=np.array([v], np.int32))
        g.create_dataset("p", data=np.asarray(vals[4], np.int32))
        g.create_dataset("i", data=np.asarray(vals[5], np.int32))
        g.create_dataset("x", data=vals[6])
    with h5py.File(tmp_path / "m.hdf5", "r") as f:
        np.testing.assert_array_equal(fclib.read_matrix(f["W"]).toarray(), A.toarray())


# --------------------------------------------------------------------------- in a run
def test_due_marks_the_first_step_at_or_after_each_multiple():
    h = 2.5e-4
    t = np.cumsum(np.full(400, h))          # round-off as the step accumulates it
    t0 = np.concatenate([[0.0], t[:-1]])
    steps = [k + 1 for k in range(400) if fclib.due(t0[k], t[k], 0.01, h)]
    assert steps == [1, 40, 80, 120, 160, 200, 240, 280, 320, 360, 400]
    assert [k + 1 for k in range(8) if fclib.due(t0[k], t[k], 1e-4, h)] == list(range(1, 9))
    assert [k + 1 for k in range(400) if fclib.due(t0[k], t[k], 0.0101, h)][:3] == [1, 41, 81]


class Interrupt:
    def __init__(self, after):
        self.after = after

    def __call__(self, done, total):
        if done >= self.after:
            raise KeyboardInterrupt


def test_run_writes_fclib_files_that_survive_a_resume(tmp_path):
    sample = load_sample(SAMPLE)
    run = RunParams(duration=0.05, fclib_every=0.01)
    ref = tmp_path / "ref" / "run"
    ref.parent.mkdir()
    info = execute(sample, run, ref, sample_path=SAMPLE)
    names = sorted(p.name for p in (ref / "fclib").iterdir())
    assert names == [f"step_{s:07d}.hdf5" for s in (1, 40, 80, 120, 160, 200)]
    assert info["fclib_files"] == 6
    assert json.loads((ref / "params.json").read_text())["params"]["fclib_every"] == 0.01
    d = fclib.read_problem(ref / "fclib" / "step_0000080.hdf5")
    assert d["info"]["run"] == "run" and d["info"]["step"] == 80
    assert d["info"]["t"] == pytest.approx(0.02)

    dd = tmp_path / "resumed" / "run"
    dd.parent.mkdir()
    with pytest.raises(KeyboardInterrupt):
        execute(sample, run, dd, sample_path=SAMPLE, progress=Interrupt(100), checkpoint_every=0)
    written = {p.name: p.stat().st_mtime_ns for p in (dd / "fclib").iterdir()}
    assert "step_0000040.hdf5" in written and "step_0000200.hdf5" not in written
    (dd / "fclib" / ".step_0000120.hdf5.abcd1234.tmp").write_bytes(b"killed")
    info = execute(sample, run, dd, sample_path=SAMPLE)
    assert info["resumed"] and info["fclib_files"] == 6
    assert sorted(p.name for p in (dd / "fclib").iterdir()) == names
    assert (dd / "fclib" / "step_0000001.hdf5").stat().st_mtime_ns == written["step_0000001.hdf5"]
    for n in names:   # bit-identical to the uninterrupted run
        assert (dd / "fclib" / n).read_bytes() == (ref / "fclib" / n).read_bytes(), n
    assert (dd / "timeseries.csv").read_bytes() == (ref / "timeseries.csv").read_bytes()


def test_the_new_field_changes_no_key_and_no_finished_folder(tmp_path):
    # every field added later at the value that means "as before" (chebyshev's default is not:
    # the semi-iteration is another solver, its runs get other keys)
    before = RunParams(**LATER_FIELDS)
    params = dataclasses.asdict(before)
    old = {k: v for k, v in params.items() if k not in LATER_FIELDS}   # a params.json of before
    assert run_key("incore", params) == run_key("incore", old)
    assert without_later_defaults(params) == old
    assert run_key("incore", dataclasses.asdict(RunParams(**dict(LATER_FIELDS, fclib_every=0.1)))) \
        != run_key("incore", params)
    assert run_key("incore", dataclasses.asdict(RunParams(**dict(LATER_FIELDS, chebyshev=0.95)))) \
        != run_key("incore", params)
    sample = load_sample(SAMPLE)
    rec = params_record(before, sample)
    out = tmp_path / "run"
    out.mkdir()
    (out / "params.json").write_text(json.dumps(dict(rec, params=old)))
    (out / "DONE").write_text("")
    assert check_out(out, rec) == "done"
    with pytest.raises(ValueError, match="other parameters"):
        check_out(out, params_record(RunParams(**dict(LATER_FIELDS, fclib_every=0.1)), sample))


def test_cli_fclib_flag(tmp_path):
    def vibro(*args):          # in this process (clitools.vibro_main)
        return vibro_main(*args)
    help_ = vibro("run", "--help")
    assert "--fclib-every" in help_.stdout and "FCLIB" in help_.stdout
    bad = vibro("run", "--engine", "yade", "--fclib-every", "0.01", "--out", str(tmp_path / "y"))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "incore" in bad.stderr and not (tmp_path / "y").exists()
    neg = vibro("run", "--fclib-every", "-1", "--out", str(tmp_path / "n"))
    assert neg.returncode == 2 and not (tmp_path / "n").exists()
    from studies.running.yade_engine import execute_yade
    with pytest.raises(ValueError, match="incore"):
        execute_yade(load_sample(SAMPLE), RunParams(fclib_every=0.1), tmp_path / "y2")
    assert not (tmp_path / "y2").exists()


@needs_siconos
@pytest.mark.siconos
def test_check_run_on_a_run_directory(tmp_path):
    out = tmp_path / "run"
    execute(load_sample(SAMPLE), RunParams(duration=0.0005, fclib_every=0.01), out)
    proc = subprocess.run([sys.executable, "-m", "studies.running.siconos_engine", str(out),
                           "--max-iter", "200"], capture_output=True, text=True, cwd=REPO,
                          env=dict(os.environ, PYTHONPATH=str(REPO)), timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert len(proc.stdout.strip().splitlines()) == 1 and "NSGS" in proc.stdout
    rows = json.loads((out / "fclib" / "siconos.json").read_text())["comparisons"]
    assert len(rows) == 1 and set(rows[0]) == {"nsgs", "lemke"}
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = subprocess.run([sys.executable, "-m", "studies.running.siconos_engine", str(empty)],
                          capture_output=True, text=True, cwd=REPO,
                          env=dict(os.environ, PYTHONPATH=str(REPO)), timeout=600)
    assert proc.returncode == 2 and "--fclib-every" in proc.stderr


# --------------------------------------------------------------------------- Siconos
def export_cases(out: Path) -> dict:
    """For each case, the step solved from the same state at the default accuracy and tightly."""
    files = {}
    sample = load_sample(SAMPLE)
    for nu, cases in CASES.items():
        sim = build_run(sample, RunParams(nu=nu))
        for name, step in sorted(cases.items(), key=lambda kv: kv[1]):
            while sim.steps < step - 1:
                sim.step()
            tight = copy.deepcopy(sim)
            tight.par[P_ETOL], tight.par[P_MAXIT] = TIGHT["error_tol"], TIGHT["max_iter"]
            tight.step()
            sim.step()
            for acc, s in (("default", sim), ("tight", tight)):
                files[name, acc] = fclib.write_step(out / f"{name}_{acc}", s, key=f"{name}-{acc}")
    return files


@pytest.fixture(scope="module")
def siconos_results(tmp_path_factory):
    if not siconos_available():
        pytest.skip(f"{INSTALL_HINT} [needs siconos]")
    out = tmp_path_factory.mktemp("fclib_cases")
    files = export_cases(out)
    rows = {}
    for acc, solvers in (("default", ()), ("tight", ("nsgs", "lemke"))):
        keys = [k for k in files if k[1] == acc]
        res = solve_fclib([files[k] for k in keys], tol=1e-12, max_iter=SICONOS_MAX_ITER,
                          solvers=solvers, timeout=900)
        for k, entry in zip(keys, res["problems"]):
            rows[k] = {"entry": entry, "problem": fclib.read_problem(entry["file"])}
    report = os.environ.get("VIBRO_SICONOS_REPORT")
    if report:
        out = {}
        for (case, acc), v in rows.items():
            e = v["entry"]
            out[f"{case}/{acc}"] = {"incore": e["incore"], "info": {
                k: e["info"][k] for k in ("t", "step", "error", "iterations", "converged")}}
            if acc == "tight":
                out[f"{case}/{acc}"].update(
                    nsgs=compare(v["problem"], e, "nsgs"), lemke=compare(v["problem"], e, "lemke"),
                    nsgs_vs_default=compare(rows[case, "default"]["problem"], e, "nsgs"))
        Path(report).write_text(json.dumps(out, indent=1, default=float))
    return rows


SICONOS_MAX_ITER = 5000      # Siconos's dense NSGS: ~0.4 ms a sweep here; 1e-12 is not reached


@needs_siconos
@pytest.mark.siconos
@pytest.mark.parametrize("n", [1, 3])
def test_siconos_on_small_piles(tmp_path, n):
    """One square on the floor (2 contacts: NSGS, Lemke, enumeration) and three (10: NSGS,
    Lemke): every solver's velocities are incore's, and so is the floor's total impulse (the
    pile's momentum balance), while the split between a grain's two contacts may differ."""
    sim = tiny_pile(n=n)
    path = fclib.write_step(tmp_path, sim, key=f"pile{n}")
    res = solve_fclib([path], tol=1e-12, max_iter=10000)
    entry = res["problems"][0]
    prob = fclib.read_problem(path)
    assert entry["fc2d_compute_error"] == "ctypes"
    assert entry["incore"]["error_incore_norm"] == pytest.approx(prob["info"]["error"], rel=1e-6, abs=1e-15)
    solvers = ("nsgs", "lemke", "enum") if sim.nc <= 8 else ("nsgs", "lemke")
    for solver in solvers:
        s = entry["solvers"][solver]
        assert s["error_incore_norm"] <= 1e-10, (solver, s)
        c = compare(prob, entry, solver)
        assert c["max_du_all"] <= 1e-9, (solver, c["max_du_all"])
        assert c["sum_rn_walls_siconos"]["floor"] == pytest.approx(c["sum_rn_walls_incore"]["floor"], rel=1e-8)


@needs_siconos
@pytest.mark.siconos
@pytest.mark.parametrize("case", [c for cs in CASES.values() for c in cs])
@pytest.mark.parametrize("acc", ["default", "tight"])
def test_siconos_error_of_incores_answer_is_incores_error(siconos_results, case, acc):
    e = siconos_results[case, acc]["entry"]
    assert e["fc2d_compute_error"] == "ctypes"
    # the same function. Measured absolute differences: at most 2e-17 at the defaults (errors
    # 1e-7 to 5e-5), 1e-13 on the tight answers (errors 1e-9, where the round-off of u after
    # thousands of sweeps counts); pytest.approx(rel=1e-6) allowed its default abs of 1e-12, a
    # relative 1e-3 on errors of 1e-9
    bound = 1e-16 if acc == "default" else 5e-13
    assert abs(e["incore"]["error_incore_norm"] - e["info"]["error"]) <= bound
    # u is read from the body velocities, which carry Σ M⁻¹ Hᵀ Δr summed over every sweep: after
    # the tight solves' thousands of sweeps their round-off drift reaches ~3e-11 m/s (impact
    # velocities ~1 m/s); a few hundred sweeps stay below 1e-12
    bound = 1e-10 if acc == "tight" else 1e-12
    assert e["incore"]["u_minus_Wr_q"] <= bound


@needs_siconos
@pytest.mark.siconos
@pytest.mark.parametrize("case", [c for cs in CASES.values() for c in cs])
def test_siconos_and_incore_velocities_agree(siconos_results, case):
    v = siconos_results[case, "tight"]
    tight = compare(v["problem"], v["entry"], "nsgs")
    default = compare(siconos_results[case, "default"]["problem"], v["entry"], "nsgs")
    print(f"\n{case}: nc {tight['nc']}, incore error {tight['incore_error']:.2e} (default "
          f"{default['incore_error']:.2e}); Siconos NSGS {tight['solver_iterations']} sweeps, "
          f"{tight['solver_time_s']:.1f} s, error {tight['solver_error']:.1e}; max |Δu| active "
          f"{tight['max_du_active']:.2e} m/s (default {default['max_du_active']:.2e}); "
          f"Σ r_n walls incore {tight['sum_rn_walls_incore']} Siconos "
          f"{tight['sum_rn_walls_siconos']}; statuses incore {tight['status_counts_incore']} "
          f"Siconos {tight['status_counts_siconos']}")
    if case == "jammed":
        # Siconos's NSGS is far from converged on the jammed (hyperstatic) step at 5000 sweeps
        # (1.2e-5): here incore's answer is the more accurate one by Siconos's own measure. The
        # converged comparison is test_jammed_step_against_a_converged_siconos.
        assert tight["incore_error"] < tight["solver_error_incore_norm"]
        return
    # the velocities agree as closely as the two answers' errors allow: max |Δu| over the active
    # contacts is 18 to 55 times the sum of the errors (impact 4.5e-7 m/s for 1.4e-8,
    # unjamming 4.4e-8 for 1.2e-9, 50 Hz first step 3.7e-5 for 6.7e-7 where NSGS stops short at
    # 5000 sweeps, t = 0.02 s 1.3e-7 for 7.5e-9), measured on the trajectories before 9f8b5f8; on
    # today's (the corner contacts moved every trajectory) the unjamming step's is 643 (6.4e-7 m/s
    # for 9.9e-10), and the unjamming step 960 of today's 1.1e-7 m/s for 9.5e-10 (120): how far two
    # near-exact answers may sit apart depends on the step's conditioning.
    # 2000 times leaves 3 times the largest seen; the default answer's |Δu| (2.5e-4) is 400 times
    # above the tight one's and is checked apart (below)
    errors = tight["solver_error_incore_norm"] + tight["incore_error"]
    assert tight["max_du_active"] <= DU_PER_ERROR * errors, (case, tight["max_du_active"], errors)
    assert default["max_du_active"] > 10 * tight["max_du_active"]
    assert tight["status_agreement"] >= 0.98


DU_PER_ERROR = 2000.0   # m/s of |Δu| per unit of natural-map error (normalised by ‖q‖ + 1)


@pytest.fixture(scope="module")
def jammed_reference(siconos_results):
    """Siconos's NSGS on the jammed step's tight problem, run to convergence (4.4e-10 after
    250 000 sweeps: 121 s of CPU on a free machine, 395 s beside three other jobs)."""
    v = siconos_results["jammed", "tight"]
    res = solve_fclib([v["entry"]["file"]], tol=1e-10, max_iter=250000, solvers=("nsgs",),
                      timeout=1500)
    return v["problem"], res["problems"][0]


@needs_siconos
@pytest.mark.siconos
@pytest.mark.slow
def test_jammed_step_against_a_converged_siconos(jammed_reference):
    """A jammed (hyperstatic, frictional) packing's local problem has more than one solution,
    and incore's tight answer (error 9.9e-10) and a converged Siconos (4.4e-10) are two of
    them. Measured (docs/validation/testing.md; step 1200 under the earlier defaults, the step
    is now 1220: see CASES): the normal velocities of 147 of the 150 active
    contacts agree to 1e-8 m/s; three contacts carry impulse in one answer and open at 5e-5 to
    7e-5 m/s in the other; Σ r_n per wall agrees to 0.21-0.96 %; the statuses of 96.9 % of the
    contacts. The bounds hold those with a margin: a wrong answer (or a Siconos stopped short,
    5000 sweeps: walls 10 % off) fails."""
    problem, entry = jammed_reference
    c = compare(problem, entry, "nsgs")
    assert c["solver_error_incore_norm"] <= 1e-9 and c["incore_error"] <= 2e-9
    s = entry["solvers"]["nsgs"]
    r_i, u_i, r_s, u_s = problem["r"], problem["u"], np.asarray(s["r"]), np.asarray(s["u"])
    active = (r_i[0::2] > 0) | (r_s[0::2] > 0)
    du_n = np.abs(u_i[0::2] - u_s[0::2])[active]
    assert (du_n <= 1e-6).mean() >= 0.95, np.sort(du_n)[-10:]
    assert du_n.max() <= 1e-3, du_n.max()
    for wall, rn in c["sum_rn_walls_siconos"].items():
        assert c["sum_rn_walls_incore"][wall] == pytest.approx(rn, rel=0.03, abs=1e-9), wall
    assert c["status_agreement"] >= 0.95, c["status_table"]
