"""The README's scale table: sequential and coloured NLGS, 1 and 2 threads, measured in one
process with the variants interleaved step by step (on a shared machine each sees the same load).

Two simulations of the same packing, S (sequential order) and C (coloured, 2 strips), advanced
in rounds S(1 thread), C(1), S(1), C(2): medians per variant of the wall and CPU time per step,
per contact-sweep, sweeps, contacts, natural-map error; and the median over C's pairs of steps of
their cost ratio, 1 thread over 2 (CPU time sums the threads: only wall time can show a speed-up).

    python tests/scale_ab.py 95|950|9500|SAMPLE.json ROUNDS   # 9500: the packaged box tiled 10 × 10

The drive is the paper's (5 Hz, 2e4 N) as a force, or with `--stress` after the arguments its
stress on D (drive_scaling "stress": fmax × the sample's wall height / the paper's).
"""
import dataclasses
import json
import sys
import time
from importlib import resources
from pathlib import Path

import numba
import numpy as np

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.experiment.tile import tile_sample
from incore.mechanics.layout import ST_ERROR, ST_ITER, ST_NC, ST_THREADED


def measure(which: str, rounds: int, scaling: str = "force") -> dict:
    data = resources.files("incore").joinpath("data")
    if which.endswith(".json"):
        s = json.loads(Path(which).read_text())
    else:
        name = "box950_seed0.json" if which == "950" else "paper_box_seed0.json"
        s = json.loads(data.joinpath(name).read_text())
    if which == "9500":
        s = tile_sample(s, 10, 10)
    base = RunParams(drive_scaling=scaling).for_sample(s)[0]
    S = build_run(s, base)
    C = build_run(s, dataclasses.replace(base, nlgs_order="coloured"))
    S.adapt_threads = C.adapt_threads = False     # the counts this script sets
    for sim in (S, C):
        for _ in range(3):
            sim.step()
    rec = {k: [] for k in ("seq1", "col1", "col2")}

    def one(sim, threads, key):
        numba.set_num_threads(threads)
        c0, t0 = time.process_time(), time.perf_counter()
        st = sim.step()
        w, c = time.perf_counter() - t0, time.process_time() - c0
        rec[key].append((w * 1e3, c * 1e3, st[ST_ITER], st[ST_NC], st[ST_ERROR], st[ST_THREADED]))

    for _ in range(rounds):
        one(S, 1, "seq1")
        one(C, 1, "col1")
        one(S, 1, "seq1")
        one(C, 2, "col2")
    out = {"n_grains": len(s["grains"])}
    for k, v in rec.items():
        a = np.array(v)
        upd = a[:, 2] * a[:, 3]
        out[k] = {"ms_per_step": float(np.median(a[:, 0])), "cpu_ms": float(np.median(a[:, 1])),
                  "sweeps": float(a[:, 2].mean()), "contacts": float(a[:, 3].mean()),
                  "ns_per_cs": float(np.median(a[:, 0] / upd) * 1e6),
                  "cpu_ns_per_cs": float(np.median(a[:, 1] / upd) * 1e6),
                  "err_med": float(np.median(a[:, 4])), "err_max": float(a[:, 4].max()),
                  "threaded_per_sweep": float(a[:, 5].sum() / a[:, 2].sum())}
    c1, c2 = np.array(rec["col1"]), np.array(rec["col2"])
    ratio = (c1[:, 0] / (c1[:, 2] * c1[:, 3])) / (c2[:, 0] / (c2[:, 2] * c2[:, 3]))
    out["speedup_2_threads_median"] = float(np.median(ratio))
    out["speedup_quartiles"] = np.percentile(ratio, [25, 75]).tolist()
    return out


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--stress"]
    if len(args) != 2 or not (args[0] in ("95", "950", "9500") or args[0].endswith(".json")):
        sys.exit(__doc__)
    print(json.dumps(measure(args[0], int(args[1]), "stress" if "--stress" in sys.argv else "force")))
