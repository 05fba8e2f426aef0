"""Looking at a run: snapshot reading, the ParaView (VTK) series, the still and the animation.

One short run of the packaged paper box (0.3 s, 31 snapshots) is made once for the module; a
hand-written two-grain run directory (no solver involved, as another engine would write it)
checks the reading and drawing against values known by construction.
"""
import json
import xml.etree.ElementTree as ET
import zlib

import meshio
import numpy as np
import pytest
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from PIL import Image

from bigrun import tile_run

from incore.experiment.params import RunParams
from incore.mechanics.geometry import PAPER_DIAMETERS, centred, irregular_polygon, size_mix_counts
from incore.experiment.rundir import execute
from studies.views import pictures, snapshots, vtkexport
from studies.cli import main
from studies.views.snapshots import (OutputError, SnapshotError, check_time, circumscribed_diameter,
                               load_frames, nearest, world_polygons)


@pytest.fixture(scope="module")
def run(paper_sample, tmp_path_factory):
    out = tmp_path_factory.mktemp("viz") / "run"
    execute(paper_sample, RunParams(duration=0.3), out)
    return out


@pytest.fixture(scope="module")
def frames(run):
    return load_frames(run)


# --------------------------------------------------------------------------- a hand-made run
SQUARE = [[-0.01, -0.01], [0.01, -0.01], [0.01, 0.01], [-0.01, 0.01]]   # side 2 cm, d = 2.83 cm


def write_tiny_run(path, npz_overrides=None):
    """Two square grains in a 0.1 × 0.05 m box, two snapshots; at t = 0.1 grain 1 has moved
    by (0.01, 0.002) and turned by π/2, grains 0–1 touch at two points (fn 3 and 1 N), grain 0
    rests on the floor (body 2, fn 5 N)."""
    path.mkdir(parents=True)
    walls = [{"name": "floor", "point": [0, 0], "normal": [0, 1], "material": "hwall"},
             {"name": "left", "point": [0, 0], "normal": [1, 0], "material": "vwall"},
             {"name": "right", "point": [0.1, 0], "normal": [-1, 0], "material": "vwall"},
             {"name": "lid", "point": [0, 0.05], "normal": [0, -1], "material": "hwall"}]
    grains = [{"vertices": SQUARE, "x": 0.02, "y": 0.01, "theta": 0.0, "mass": 1.0, "inertia": 1.0},
              {"vertices": SQUARE, "x": 0.04, "y": 0.01, "theta": 0.0, "mass": 1.0, "inertia": 1.0}]
    (path / "sample.json").write_text(json.dumps(
        {"grains": grains, "walls": walls, "box": {"width": 0.1, "height": 0.05}}))
    q = np.array([[[0.02, 0.01, 0.0], [0.04, 0.01, 0.0]],
                  [[0.02, 0.01, 0.0], [0.05, 0.012, np.pi / 2]]])
    v = np.zeros((2, 2, 3))
    v[1, 1] = (0.3, 0.4, 2.0)
    arr = dict(t=np.array([0.0, 0.1]), q=q, v=v, wall_x=np.array([0.1, 0.098]),
               contact_offset=np.array([0, 0, 3]),
               a=np.array([0, 0, 2]), b=np.array([1, 1, 0]),
               px=np.array([0.03, 0.03, 0.02]), py=np.array([0.0, 0.02, 0.0]),
               nx=np.array([1.0, 1.0, 0.0]), ny=np.array([0.0, 0.0, 1.0]),
               fn=np.array([3.0, 1.0, 5.0]), ft=np.array([0.5, 0.0, -1.0]),
               status=np.array([1, 2, 1]))
    arr.update(npz_overrides or {})
    np.savez(path / "snapshots.npz", **arr)
    (path / "timeseries.csv").write_text("t,x,v,f,f_g,phi\n0.0,0.0,0.0,10.0,nan,0.5\n"
                                         "0.1,-0.002,0.0,12.0,11.0,0.5\n")
    return path


def test_diameters_are_the_solvers():
    assert snapshots.DIAMETERS == PAPER_DIAMETERS


def test_circumscribed_diameter_analytic_and_generated_grains():
    assert circumscribed_diameter(np.array(SQUARE)) == pytest.approx(np.sqrt(2) * 0.02, rel=1e-12)
    # an obtuse triangle: the smallest circle has its longest side as diameter
    assert circumscribed_diameter(np.array([[0, 0], [1, 0], [0.5, 0.1]])) == pytest.approx(1.0)
    rng = np.random.default_rng(3)
    worst = 0.0
    for d in PAPER_DIAMETERS * 20:
        p = irregular_polygon(rng, int(rng.integers(5, 8)), d)
        pc = centred(p)
        assert circumscribed_diameter(pc) == pytest.approx(d, rel=1e-9)
        worst = max(worst, 2 * np.hypot(*pc.T).max() / d)
    assert worst > 1.05    # why the vertex radius about the centroid is not the diameter


def test_frames_of_the_run(frames, run, paper_sample):
    n = len(paper_sample["grains"])
    assert len(frames) == 31 and frames.n_grains == n
    np.testing.assert_allclose(frames.t, np.arange(31) * 0.01, atol=1e-12)
    assert frames.q.shape == frames.v.shape == (31, n, 3)
    np.testing.assert_allclose(frames.diameter, [g["d"] for g in paper_sample["grains"]], rtol=1e-9)
    np.testing.assert_array_equal(np.bincount(frames.size_class, minlength=3), size_mix_counts(n))
    with np.load(run / "snapshots.npz") as z:
        off = z["contact_offset"]
        c = frames.contacts(7)
        np.testing.assert_array_equal(c["fn"], z["fn"][off[7]:off[8]])
        np.testing.assert_array_equal(c["b"], z["b"][off[7]:off[8]])
    assert np.all(c["b"] < n) and np.all(c["wall"] == (c["a"] >= n)) and c["wall"].any()
    assert frames.contacts(-1)["fn"].shape == (off[-1] - off[-2],)
    np.testing.assert_array_equal(frames.q0[:, 0], [g["x"] for g in paper_sample["grains"]])


def test_world_polygons_match_the_solver(frames, paper_sample):
    from incore.experiment.box import build_run
    sim = build_run(paper_sample, RunParams())
    sim.q[: frames.n_grains] = frames.q[12]
    for i, p in enumerate(world_polygons(frames, 12)):
        np.testing.assert_allclose(p, sim.world_vertices(i), rtol=0, atol=1e-15)


def test_tiny_run_reading(tmp_path):
    f = load_frames(write_tiny_run(tmp_path / "tiny"))
    assert len(f) == 2 and f.n_grains == 2
    assert f.contacts(0)["fn"].size == 0
    c = f.contacts(1)
    np.testing.assert_array_equal(c["wall"], [False, False, True])
    p = world_polygons(f, 1)[1]     # square turned by π/2 about (0.05, 0.012): (x, y) -> (−y, x)
    np.testing.assert_allclose(p, np.array([[0.06, 0.002], [0.06, 0.022], [0.04, 0.022],
                                            [0.04, 0.002]]), atol=1e-15)
    np.testing.assert_allclose(snapshots.displacement(f, 1)[1], [0.01, 0.002, np.pi / 2])
    assert nearest(f, 0.04) == 0 and nearest(f, 0.06) == 1 and nearest(f, 9.0) == 1
    assert check_time(f, 0.149) == 1
    with pytest.raises(SnapshotError, match="outside"):
        check_time(f, 0.151)
    right = f.wall_points(1)["right"][0]
    assert right[0] == 0.098
    seg, fn = pictures.chains(f, 1)      # the two points of pair (0, 1) are one chain of 4 N
    order = np.argsort(fn)
    np.testing.assert_array_equal(fn[order], [4.0, 5.0])
    np.testing.assert_allclose(seg[order[0]], [[0.02, 0.01], [0.05, 0.012]])
    np.testing.assert_allclose(seg[order[1]], [[0.02, 0.0], [0.02, 0.01]])   # floor point -> centre


@pytest.mark.parametrize("damage, message", [
    ("nodir", "run directory not found"),
    ("nosample", "no sample.json"),
    ("nosnap", "no snapshots.npz"),
    ("garbage", "cannot be read"),
    ("nokey", "lacks fn"),
    ("shape", "q and v must have shape"),
    ("empty", "holds no snapshots"),
    ("offset", "contact_offset"),
    ("body", "body indices"),
    ("wall_b", "wall as body a"),
    ("status", "status must be"),
])
def test_damaged_run_dirs(tmp_path, damage, message):
    d = tmp_path / "r"
    if damage != "nodir":
        over = {"shape": {"q": np.zeros((2, 3, 3))},
                "empty": {"t": np.zeros(0)},
                "offset": {"contact_offset": np.array([0, 2, 1])},
                "body": {"a": np.array([0, 0, 6])},
                "wall_b": {"a": np.array([0, 0, 0]), "b": np.array([1, 1, 2])},
                "status": {"status": np.array([1, 3, 1])}}.get(damage)
        write_tiny_run(d, over)
    if damage == "nosample":
        (d / "sample.json").unlink()
    if damage == "nosnap":
        (d / "snapshots.npz").unlink()
    if damage == "garbage":
        (d / "snapshots.npz").write_bytes(b"PK\x03\x04 not a zip at all")
    if damage == "nokey":
        with np.load(d / "snapshots.npz") as z:
            keep = {k: z[k] for k in z.files if k != "fn"}
        np.savez(d / "snapshots.npz", **keep)
    with pytest.raises(SnapshotError, match=message) as e:
        load_frames(d)
    assert "\n" not in str(e.value)


# --------------------------------------------------------------------------- ParaView series
def vtu_xml(path):
    """The XML of a .vtu (ascii, or binary up to its raw appended block)."""
    head = path.read_bytes().split(b'<AppendedData encoding="raw">', 1)[0]
    return ET.fromstring(head if head.rstrip().endswith(b"</VTKFile>") else head + b"</VTKFile>")


def _read_vtu(path):
    """meshio splits polygons into blocks by vertex count: cell data joined back in order."""
    m = meshio.read(path)
    n = sum(len(b.data) for b in m.cells)
    cd = {k: np.concatenate(v) for k, v in m.cell_data.items()}
    return m, n, {k: v[:, 0] if v.ndim == 2 and v.shape[1] == 1 else v for k, v in cd.items()}


@pytest.mark.parametrize("ascii", [False, True])
def test_vtk_series_reads_back(run, frames, tmp_path, ascii):
    out = tmp_path / "vtk"
    pvd = vtkexport.export_vtk(run, out, every=1, ascii=ascii)
    head = (out / "grains_00010.vtu").read_bytes()[:300]
    assert (b'compressor="vtkZLibDataCompressor"' in head) != ascii
    assert pvd == out / "run.pvd"
    for part in vtkexport.PARTS:      # each part's collection: every snapshot with its time
        ds = ET.parse(out / f"{part}.pvd").getroot().find("Collection").findall("DataSet")
        assert [float(d.get("timestep")) for d in ds] == frames.t.tolist()
        assert all((out / d.get("file")).exists() for d in ds)
    both = ET.parse(pvd).getroot().find("Collection").findall("DataSet")
    assert len(both) == 3 * len(frames)
    assert sorted({d.get("part") for d in both}) == ["0", "1", "2"]
    for i in (0, 10, 30):
        m, n, cd = _read_vtu(out / f"grains_{i:05d}.vtu")
        assert n == frames.n_grains
        np.testing.assert_array_equal(cd["id"], np.arange(n))
        np.testing.assert_array_equal(cd["size_class"], frames.size_class)
        np.testing.assert_array_equal(cd["velocity"][:, :2], frames.v[i, :, :2])
        np.testing.assert_array_equal(cd["angular_velocity"], frames.v[i, :, 2])
        np.testing.assert_array_equal(cd["displacement"][:, :2], frames.q[i, :, :2] - frames.q0[:, :2])
        np.testing.assert_allclose(m.points[:, :2], np.concatenate(world_polygons(frames, i)),
                                   rtol=0, atol=0)
        c = frames.contacts(i)
        if i == 0:   # no contacts before the first step; meshio cannot read an empty grid
            piece = vtu_xml(out / "contacts_00000.vtu").find("UnstructuredGrid/Piece")
            assert len(c["fn"]) == 0 and piece.get("NumberOfCells") == "0"
        else:
            m, n, cd = _read_vtu(out / f"contacts_{i:05d}.vtu")
            assert n == len(c["fn"])
            assert n > 100 and m.cells[0].type == "line"
            np.testing.assert_array_equal(cd["fn"], c["fn"])
            np.testing.assert_array_equal(cd["ft"], c["ft"])
            np.testing.assert_array_equal(cd["status"], c["status"])
            np.testing.assert_array_equal(cd["wall"], c["wall"])
            assert set(np.unique(cd["status"])) <= {0, 1, 2}
            ends = m.points[m.cells[0].data][:, :, :2]
            g = ~c["wall"]
            np.testing.assert_array_equal(ends[g, 0], frames.q[i, c["a"][g], :2])
            np.testing.assert_array_equal(ends[~g, 0], np.column_stack([c["px"], c["py"]])[~g])
            np.testing.assert_array_equal(ends[:, 1], frames.q[i, c["b"], :2])
        m, n, cd = _read_vtu(out / f"walls_{i:05d}.vtu")
        assert n == 4 and m.points[:, 0].max() == pytest.approx(frames.wall_x[i] + 0.02)


def test_vtk_every_and_replace(run, frames, tmp_path):
    out = tmp_path / "vtk"
    vtkexport.export_vtk(run, out, every=1)
    vtkexport.export_vtk(run, out, every=7)      # replaces the first export whole
    ds = ET.parse(out / "grains.pvd").getroot().find("Collection").findall("DataSet")
    assert [float(d.get("timestep")) for d in ds] == frames.t[::7].tolist()
    assert len(list(out.glob("*.vtu"))) == 3 * len(frames.t[::7])
    assert [p.name for p in tmp_path.iterdir()] == ["vtk"]      # no temporary folder left


def test_vtk_default_folder_and_refusals(run, tmp_path, monkeypatch):
    assert vtkexport.export_vtk(run, every=15) == run / "vtk" / "run.pvd"
    with pytest.raises(OutputError, match="every"):
        vtkexport.export_vtk(run, tmp_path / "x", every=0)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="other files"):
        vtkexport.export_vtk(run, busy)
    assert [p.name for p in busy.iterdir()] == ["notes.txt"]
    # a failure half-way leaves neither a series nor a temporary folder
    calls = []

    def failing(frames, i, **kw):
        calls.append(i)
        if len(calls) > 3:
            raise RuntimeError("disk full")
        return vtkexport.walls_vtu(frames, i, **kw)
    monkeypatch.setattr(vtkexport, "contacts_vtu", failing)
    with pytest.raises(RuntimeError):
        vtkexport.export_vtk(run, tmp_path / "half")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["busy"]


def decode_appended(path):
    """Every DataArray of a binary .vtu decoded by hand from VTK's definition of appended raw
    zlib data (header_type UInt64): per array [#blocks, block size, size of the partial last
    block or 0, compressed size of each block], then the blocks. meshio ignores the second and
    third numbers, VTK does not: they are checked here. Returns (name -> array, block counts)."""
    raw = path.read_bytes()
    head, rest = raw.split(b'<AppendedData encoding="raw">\n_', 1)
    assert rest.endswith(b"\n</AppendedData>\n</VTKFile>\n")
    block = rest[: -len(b"\n</AppendedData>\n</VTKFile>\n")]
    root = ET.fromstring(head + b"</VTKFile>")
    assert root.get("header_type") == "UInt64" and root.get("byte_order") == "LittleEndian"
    assert root.get("compressor") == "vtkZLibDataCompressor"
    types = {"Float64": "<f8", "Int32": "<i4", "Int64": "<i8", "UInt8": "u1"}
    out, nblocks, pos = {}, {}, 0
    for da in root.iter("DataArray"):
        assert da.get("format") == "appended" and int(da.get("offset")) == pos
        n, size, last = np.frombuffer(block, "<u8", 3, pos)
        sizes = np.frombuffer(block, "<u8", int(n), pos + 24)
        pos += 24 + 8 * int(n)
        parts = []
        for k, c in enumerate(sizes):
            parts.append(zlib.decompress(block[pos: pos + int(c)]))
            pos += int(c)
            full = k < n - 1 or last == 0
            assert len(parts[-1]) == (size if full else last)
        assert size == 32768
        a = np.frombuffer(b"".join(parts), types[da.get("type")])
        ncomp = int(da.get("NumberOfComponents", "1"))
        out[da.get("Name")] = a.reshape(-1, ncomp) if ncomp > 1 else a
        nblocks[da.get("Name")] = int(n)
    assert pos == len(block)
    return out, nblocks


def test_vtk_binary_format_by_hand(run, tmp_path):
    """On 1,520 grains (the run tiled 4 × 4), so that arrays span several blocks."""
    big = tile_run(run, tmp_path / "big", 4, 4)
    f = load_frames(big)
    vtkexport.export_vtk(big, tmp_path / "vtk", every=15)
    i = 15
    g, nb = decode_appended(tmp_path / "vtk" / f"grains_{i:05d}.vtu")
    assert f.n_grains == 1520 and nb["Points"] >= 5 and len(g["Points"]) * 24 % 32768 != 0
    np.testing.assert_array_equal(g["Points"][:, :2], np.concatenate(world_polygons(f, i)))
    np.testing.assert_array_equal(g["Points"][:, 2], 0.0)
    np.testing.assert_array_equal(g["velocity"][:, :2], f.v[i, :, :2])
    np.testing.assert_array_equal(g["rotation"], f.q[i, :, 2] - f.q0[:, 2])
    np.testing.assert_array_equal(g["offsets"], np.cumsum([len(p) for p in f.polygons]))
    np.testing.assert_array_equal(g["types"], vtkexport.VTK_POLYGON)
    c, nb = decode_appended(tmp_path / "vtk" / f"contacts_{i:05d}.vtu")
    cc = f.contacts(i)
    assert nb["fn"] >= 2
    for k in ("fn", "ft", "a", "b", "status"):
        np.testing.assert_array_equal(c[k], cc[k])
    m = meshio.read(tmp_path / "vtk" / f"contacts_{i:05d}.vtu")    # the same, read by meshio
    np.testing.assert_array_equal(m.points, c["Points"])
    np.testing.assert_array_equal(m.cell_data["force"][0], c["force"])
    e, nb = decode_appended(tmp_path / "vtk" / "contacts_00000.vtu")   # no contacts: 0 blocks
    assert len(e["fn"]) == 0 and nb["fn"] == 0


def test_vtk_binary_is_a_third_of_ascii(run, tmp_path):
    sizes = {}
    for ascii in (False, True):
        out = vtkexport.export_vtk(run, tmp_path / f"vtk{ascii}", ascii=ascii).parent
        sizes[ascii] = sum(p.stat().st_size for p in out.iterdir())
    assert sizes[False] <= sizes[True] / 3, sizes


@pytest.mark.needs("vtk")
def test_vtk_files_read_by_vtk(run, frames, tmp_path):
    """ParaView's own reader (the vtk wheel, 140 MB, a test dependency: CI fails without it)."""
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy
    vtkexport.export_vtk(run, tmp_path / "vtk", every=10)
    for i in (0, 10, 30):
        for part in vtkexport.PARTS:
            r = vtk.vtkXMLUnstructuredGridReader()
            r.SetFileName(str(tmp_path / "vtk" / f"{part}_{i:05d}.vtu"))
            r.Update()
            assert r.GetErrorCode() == 0
            g = r.GetOutput()
            cd = {g.GetCellData().GetArrayName(k): vtk_to_numpy(g.GetCellData().GetArray(k))
                  for k in range(g.GetCellData().GetNumberOfArrays())}
            if part == "grains":
                assert g.GetNumberOfCells() == frames.n_grains
                np.testing.assert_array_equal(vtk_to_numpy(g.GetPoints().GetData())[:, :2],
                                              np.concatenate(world_polygons(frames, i)))
                np.testing.assert_array_equal(cd["angular_velocity"], frames.v[i, :, 2])
                ids = g.GetCell(7).GetPointIds()
                assert ids.GetNumberOfIds() == len(frames.polygons[7])
            elif part == "contacts":
                c = frames.contacts(i)
                assert g.GetNumberOfCells() == len(c["fn"])
                if len(c["fn"]):
                    np.testing.assert_array_equal(cd["fn"], c["fn"])
                    np.testing.assert_array_equal(cd["status"], c["status"])
            else:
                assert g.GetNumberOfCells() == 4


# --------------------------------------------------------------------------- pictures
def test_draw_packing_collections(frames):
    fig = Figure()
    ax = fig.add_subplot()
    assert pictures.draw_packing(ax, frames, 20, color_by="size", force_scale=1000.0) is ax
    by = {c.get_gid(): c for c in ax.collections}
    assert isinstance(by["grains"], PolyCollection) and len(by["grains"].get_paths()) == frames.n_grains
    np.testing.assert_array_equal(by["grains"].get_array(), frames.size_class)
    seg, fn = pictures.chains(frames, 20)
    c = frames.contacts(20)
    assert isinstance(by["forces"], LineCollection) and len(by["forces"].get_segments()) == len(fn)
    assert fn.sum() == pytest.approx(c["fn"][c["fn"] > 0].sum(), rel=1e-12)
    assert len(fn) == len({(a, b) for a, b, f in zip(c["a"], c["b"], c["fn"]) if f > 0})
    np.testing.assert_allclose(by["forces"].get_linewidths(), pictures.MAX_WIDTH * fn / 1000.0)
    assert len(by["walls"].get_paths()) == 4
    ax2 = Figure().add_subplot()
    pictures.draw_packing(ax2, frames, 20, color_by=None, forces=False)
    assert {c.get_gid() for c in ax2.collections} == {"grains", "walls"}
    with pytest.raises(OutputError, match="unknown field"):
        pictures.draw_packing(ax2, frames, 20, color_by="pressure")


def test_still_png(run, tmp_path, frames):
    out = pictures.show(run, 0.123, tmp_path / "still.png")
    im = Image.open(out)
    assert im.format == "PNG" and im.size == (960, 630)
    assert out.stat().st_size > 20_000
    assert len(np.unique(np.asarray(im.convert("RGB")).reshape(-1, 3), axis=0)) > 50
    assert pictures.show(run, 0.2).name == "still_t0.200.png"


def test_animation_gif(run, tmp_path, frames):
    out = pictures.animate(run, tmp_path / "a.gif", field="displacement", every=3, fps=5)
    im = Image.open(out)
    assert im.format == "GIF" and im.n_frames == len(range(0, len(frames), 3)) == 11
    assert im.size == (1000, 440)
    assert [p.name for p in tmp_path.iterdir()] == ["a.gif"]


def test_animation_mp4_decodes(run, tmp_path, frames):
    """MP4 through the ffmpeg of the imageio-ffmpeg wheel (a dependency: never skipped), read
    back by the same ffmpeg: frame count, size, rate, and each frame the picture of its
    snapshot (nearer to it than to any other snapshot's)."""
    import imageio_ffmpeg
    out = pictures.animate(run, tmp_path / "a.mp4", field="speed", every=3, fps=5)
    assert [p.name for p in tmp_path.iterdir()] == ["a.mp4"]
    assert out.read_bytes()[4:8] == b"ftyp"
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    assert meta["codec"] == "h264" and meta["size"] == (1000, 440) and meta["fps"] == 5.0
    got = [np.frombuffer(b, np.uint8).reshape(440, 1000, 3).astype(int) for b in reader]
    idx = list(range(0, len(frames), 3))
    assert len(got) == len(idx) == 11
    movie = pictures.MovieFigure(frames, snapshots.load_series(run), idx, field="speed")
    ref = [movie.render_full(i)[:, :, :3].astype(int) for i in idx]
    for k in (1, 5, 9):      # nearest to its own snapshot's picture of all (frames shifted or
        dist = [np.abs(got[k] - r).mean() for r in ref]       # reordered fail; H.264's own
        assert int(np.argmin(dist)) == k and dist[k] < 4, (k, dist)   # loss is ~1 per channel)


def test_movie_frame_is_the_full_drawing(frames, run):
    """A frame drawn over the kept background is the figure drawn anew (but for the few
    pixels where the cursors cross the spines of their panels, drawn before them)."""
    movie = pictures.MovieFigure(frames, snapshots.load_series(run), range(0, 31, 5),
                                 field="rotation")
    for i in (10, 25, 10):
        fast = movie.render(i).copy()
        full = movie.render_full(i).copy()
        assert fast.shape == (440, 1000, 4)
        assert (np.abs(fast.astype(int) - full).max(axis=-1) > 0).sum() <= 50
    assert np.abs(movie.render(25).astype(int) - movie.render(0)).max(axis=-1).astype(bool).sum() > 1000


def test_packing_artists_follow_the_snapshots(frames):
    """The artists made once and moved: the grains' paths and the chains are the snapshot's,
    the chain buffer grows when a snapshot has more chains, the unused part draws nothing."""
    ax = Figure().add_subplot()
    art = pictures.PackingArtists(ax, frames, [0, 5, 30], color_by="speed", force_scale=1e3,
                                  clim=(0.01, 10.0))
    for i in (5, 30, 0, 12):
        art.update(i)
        paths = art.grains.get_paths()
        assert len(paths) == frames.n_grains
        for p, w in zip(paths[::10], world_polygons(frames, i)[::10]):
            np.testing.assert_array_equal(p.vertices[:-1], w)
            assert p.codes[-1] == p.CLOSEPOLY
        seg, fn = pictures.chains(frames, i)
        drawn = np.array([p.vertices for p in art.forces.get_paths()])
        assert len(drawn) >= len(fn) and np.isnan(drawn[len(fn):]).all()
        np.testing.assert_array_equal(drawn[: len(fn)], seg)
        np.testing.assert_allclose(art.forces.get_linewidths()[: len(fn)],
                                   pictures.MAX_WIDTH * fn / 1e3)
        np.testing.assert_array_equal(art.grains.get_array(), pictures.grain_values(frames, i, "speed"))
    assert len(art.forces.get_paths()) == max(len(pictures.chains(frames, i)[1]) for i in (5, 30, 0, 12))


def test_small_grains_lose_their_outlines(frames):
    """Grains a few pixels wide (a big packing in a movie frame) drawn without their dark
    outline, which would hide the colours; at the still's size they keep it."""
    big = pictures.PackingArtists(Figure(figsize=(6.4, 4.2), dpi=150).add_subplot(), frames, [0],
                                  color_by=None, forces=False)
    tiny = pictures.PackingArtists(Figure(figsize=(1.0, 0.8), dpi=100).add_subplot(), frames, [0],
                                   color_by=None, forces=False)
    assert big.grain_pixels() > 30 and tiny.grain_pixels() < pictures.MIN_EDGE_PX
    assert big.grains.get_edgecolor()[0][3] == 1.0 and len(tiny.grains.get_edgecolor()) == 0


def test_animation_of_a_big_packing(run, tmp_path):
    """1,520 grains (the run tiled 4 × 4): the grains' paths are in one buffer whatever their
    number, the frames the right size."""
    big = tile_run(run, tmp_path / "big", 4, 4)
    out = pictures.animate(big, tmp_path / "big.gif", every=10)
    im = Image.open(out)
    assert im.n_frames == 4 and im.size == (1000, 440)


def test_mp4_without_ffmpeg_writes_nothing(run, tmp_path, monkeypatch):
    monkeypatch.setattr(pictures, "ffmpeg_available", lambda: False)
    with pytest.raises(OutputError, match="ffmpeg"):
        pictures.animate(run, tmp_path / "a.mp4")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- the CLI
def test_cli_export_and_show(run, tmp_path, capsys):
    assert main(["export", str(run), "--vtk", "--every", "10", "--out", str(tmp_path / "v")]) == 0
    assert "run.pvd" in capsys.readouterr().out
    assert len(list((tmp_path / "v").glob("grains_*.vtu"))) == 4
    assert b"AppendedData" in (tmp_path / "v" / "grains_00010.vtu").read_bytes()
    assert main(["export", str(run), "--vtk", "--ascii", "--every", "10", "--out",
                 str(tmp_path / "a")]) == 0
    text = (tmp_path / "a" / "grains_00010.vtu").read_text()
    assert 'format="ascii"' in text and "AppendedData" not in text
    assert main(["show", str(run), "--t", "0.3", "--field", "rotation", "--out",
                 str(tmp_path / "s.png")]) == 0
    assert Image.open(tmp_path / "s.png").size == (960, 630)


@pytest.mark.parametrize("argv, message", [
    (["export", "{tmp}/missing", "--vtk"], "run directory not found"),
    (["export", "{run}"], "--vtk"),
    (["export", "{run}", "--vtk", "--every", "0"], "must be >= 1"),
    (["export", "{run}", "--vtk", "--every", "two"], "not an integer"),
    (["show", "{run}", "--t", "0.9", "--out", "{tmp}/s.png"], "outside the run"),
    (["show", "{run}", "--t", "-1", "--out", "{tmp}/s.png"], "must be >= 0"),
    (["show", "{run}", "--t", "0.1", "--out", "{tmp}/s.jpg"], "must end in"),
    (["show", "{tmp}/empty", "--t", "0.1", "--out", "{tmp}/s.png"], "no sample.json"),
    (["animate", "{run}", "--field", "pressure", "--out", "{tmp}/a.gif"], "unknown field"),
    (["animate", "{run}", "--out", "{tmp}/nodir/a.gif"], "does not exist"),
    (["animate", "{run}", "--out", "{tmp}/a.mp4"], "ffmpeg"),
    (["animate", "{run}", "--fps", "0", "--out", "{tmp}/a.gif"], "must be > 0"),
])
def test_cli_errors_one_line_nothing_written(run, tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.setattr(pictures, "ffmpeg_available", lambda: False)
    (tmp_path / "empty").mkdir()
    before = sorted(p.name for p in run.iterdir())
    argv = [a.format(run=run, tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("vibro: error: ") and err.count("\n") == 1 and message in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]
    assert sorted(p.name for p in run.iterdir()) == before


def test_colour_scales(frames):
    idx = range(len(frames))
    lo, hi = pictures.field_limits(frames, "speed", idx)
    speeds = np.concatenate([1e3 * np.hypot(*frames.v[i, :, :2].T) for i in idx])
    assert hi == pytest.approx(np.percentile(speeds, 99)) and lo == pytest.approx(hi / 1e3)
    lo, hi = pictures.field_limits(frames, "rotation", idx)
    assert hi > 0 and lo == -hi
    assert pictures.field_limits(frames, "size", idx) == (-0.5, 2.5)
    ax = Figure().add_subplot()
    pictures.draw_packing(ax, frames, 5, color_by="speed", clim=(0.01, 10.0))
    norm = {c.get_gid(): c for c in ax.collections}["grains"].norm
    assert isinstance(norm, pictures.LogNorm) and (norm.vmin, norm.vmax) == (0.01, 10.0)
