"""Instructions of the step's stages under valgrind's callgrind: counts that the load of a
shared machine does not change (docs/performance/constant-factors.md).

    python scripts/stage_count.py save WHICH WARM STATE.npz [coloured]
    python scripts/stage_count.py count STATE.npz STEPS

WHICH: 95, 950 (the packaged boxes), 9500 (the paper box tiled 10 × 10) or a sample.json.
`save` runs WARM steps natively and keeps the state (q, v, t, the impulse memory); `count` runs
itself under `valgrind --tool=callgrind` and takes STEPS steps from that state stage by stage (studies.bench.staged_step: the same bits as the step), collecting
around each kernel call only (client requests, scripts/cgreq.c), one dump per call, less the
same call to a kernel that does nothing; prints one JSON object: per stage
(studies.bench.STAGES) the instructions of a step (mean over the steps), per contact, and for
NLGS per contact update. The counts are those of the kernels compiled for the CPU valgrind
emulates (a Haswell: numba compiles them for it natively first, where compiling is 50 times
faster), not of the host's own build: the same arithmetic, scheduled for another core.
"""
import ctypes
import json
import os
import re
import subprocess
import sys
import tempfile
from importlib import resources
from pathlib import Path

import numpy as np
from numba import njit

HERE = Path(__file__).resolve().parent


@njit(cache=True)
def null(*a):
    """A kernel that does nothing: what calling a kernel from Python costs."""
    return 0


def _with_null(stage, kernel, *args):
    null(*args)
    return kernel(*args), (0,)


def _sample(which):
    from incore.experiment.tile import tile_sample
    data = resources.files("incore").joinpath("data")
    if which.endswith(".json"):
        return json.loads(Path(which).read_text())
    s = json.loads(data.joinpath("box950_seed0.json" if which == "950" else
                                 "paper_box_seed0.json").read_text())
    return tile_sample(s, 10, 10) if which == "9500" else s


def _sim(which, order):
    from incore.experiment.box import build_run
    from incore.experiment.params import RunParams
    return build_run(_sample(which), RunParams(nlgs_order=order))


def save(which, warm, path, order="sequential"):
    sim = _sim(which, order)
    for _ in range(warm):
        sim.step()
    n = int(sim.wcount[0])
    np.savez(path, which=which, order=order, q=sim.q, v=sim.v, par=sim.par,
             wkeys=sim.wkeys[:n], wr=sim.wr[:n], steps=warm)


def load(path):
    """The simulation saved by `save`, as it was (the memory in its own order)."""
    z = np.load(path)
    sim = _sim(str(z["which"]), str(z["order"]))
    sim.q[:] = z["q"]
    sim.v[:] = z["v"]
    sim.par[:] = z["par"]
    n = len(z["wkeys"])
    if n > sim.cint.shape[0]:
        sim._alloc(n)
    sim.wkeys[:n] = z["wkeys"]
    sim.wr[:n] = z["wr"]
    sim.wcount[0] = n
    return sim


def _requests():
    lib = Path(tempfile.gettempdir()) / f"libcgreq-{os.getuid()}.so"
    if not lib.exists():
        subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-o", str(lib), str(HERE / "cgreq.c")],
                       check=True)
    cg = ctypes.CDLL(str(lib))
    cg.cg_toggle.argtypes = ()
    cg.cg_toggle.restype = None
    cg.cg_dump.argtypes = (ctypes.c_char_p,)
    cg.cg_dump.restype = None
    return cg


def inner(path, steps):
    """Under callgrind: the staged steps, each kernel call collected and dumped apart (named by
    its stage), then the same call made to a kernel that does nothing (dumped as "null"): the
    cost of calling a numba kernel from Python, subtracted from the stage."""
    from studies.bench import staged_step
    cg = _requests()

    def call(stage, kernel, *args):
        cg.cg_toggle()
        out = kernel(*args)
        cg.cg_toggle()
        cg.cg_dump(stage.encode())
        cg.cg_toggle()
        null(*args)
        cg.cg_toggle()
        cg.cg_dump(b"null")
        return out, (0,)

    staged_step(load(path), call)   # the first call of a kernel loads it from the cache (~10⁷
    cg.cg_dump(b"compiled")         # instructions): a step to load them all, not counted
    sim = load(path)
    rows = []
    for _ in range(steps):
        staged_step(sim, call)
        rows.append((float(sim.nc), float(sim.stats[2])))
    print(json.dumps(rows))


def _valgrind_cpu() -> dict:
    """NUMBA_CPU_NAME and NUMBA_CPU_FEATURES as the CPU valgrind emulates (a Haswell here):
    numba keys its cache on the CPU, so the kernels are compiled natively for that CPU first
    and valgrind finds them in the cache (else it compiles them itself, 50 times slower)."""
    code = ("import llvmlite.binding as b; print(b.get_host_cpu_name()); "
            "print(b.get_host_cpu_features().flatten())")
    out = subprocess.run(["valgrind", "--tool=none", "-q", sys.executable, "-c", code],
                         capture_output=True, text=True, check=True).stdout.split()
    return {"NUMBA_CPU_NAME": out[0], "NUMBA_CPU_FEATURES": out[1]}


def warm(path):
    """Natively, for the CPU of NUMBA_CPU_NAME: every kernel a staged step calls, and null."""
    from studies.bench import staged_step
    staged_step(load(path), _with_null)


def count(path, steps):
    from studies.bench import STAGES
    env = dict(os.environ, **_valgrind_cpu())
    subprocess.run([sys.executable, __file__, "_warm", path], env=env, check=True)
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run(["valgrind", "--tool=callgrind", "--collect-atstart=no",
                              f"--callgrind-out-file={tmp}/cg.out", sys.executable, __file__,
                              "_inner", path, str(steps)], capture_output=True, text=True,
                             env=env)
        if out.returncode != 0:
            sys.exit(out.stderr[-3000:])
        rows = json.loads(out.stdout.strip().splitlines()[-1])
        dumps = sorted(Path(tmp).glob("cg.out.*"), key=lambda p: int(p.name.rsplit(".", 1)[1]))
        per, counting, last, calls = {s: 0 for s in STAGES}, False, None, []
        for d in dumps:
            text = d.read_text(errors="replace")
            trig = re.search(r"^desc: Trigger: Client Request: (\S+)", text, re.M)
            tot = re.search(r"^(?:summary|totals): (\d+)", text, re.M)
            name, n = (trig.group(1) if trig else ""), (int(tot.group(1)) if tot else 0)
            if name == "compiled":
                counting = True
            elif counting and name in per:
                per[name] += n
                last = name
                calls.append([name, n])
            elif counting and name == "null":
                per[last] -= n
                calls[-1].append(n)
    nc = sum(r[0] for r in rows)
    upd = sum(r[0] * r[1] for r in rows)
    per["rest"] -= per["memory"]     # staged_step's memory is _finish's store_impulses again
    res = {"steps": steps, "contacts": nc / steps, "sweeps": upd / max(nc, 1.0),
           "stages": {s: {"instructions_per_step": per[s] / steps,
                          "per_contact": per[s] / max(upd if s == "nlgs" else nc, 1.0)}
                      for s in STAGES}}
    res["instructions_per_step"] = sum(per.values()) / steps
    res["calls"] = calls[:len(calls) // steps]   # the first step's kernel calls: (stage,
                                                 # instructions, those of the empty call)
    print(json.dumps(res))


if __name__ == "__main__":
    a = sys.argv[1:]
    if a and a[0] == "save":
        save(a[1], int(a[2]), a[3], a[4] if len(a) > 4 else "sequential")
    elif a and a[0] == "count":
        count(a[1], int(a[2]))
    elif a and a[0] == "_inner":
        inner(a[1], int(a[2]))
    elif a and a[0] == "_warm":
        warm(a[1])
    else:
        sys.exit(__doc__)
