"""A run as a ParaView time series: one `.pvd` collection, per snapshot three VTK XML files.

    RUN_DIR/vtk/run.pvd        all three parts per time step (ParaView shows a multiblock)
    RUN_DIR/vtk/grains.pvd     the grains alone     (colour by id, size_class, speed, ...)
    RUN_DIR/vtk/contacts.pvd   the contacts alone   (colour by fn, ft, status)
    RUN_DIR/vtk/walls.pvd      the walls alone
    RUN_DIR/vtk/{grains,contacts,walls}_NNNNN.vtu  one file per part and snapshot

The files are VTK XML UnstructuredGrid (.vtu), written by the small writer below (numpy and
zlib: a few lines of the format, where the vtk wheel that writes it is 140 MB). By default in
binary: the XML names each array and its offset into one raw AppendedData block after it, every
array little-endian and compressed as VTK's vtkZLibDataCompressor does (header_type UInt64:
per array [number of blocks, 32768, size of the last partial block or 0, compressed size of
each block], then the zlib blocks of 32 KiB of data each). With ascii=True (`--ascii`) every
value is text in the XML, floats with 17 significant digits, for diffing; about three times
larger. Both read back bit for bit (Float64 for reals; Int32 for indices, UInt8 for codes).
(.vtu rather than .vtp PolyData: ParaView treats both alike, and .vtu is what meshio, a 0.2 MB
reader, can read in the tests, besides a decoder of the format in the tests themselves.)
Coordinates are 3D with z = 0.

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
import zlib
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .snapshots import (OutputError, displacement, load_frames, wall_polygons, world_polygons)

VTK_LINE, VTK_POLYGON = 3, 7
PARTS = ("grains", "contacts", "walls")
_NP_TYPES = {"Float64": "<f8", "Int64": "<i8", "Int32": "<i4", "UInt8": "u1"}
_VTK_TYPES = {np.dtype(v).newbyteorder("="): k for k, v in _NP_TYPES.items()}
BLOCK = 1 << 15          # bytes of uncompressed data per zlib block (VTK's own default)
ZLIB_LEVEL = 6


def index_array(a) -> np.ndarray:
    """Indices as Int32 when they fit (half the bytes of Int64 and what VTK reads as ids
    alike), Int64 otherwise."""
    a = np.asarray(a, np.int64)
    return a.astype(np.int32) if not len(a) or abs(a).max() < 2**31 else a


def _as_vtk(values, typ=None):
    a = np.asarray(values)
    typ = typ or _VTK_TYPES[a.dtype.newbyteorder("=")]
    ncomp = 1 if a.ndim == 1 else a.shape[1]
    return np.ascontiguousarray(a, dtype=_NP_TYPES[typ]), typ, ncomp


def _attrs(name, typ, ncomp) -> str:
    comps = f' NumberOfComponents="{ncomp}"' if ncomp != 1 else ""   # 1 is VTK's default
    return f'type="{typ}" Name={quoteattr(name)}{comps}'


def _ascii_array(name, values, typ=None) -> str:
    a, typ, ncomp = _as_vtk(values, typ)
    if a.dtype.kind == "f":
        text = " ".join(repr(float(x)) for x in a.ravel())
    else:
        text = " ".join(str(int(x)) for x in a.ravel())
    return f'<DataArray {_attrs(name, typ, ncomp)} format="ascii">\n{text}\n</DataArray>\n'


def zlib_block(raw: bytes, level: int = ZLIB_LEVEL) -> bytes:
    """One array as VTK's vtkZLibDataCompressor stores it, with a UInt64 header:
    [number of blocks, BLOCK, size of the last partial block (0 when it is full),
    compressed size of each block] then the zlib streams of the blocks, each of BLOCK bytes
    of the little-endian array but the last."""
    blocks = [raw[k:k + BLOCK] for k in range(0, len(raw), BLOCK)]
    packed = [zlib.compress(b, level) for b in blocks]
    head = np.array([len(blocks), BLOCK, len(raw) % BLOCK] + [len(c) for c in packed], "<u8")
    return head.tobytes() + b"".join(packed)


class _Appended:
    """The arrays of one file in the order written: DataArray elements pointing at their
    offset into the appended block, and the block itself."""

    def __init__(self, level):
        self.level, self.parts, self.size = level, [], 0

    def array(self, name, values, typ=None) -> str:
        a, typ, ncomp = _as_vtk(values, typ)
        data = zlib_block(a.tobytes(), self.level)
        xml = f'<DataArray {_attrs(name, typ, ncomp)} format="appended" offset="{self.size}"/>\n'
        self.parts.append(data)
        self.size += len(data)
        return xml


def vtu_bytes(points, cells, cell_type, cell_data, ascii=False, level=ZLIB_LEVEL) -> bytes:
    """One VTK XML UnstructuredGrid: points (P, 2) or (P, 3), cells a list of point-index
    arrays, every cell of `cell_type`, cell_data name -> (C,) or (C, k) array.

    Binary (the default): every array zlib-compressed (header_type UInt64) in one raw
    AppendedData block after the XML; ascii=True: every value in the XML as text, floats with
    repr (17 significant digits). Both read back bit for bit."""
    pts = np.zeros((len(points), 3))
    if len(points):
        pts[:, : np.shape(points)[1]] = points
    if isinstance(cells, np.ndarray):     # (C, k): C cells of k points each
        conn, offs = cells.ravel(), np.arange(1, len(cells) + 1) * cells.shape[1]
    else:
        conn = np.concatenate(cells) if len(cells) else np.zeros(0, np.int64)
        offs = np.cumsum([len(c) for c in cells])
    conn, offs = index_array(conn), index_array(offs)
    types = np.full(len(cells), cell_type, np.uint8)
    app = None if ascii else _Appended(level)
    arr = _ascii_array if ascii else app.array
    comp = '' if ascii else ' compressor="vtkZLibDataCompressor"'
    out = ['<?xml version="1.0"?>\n',
           '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" '
           f'header_type="UInt64"{comp}>\n<UnstructuredGrid>\n',
           f'<Piece NumberOfPoints="{len(pts)}" NumberOfCells="{len(cells)}">\n',
           "<Points>\n", arr("Points", pts), "</Points>\n",
           "<Cells>\n", arr("connectivity", conn), arr("offsets", offs),
           arr("types", types, "UInt8"), "</Cells>\n", "<CellData>\n"]
    for name, val in cell_data.items():
        val = np.asarray(val)
        if len(val) != len(cells):
            raise ValueError(f"cell data {name} has {len(val)} values for {len(cells)} cells")
        out.append(arr(name, val))
    out.append("</CellData>\n</Piece>\n</UnstructuredGrid>\n")
    if ascii:
        return ("".join(out) + "</VTKFile>\n").encode()
    out.append('<AppendedData encoding="raw">\n_')
    # the raw block runs from the byte after "_" to the newline before </AppendedData>
    return b"".join(["".join(out).encode(), *app.parts, b"\n</AppendedData>\n</VTKFile>\n"])


def pvd_text(entries) -> str:
    """A ParaView collection: entries of (time [s], part index, file name)."""
    rows = "".join(f'<DataSet timestep="{t!r}" group="" part="{p}" file={quoteattr(f)}/>\n'
                   for t, p, f in entries)
    return ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" '
            f'byte_order="LittleEndian">\n<Collection>\n{rows}</Collection>\n</VTKFile>\n')


def _vec3(x, y):
    return np.column_stack([x, y, np.zeros(len(x))])


def grains_vtu(frames, i, ascii=False) -> bytes:
    polys = world_polygons(frames, i)
    offs = np.concatenate([[0], np.cumsum([len(p) for p in polys])])
    cells = [np.arange(a, b) for a, b in zip(offs[:-1], offs[1:])]
    v = frames.v[i]
    d = displacement(frames, i)
    n = frames.n_grains
    return vtu_bytes(np.concatenate(polys), cells, VTK_POLYGON, {
        "id": index_array(np.arange(n)), "size_class": frames.size_class.astype(np.uint8),
        "diameter": frames.diameter, "velocity": _vec3(v[:, 0], v[:, 1]),
        "speed": np.hypot(v[:, 0], v[:, 1]), "angular_velocity": v[:, 2],
        "displacement": _vec3(d[:, 0], d[:, 1]), "rotation": d[:, 2]}, ascii)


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


def contacts_vtu(frames, i, ascii=False) -> bytes:
    c = frames.contacts(i)
    seg = contact_segments(frames, i, c)
    k = len(seg)
    fx = c["fn"] * c["nx"] - c["ft"] * c["ny"]
    fy = c["fn"] * c["ny"] + c["ft"] * c["nx"]
    return vtu_bytes(seg.reshape(-1, 2), np.arange(2 * k).reshape(k, 2),
                    VTK_LINE, {
                        "fn": c["fn"].astype(float), "ft": c["ft"].astype(float),
                        "status": c["status"].astype(np.uint8), "a": index_array(c["a"]),
                        "b": index_array(c["b"]), "wall": c["wall"].astype(np.uint8),
                        "normal": _vec3(c["nx"], c["ny"]), "force": _vec3(fx, fy),
                        "point": _vec3(c["px"], c["py"])}, ascii)


def walls_vtu(frames, i, ascii=False) -> bytes:
    rects = wall_polygons(frames, i)
    names = [w["name"] for w in frames.walls]
    return vtu_bytes(np.concatenate([rects[nm] for nm in names]),
                    [np.arange(4 * k, 4 * k + 4) for k in range(len(names))], VTK_POLYGON,
                    {"wall": np.arange(len(names), dtype=np.uint8)}, ascii)


def export_vtk(run_dir, out_dir=None, every: int = 1, ascii: bool = False) -> Path:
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
                (tmp / name).write_bytes(writers[part](frames, i, ascii=ascii))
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
