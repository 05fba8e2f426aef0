"""A big packing made of copies of a prepared one, to measure the solver at scale before a real
packing of that size exists (issue 12).

`tile_sample(sample, nx, ny)` places nx × ny copies of the sample's grains side by side: along x
one box width apart (the copies meet where the left and right walls were), along y one packing
height apart (the highest grain point, `top`, plus a 0.1 mm gap, so a copy rests on the one below
it instead of falling through the lid's gap). The box is nx widths wide, its lid (ny − 1) pitches
above the original. The settled force network comes along: every grain–grain impulse is copied
into every tile, a grain–wall impulse only into the tiles along that wall. Not a prepared packing
(the copies' seams are not settled), but a valid sample.json that `validate_sample` accepts and a
run starts warm from; 95 grains tiled 10 × 10 give 9,500 grains in 4.0 m × 2.2 m, the size a
9,500-grain packing compacts to.
"""
from __future__ import annotations

import math

SEAM_GAP = 1.0e-4    # m between a tile's highest point and the floor line of the tile above


def _top(sample: dict) -> float:
    if "top" in sample:
        return float(sample["top"])
    return max(g["y"] + max(math.sin(g["theta"]) * x + math.cos(g["theta"]) * y
                            for x, y in g["vertices"]) for g in sample["grains"])


def tile_sample(sample: dict, nx: int, ny: int) -> dict:
    """nx × ny copies of a sample's grains in one box (module docstring); tile (ix, iy) holds
    grains (iy·nx + ix)·n … + n − 1 of the result, n the sample's number of grains."""
    if not (isinstance(nx, int) and isinstance(ny, int) and nx >= 1 and ny >= 1):
        raise ValueError(f"tiles must be whole numbers >= 1, got {nx} x {ny}")
    n = len(sample["grains"])
    w0 = float(sample["box"]["width"])
    h0 = float(sample["box"]["height"])
    pitch = _top(sample) + SEAM_GAP
    tiles = [(ix, iy) for iy in range(ny) for ix in range(nx)]
    grains = [dict(g, x=g["x"] + ix * w0, y=g["y"] + iy * pitch)
              for ix, iy in tiles for g in sample["grains"]]
    names = [w["name"] for w in sample["walls"]]
    walls = []
    for w in sample["walls"]:
        p = list(w["point"])
        if w["name"] == "right":
            p[0] += (nx - 1) * w0
        elif w["name"] == "lid":
            p[1] += (ny - 1) * pitch
        walls.append(dict(w, point=p))
    height = h0 + (ny - 1) * pitch
    cv = dict(sample["control_volume"])
    cv["xmax"] = float(cv["xmax"]) + (nx - 1) * w0
    cv["ymax"] = float(cv["ymax"]) + (ny - 1) * pitch
    big = {"format": sample["format"], "grains": grains, "walls": walls,
           "box": {"width": nx * w0, "height": height}, "control_volume": cv,
           "top": _top(sample) + (ny - 1) * pitch,
           "tiled": {"nx": nx, "ny": ny, "from_grains": n, "pitch": [w0, pitch]}}
    if "impulses" in sample:
        big["impulses"] = _tile_impulses(sample["impulses"], n, names, tiles, nx, ny)
    return big


def _tile_impulses(rec: dict, n: int, names: list, tiles: list, nx: int, ny: int) -> dict:
    along = {"floor": lambda ix, iy: iy == 0, "left": lambda ix, iy: ix == 0,
             "right": lambda ix, iy: ix == nx - 1, "lid": lambda ix, iy: iy == ny - 1}
    big_n = n * len(tiles)
    out = {k: [] for k in ("a", "b", "fid", "rn", "rt")}
    for t, (ix, iy) in enumerate(tiles):
        for a, b, fid, rn, rt in zip(rec["a"], rec["b"], rec["fid"], rec["rn"], rec["rt"]):
            if a >= n:                     # a wall is always A
                if not along[names[a - n]](ix, iy):
                    continue
                a2 = big_n + (a - n)
            else:
                a2 = a + t * n
            for k, val in zip(out, (a2, b + t * n, fid, rn, rt)):
                out[k].append(val)
    for k in ("dt", "features"):
        if k in rec:
            out[k] = rec[k]
    return out
