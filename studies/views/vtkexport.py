"""A run as a ParaView time series: one `.pvd` collection, per snapshot three VTK XML files.

    RUN_DIR/vtk/run.pvd        all three parts per time step (ParaView shows a multiblock)
    RUN_DIR/vtk/grains.pvd     the grains alone     (colour by id, size_class, speed, ...)
    RUN_DIR/vtk/contacts.pvd   the contacts alone   (colour by fn, ft, status)
    RUN_DIR/vtk/walls.pvd      the walls alone
    RUN_DIR/vtk/{grains,contacts,walls}_NNNNN.vtu  one file per part and snapshot

The files are VTK XML UnstructuredGrid (.vtu) in ASCII, written by the small writer below with
17 significant digits, so the values read back are the recorded ones bit for bit. (.vtu rather
than .vtp PolyData: ParaView treats both alike, and .vtu is what meshio, a 0.2 MB reader, can
read in the tests; the VTK wheel that reads .vtp is 140 MB.) Coordinates are 3D with z = 0.

Cell data (SI units):
    grains    one VTK_POLYGON per grain: id, size_class (0, 1, 2 for d = 2.5, 3.75, 5 cm),
              diameter [m], velocity (vx, vy, 0) [m/s], speed [m/s], angular_velocity [rad/s],
              displacement (dx, dy, 0) [m] and rotation [rad] since the start of the drive
    contacts  one VTK_LINE per recorded contact point (open ones included: threshold on status
              or fn to drop them), from the centre of grain a to the centre of grain b, or for a
              grain–wall contact from the grain's centre to the contact point: fn, ft [N],
              status (0 open, 1 stick, 2 slide), a, b (body indices as in snapshots.npz),
              wall (1 for grain–wall), normal (nx, ny, 0), force fn·n + ft·t (t = (−ny, nx)) [N],
              point (the contact point) [m]
    walls     one VTK_POLYGON per wall (a 2 cm band behind its face): wall (index in
              sample.json's walls: 0 floor, 1 left, 2 right = D, 3 lid for the box's samples)
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .snapshots import (OutputError, displacement, load_frames, wall_polygons, world_polygons)

VTK_LINE, VTK_POLYGON = 3, 7
PARTS = ("grains", "contacts", "walls")
_VTK_TYPES = {"f": "Float64", "i": "Int64", "u": "Int64", "b": "UInt8"}


def _array_xml(name, values, typ=None) -> str:
    a = np.asarray(values)
    kind = a.dtype.kind
    typ = typ or _VTK_TYPES[kind]
    ncomp = 1 if a.ndim == 1 else a.shape[1]
    if kind == "f":
        text = " ".join(repr(float(x)) for x in a.ravel())
    else:
        text = " ".join(str(int(x)) for x in a.ravel())
    return (f'<DataArray type="{typ}" Name={quoteattr(name)} NumberOfComponents="{ncomp}" '
            f'format="ascii">\n{text}\n</DataArray>\n')


def vtu_text(points, cells, cell_type, cell_data) -> str:
    """One VTK XML UnstructuredGrid: points (P, 2) or (P, 3), cells a list of point-index
    arrays, every cell of `cell_type`, cell_data name -> (C,) or (C, k) array."""
    pts = np.zeros((len(points), 3))
    if len(points):
        pts[:, : np.shape(points)[1]] = points
    conn = np.concatenate(cells).astype(np.int64) if cells else np.zeros(0, np.int64)
    offs = np.cumsum([len(c) for c in cells]).astype(np.int64)
    types = np.full(len(cells), cell_type, np.uint8)
    out = ['<?xml version="1.0"?>\n',
           '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" '
           'header_type="UInt64">\n<UnstructuredGrid>\n',
           f'<Piece NumberOfPoints="{len(pts)}" NumberOfCells="{len(cells)}">\n',
           "<Points>\n", _array_xml("Points", pts), "</Points>\n",
           "<Cells>\n", _array_xml("connectivity", conn), _array_xml("offsets", offs),
           _array_xml("types", types, "UInt8"), "</Cells>\n", "<CellData>\n"]
    for name, val in cell_data.items():
        val = np.asarray(val)
        if len(val) != len(cells):
            raise ValueError(f"cell data {name} has {len(val)} values for {len(cells)} cells")
        out.append(_array_xml(name, val))
    out.append("</CellData>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n")
    return "".join(out)


def pvd_text(entries) -> str:
    """A ParaView collection: entries of (time [s], part index, file name)."""
    rows = "".join(f'<DataSet timestep="{t!r}" group="" part="{p}" file={quoteattr(f)}/>\n'
                   for t, p, f in entries)
    return ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" '
            f'byte_order="LittleEndian">\n<Collection>\n{rows}</Collection>\n</VTKFile>\n')


def _vec3(x, y):
    return np.column_stack([x, y, np.zeros(len(x))])


def grains_vtu(frames, i) -> str:
    polys = world_polygons(frames, i)
    offs = np.concatenate([[0], np.cumsum([len(p) for p in polys])])
    cells = [np.arange(a, b) for a, b in zip(offs[:-1], offs[1:])]
    v = frames.v[i]
    d = displacement(frames, i)
    n = frames.n_grains
    return vtu_text(np.concatenate(polys), cells, VTK_POLYGON, {
        "id": np.arange(n), "size_class": frames.size_class.astype(np.int64),
        "diameter": frames.diameter, "velocity": _vec3(v[:, 0], v[:, 1]),
        "speed": np.hypot(v[:, 0], v[:, 1]), "angular_velocity": v[:, 2],
        "displacement": _vec3(d[:, 0], d[:, 1]), "rotation": d[:, 2]})


def contact_segments(frames, i, c=None):
    """(C, 2, 2) line ends of snapshot i's contacts: centre of a to centre of b, or for a
    grain–wall contact (a the wall) the contact point to the centre of b [m]."""
    c = frames.contacts(i) if c is None else c
    q = frames.q[i]
    n = frames.n_grains
    b_end = q[c["b"], :2]
    a_end = np.where(c["wall"][:, None], np.column_stack([c["px"], c["py"]]),
                     q[np.minimum(c["a"], n - 1), :2])
    return np.stack([a_end, b_end], axis=1)


def contacts_vtu(frames, i) -> str:
    c = frames.contacts(i)
    seg = contact_segments(frames, i, c)
    k = len(seg)
    fx = c["fn"] * c["nx"] - c["ft"] * c["ny"]
    fy = c["fn"] * c["ny"] + c["ft"] * c["nx"]
    return vtu_text(seg.reshape(-1, 2), [np.array([2 * j, 2 * j + 1]) for j in range(k)],
                    VTK_LINE, {
                        "fn": c["fn"].astype(float), "ft": c["ft"].astype(float),
                        "status": c["status"].astype(np.int64), "a": c["a"].astype(np.int64),
                        "b": c["b"].astype(np.int64), "wall": c["wall"].astype(np.int64),
                        "normal": _vec3(c["nx"], c["ny"]), "force": _vec3(fx, fy),
                        "point": _vec3(c["px"], c["py"])})


def walls_vtu(frames, i) -> str:
    rects = wall_polygons(frames, i)
    names = [w["name"] for w in frames.walls]
    return vtu_text(np.concatenate([rects[nm] for nm in names]),
                    [np.arange(4 * k, 4 * k + 4) for k in range(len(names))], VTK_POLYGON,
                    {"wall": np.arange(len(names))})


def export_vtk(run_dir, out_dir=None, every: int = 1) -> Path:
    """Write the ParaView series of a run (see the module docstring); returns the path of
    run.pvd. out_dir defaults to RUN_DIR/vtk; a previous export there is replaced. Every
    `every`-th snapshot, from the first. Written in a temporary sibling folder and renamed,
    so a series is either whole or absent."""
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise OutputError(f"every must be an integer >= 1, got {every!r}")
    frames = load_frames(run_dir)
    out = Path(run_dir) / "vtk" if out_dir is None else Path(out_dir)
    check_export_dir(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        entries = {p: [] for p in PARTS}
        writers = {"grains": grains_vtu, "contacts": contacts_vtu, "walls": walls_vtu}
        for i in range(0, len(frames), every):
            for k, part in enumerate(PARTS):
                name = f"{part}_{i:05d}.vtu"
                (tmp / name).write_text(writers[part](frames, i))
                entries[part].append((float(frames.t[i]), k, name))
        for part in PARTS:
            (tmp / f"{part}.pvd").write_text(pvd_text([(t, 0, f) for t, _, f in entries[part]]))
        both = sorted((e for part in PARTS for e in entries[part]), key=lambda e: (e[0], e[1]))
        (tmp / "run.pvd").write_text(pvd_text(both))
        os.chmod(tmp, 0o755)
        _swap_in(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out / "run.pvd"


def check_export_dir(out: Path):
    """OutputError unless `out` is absent, empty or a previous export (only .vtu/.pvd files)."""
    anc = next((p for p in out.absolute().parents if p.exists()), None)
    if anc is not None and not anc.is_dir():
        raise OutputError(f"output path {out} lies under {anc}, which is not a directory")
    if out.exists():
        if not out.is_dir():
            raise OutputError(f"output path exists and is not a directory: {out}")
        other = [p.name for p in out.iterdir() if p.suffix not in (".vtu", ".pvd")]
        if other:
            raise OutputError(f"output folder {out} holds other files than a VTK export "
                              f"({other[0]}, ...): not replacing it")


def _swap_in(tmp: Path, out: Path):
    """Put the finished folder tmp at out; an older out is moved aside first, then removed."""
    if not out.exists():
        os.rename(tmp, out)
        return
    old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".old"))
    os.rmdir(old)
    os.rename(out, old)
    try:
        os.rename(tmp, out)
    except BaseException:
        os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)
