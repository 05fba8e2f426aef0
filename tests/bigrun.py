"""A big run directory made from a small one, for sizing the views (VTK, animations).

`tile_run(src, dst, nx, ny)` copies the grains of run SRC nx × ny times side by side in a box
nx times wider and ny times taller, every tile's snapshots those of SRC shifted by the tile's
offset (so 95 grains tiled 10 × 10 are 9,500 grains moving as the real run did); grain–grain
contacts are copied within each tile, a grain–wall contact only in the tiles along that wall
(the others are dropped: there is no wall there). No physics: a synthetic packing the readers
cannot tell from a run (sample.json, snapshots.npz, timeseries.csv as SRC's).

With jitter (the default) every tile's floats are changed in their last digits (positions and
contact points by ~1e-9 m, velocities and forces by ~1e-9 relative, normals turned by ~1e-9
rad): the pictures are the same, but no tile repeats another's bytes, which a compressor would
otherwise find and make the files of the big run look smaller than a real one's.

    python tests/bigrun.py SRC DST [NX NY]      # default 10 × 10
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np


def tile_run(src, dst, nx: int = 10, ny: int = 10, jitter: bool = True) -> Path:
    src, dst = Path(src), Path(dst)
    rng = np.random.default_rng(0)
    eps = (lambda shape: 1e-9 * rng.standard_normal(shape)) if jitter else np.zeros
    dst.mkdir(parents=True, exist_ok=False)
    s = json.loads((src / "sample.json").read_text())
    w0, h0 = float(s["box"]["width"]), float(s["box"]["height"])
    n = len(s["grains"])
    tiles = [(ix, iy) for iy in range(ny) for ix in range(nx)]
    grains = []
    for ix, iy in tiles:
        for g in s["grains"]:
            grains.append(dict(g, x=g["x"] + ix * w0, y=g["y"] + iy * h0))
    walls = []
    for w in s["walls"]:
        p = list(w["point"])
        if w["name"] == "right":
            p[0] += (nx - 1) * w0
        if w["name"] == "lid":
            p[1] += (ny - 1) * h0
        walls.append(dict(w, point=p))
    big = {"grains": grains, "walls": walls,
           "box": {"width": nx * w0, "height": ny * h0}, "format": s.get("format")}
    (dst / "sample.json").write_text(json.dumps(big))

    with np.load(src / "snapshots.npz") as z:
        a = {k: z[k] for k in z.files}
    names = [w["name"] for w in s["walls"]]
    shift = (nx - 1) * w0
    q = np.concatenate([a["q"] + [ix * w0, iy * h0, 0.0] for ix, iy in tiles], axis=1)
    q = q + eps(q.shape)
    v = np.concatenate([a["v"]] * len(tiles), axis=1)
    v = v * (1 + eps(v.shape))
    off = a["contact_offset"]
    keys = ("a", "b", "px", "py", "nx", "ny", "fn", "ft", "status")
    out = {k: [] for k in keys}
    counts = []
    for i in range(len(a["t"])):
        sl = slice(off[i], off[i + 1])
        c = {k: a[k][sl] for k in keys}
        wall = c["a"] >= n
        wname = np.array([names[k - n] if w else "" for k, w in zip(c["a"], wall)])
        total = 0
        for t, (ix, iy) in enumerate(tiles):
            keep = ~wall | ((wname == "floor") & (iy == 0)) | ((wname == "left") & (ix == 0)) \
                | ((wname == "right") & (ix == nx - 1)) | ((wname == "lid") & (iy == ny - 1))
            ca = np.where(wall, c["a"] - n + n * len(tiles), c["a"] + t * n)[keep]
            out["a"].append(ca)
            out["b"].append((c["b"] + t * n)[keep])
            out["px"].append((c["px"] + ix * w0)[keep])
            out["py"].append((c["py"] + iy * h0)[keep])
            for k in ("nx", "ny", "fn", "ft", "status"):
                out[k].append(c[k][keep])
            total += int(keep.sum())
        counts.append(total)
    arr = {k: np.concatenate(vv) for k, vv in out.items()}
    for k in ("px", "py"):
        arr[k] = arr[k] + eps(arr[k].shape)
    for k in ("fn", "ft"):
        arr[k] = arr[k] * (1 + eps(arr[k].shape))
    turn = eps(arr["nx"].shape)
    arr["nx"], arr["ny"] = (arr["nx"] * np.cos(turn) - arr["ny"] * np.sin(turn),
                            arr["nx"] * np.sin(turn) + arr["ny"] * np.cos(turn))
    np.savez(dst / "snapshots.npz", t=a["t"], q=q, v=v, wall_x=a["wall_x"] + shift,
             contact_offset=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), **arr)
    shutil.copy(src / "timeseries.csv", dst / "timeseries.csv")
    return dst


if __name__ == "__main__":
    args = sys.argv[1:]
    if len(args) not in (2, 4):
        sys.exit(__doc__)
    nx, ny = (int(args[2]), int(args[3])) if len(args) == 4 else (10, 10)
    print(tile_run(args[0], args[1], nx, ny))
