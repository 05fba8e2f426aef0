"""Pictures of a run: the packing and its force network, one still or an animation.

`draw_packing(ax, frames, i, ...) -> ax` draws snapshot i on the given axes (the study figures
use it); `show` and `animate` are the entry points that write files, through a temporary name
and a rename, so a file is either whole or absent. No plt.show() anywhere: the Agg canvas only.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import Collection, LineCollection, PolyCollection
from matplotlib.colors import ListedColormap, LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.path import Path as MPath

from .movie import ffmpeg_exe, movie_writer
from .snapshots import (OutputError, check_time, displacement, load_frames, load_series,
                        vertex_offsets, wall_polygons, world_vertices)

# field -> (colour bar label, colormap); the values are grain_values'
FIELDS = {
    "speed": ("grain speed [mm/s]", "viridis"),      # log scale over SPEED_DECADES decades
    "size": ("size class", None),
    "rotation": ("rotation since t = 0 [°]", "coolwarm"),
    "displacement": ("displacement since t = 0 [mm]", "magma"),
}
SIZE_COLOURS = ("#9ecae1", "#4292c6", "#08519c")   # 2.5, 3.75, 5 cm
GRAIN_GREY = "#c8c8c8"
WALL_COLOUR = "#555555"
FORCE_COLOUR = "#d62728"
SPEED_DECADES = 3      # speeds span decades between an impact and a packing at rest
MAX_WIDTH = 4.0        # pt, line width of a chain carrying force_scale
MIN_EDGE_PX = 12       # grains drawn smaller than this (median diameter, px) lose their outline
STILL_SIZE = (6.4, 4.2)   # in, at 150 dpi: 960 × 630 px
MOVIE_SIZE = (10.0, 4.4)  # in, at 100 dpi: 1000 × 440 px (even, as H.264 wants)


def grain_values(frames, i, field) -> np.ndarray:
    """(N,) value of `field` per grain at snapshot i, in the unit of its label."""
    if field == "speed":
        return 1e3 * np.hypot(frames.v[i, :, 0], frames.v[i, :, 1])
    if field == "size":
        return frames.size_class.astype(float)
    d = displacement(frames, i)
    if field == "rotation":
        return np.degrees(d[:, 2])
    if field == "displacement":
        return 1e3 * np.hypot(d[:, 0], d[:, 1])
    raise OutputError(f"unknown field {field!r} (choose {', '.join(FIELDS)} or none)")


def field_limits(frames, field, indices, percentile=99.0) -> tuple:
    """(vmin, vmax) of `field` over the snapshots `indices`, for a colour scale fixed in time:
    up to the `percentile` of the values (symmetric about 0 for rotation), so that the few
    grains of an impact do not leave every other grain at the bottom of the scale."""
    if field == "size":
        return (-0.5, len(frames.classes) - 0.5)
    vals = np.concatenate([grain_values(frames, i, field) for i in indices])
    if field == "rotation":
        m = max(float(np.percentile(np.abs(vals), percentile)), 1e-9)
        return (-m, m)
    hi = max(float(np.percentile(vals, percentile)), 1e-9)
    return (hi * 10.0 ** -SPEED_DECADES, hi) if field == "speed" else (0.0, hi)


def field_norm(field, clim):
    """The colour normalisation of a field: logarithmic for speed, linear otherwise."""
    return LogNorm(*clim, clip=True) if field == "speed" else Normalize(*clim)


def chains(frames, i) -> tuple:
    """The force network of snapshot i, one line per body pair with fn > 0.

    Returns (segments (P, 2, 2) [m], fn (P,) [N]): the normal forces of a pair's contact points
    summed; the line joins the two grains' centres, or a grain's centre and the fn-weighted mean
    of its contact points with a wall."""
    c = frames.contacts(i)
    on = c["fn"] > 0
    if not on.any():
        return np.zeros((0, 2, 2)), np.zeros(0)
    a, b, fn = c["a"][on], c["b"][on], c["fn"][on]
    px, py = c["px"][on], c["py"][on]
    nb = np.int64(frames.n_grains + len(frames.walls))
    keys, inv = np.unique(a.astype(np.int64) * nb + b, return_inverse=True)   # sorted by (a, b)
    pairs = np.column_stack([keys // nb, keys % nb])
    inv = inv.ravel()
    f = np.bincount(inv, fn, len(pairs))
    mx = np.bincount(inv, fn * px, len(pairs)) / f
    my = np.bincount(inv, fn * py, len(pairs)) / f
    q = frames.q[i, :, :2]
    n = frames.n_grains
    wall = pairs[:, 0] >= n
    start = np.where(wall[:, None], np.column_stack([mx, my]), q[np.minimum(pairs[:, 0], n - 1)])
    return np.stack([start, q[pairs[:, 1]]], axis=1), f


class PackingArtists:
    """The artists of draw_packing, made once on `ax` and moved to snapshot i by update(i), for
    animations: the grains' paths are views into one vertex buffer that update rewrites in
    place (so a frame of 9,500 grains is a few array operations, not 9,500 new Path objects),
    the force chains views into a buffer of segments (NaN beyond the snapshot's chains, line
    width 0), grown when a snapshot has more. The axis limits hold the walls of every snapshot
    of `indices`, so that they stay put over an animation.

    Arguments as draw_packing's, with no defaults computed from one snapshot: clim is required
    when color_by is not None, force_scale when forces is true."""

    def __init__(self, ax, frames, indices, color_by="speed", forces=True, force_scale=None,
                 clim=None, walls=True):
        if color_by is not None and color_by not in FIELDS:
            raise OutputError(f"unknown field {color_by!r} (choose {', '.join(FIELDS)} or none)")
        if color_by is not None and clim is None:
            raise OutputError(f"colouring by {color_by} needs clim, the (vmin, vmax) of the scale")
        self.ax, self.frames, self.color_by, self.scale = ax, frames, color_by, force_scale
        off = vertex_offsets(frames)
        n = frames.n_grains
        counts = np.diff(off)
        starts = off[:-1] + np.arange(n)          # grain g: its k vertices, then the closing one
        self._vrows = np.arange(off[-1]) + np.repeat(np.arange(n), counts)
        self._crows, self._first = starts + counts, off[:-1]
        self._buf = np.zeros((off[-1] + n, 2))
        paths = [MPath(self._buf[s0: s0 + k + 1], _closed_codes(k)) for s0, k in zip(starts, counts)]
        self.grains = PolyCollection([], edgecolors="#333333", linewidths=0.4, gid="grains",
                                     zorder=1)
        Collection.set_paths(self.grains, paths)
        if color_by is None:
            self.grains.set_facecolor(GRAIN_GREY)
        else:
            cmap = (ListedColormap(SIZE_COLOURS[: len(frames.classes)]) if color_by == "size"
                    else FIELDS[color_by][1])
            self.grains.set_array(np.zeros(n))
            self.grains.set_cmap(cmap)
            self.grains.set_norm(field_norm(color_by, clim))
        ax.add_collection(self.grains)
        self.forces = None
        if forces:
            if not (force_scale is not None and np.isfinite(force_scale) and force_scale > 0):
                raise OutputError(f"force_scale must be a positive force in N, got {force_scale!r}")
            self.forces = LineCollection([], colors=FORCE_COLOUR, capstyle="round", gid="forces",
                                         zorder=2)
            self._grow(0)
            ax.add_collection(self.forces)
        self.walls = None
        if walls:
            self.walls = PolyCollection([], facecolors=WALL_COLOUR, edgecolors="none",
                                        gid="walls", zorder=3)
            ax.add_collection(self.walls)
        x_start = next((w["point"][0] for w in frames.walls if w["name"] == "right"), None)
        if x_start is not None:   # where wall D's face was at the start of the drive
            ax.axvline(x_start, color=WALL_COLOUR, lw=0.6, ls=":", zorder=0)
        pts = np.concatenate([np.concatenate(list(wall_polygons(frames, i).values()))
                              for i in indices])
        ax.set_xlim(pts[:, 0].min(), max(frames.box["width"], pts[:, 0].max()) + 0.01)
        ax.set_ylim(pts[:, 1].min(), pts[:, 1].max())
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        if self.grain_pixels() < MIN_EDGE_PX:    # outlines would hide the grains' colours
            self.grains.set_edgecolor("none")

    def grain_pixels(self) -> float:
        """The median grain diameter in pixels of the figure, as the axes are laid out now."""
        ax = self.ax
        x0, x1 = ax.get_xlim()
        y0, y1 = ax.get_ylim()
        box = ax.get_position()
        px_per_m = min(ax.figure.bbox.width * box.width / (x1 - x0),
                       ax.figure.bbox.height * box.height / (y1 - y0))   # aspect equal
        return float(np.median(self.frames.diameter) * px_per_m)

    def _grow(self, size):
        self._seg = np.full((size, 2, 2), np.nan)
        Collection.set_paths(self.forces, [MPath(s) for s in self._seg])

    def update(self, i):
        """Move the artists to snapshot i."""
        f = self.frames
        w = world_vertices(f, i)
        self._buf[self._vrows] = w
        self._buf[self._crows] = w[self._first]
        self.grains.stale = True
        if self.color_by is not None:
            self.grains.set_array(grain_values(f, i, self.color_by))
        if self.forces is not None:
            seg, fn = chains(f, i)
            if len(fn) > len(self._seg):
                self._grow(len(fn))
            self._seg[: len(fn)] = seg
            self._seg[len(fn):] = np.nan
            width = np.zeros(len(self._seg))
            width[: len(fn)] = MAX_WIDTH * fn / self.scale
            self.forces.set_linewidths(width)
        if self.walls is not None:
            self.walls.set_verts(list(wall_polygons(f, i).values()))


def _closed_codes(k):
    return np.array([MPath.MOVETO] + [MPath.LINETO] * (k - 1) + [MPath.CLOSEPOLY], MPath.code_type)


def draw_packing(ax, frames, i, color_by="speed", forces=True, force_scale=None, clim=None,
                 colorbar=False, walls=True):
    """Snapshot i on `ax`: grains as polygons coloured by `color_by` ("speed", "size",
    "rotation", "displacement" or None: grey), the force network as lines between centres with
    width MAX_WIDTH · fn / force_scale [pt] (force_scale in N; default the largest pair force of
    this snapshot — pass one value for frames to be comparable), the walls in grey and a dotted
    line where wall D's face was at the start of the drive.

    clim: (vmin, vmax) of the colour scale (default this snapshot's range). The collections
    carry gid "grains", "forces", "walls". Returns ax."""
    if color_by is not None and color_by not in FIELDS:
        raise OutputError(f"unknown field {color_by!r} (choose {', '.join(FIELDS)} or none)")
    if color_by is not None and clim is None:
        clim = field_limits(frames, color_by, [i])
    if forces and force_scale is None:
        fn = chains(frames, i)[1]
        force_scale = fn.max() if len(fn) else 1.0
    art = PackingArtists(ax, frames, [i], color_by=color_by, forces=forces,
                         force_scale=force_scale, clim=clim, walls=walls)
    art.update(i)
    if colorbar and color_by is not None:
        cb = ax.figure.colorbar(art.grains, ax=ax, shrink=0.8, pad=0.02,
                                extend="neither" if color_by == "size" else "max")
        cb.set_label(FIELDS[color_by][0])
        if color_by == "size":
            cb.set_ticks(range(len(frames.classes)))
            cb.set_ticklabels([f"{100 * d:g} cm" for d in frames.classes])
    return ax


def largest_chain(frames, indices) -> float:
    """Largest pair normal force [N] over the snapshots `indices` (1 if there is none)."""
    m = max((chains(frames, i)[1].max(initial=0.0) for i in indices), default=0.0)
    return float(m) if m > 0 else 1.0


def _tmp_sibling(out: Path) -> Path:
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.", suffix=out.suffix)
    os.close(fd)
    return Path(tmp)


def _check_out(out: Path, suffixes):
    if out.suffix.lower() not in suffixes:
        raise OutputError(f"output file must end in {' or '.join(suffixes)}: {out}")
    if not out.parent.is_dir():
        raise OutputError(f"folder of the output file does not exist: {out.parent}")
    if out.is_dir():
        raise OutputError(f"output path is a directory: {out}")


def _commit(tmp: Path, out: Path):
    os.chmod(tmp, 0o644)
    os.replace(tmp, out)


def show(run_dir, t, out=None, color_by="speed", forces=True, dpi=150) -> Path:
    """One PNG (or .pdf, .svg) of the packing and force network at the snapshot nearest to t
    [s]; out defaults to RUN_DIR/still_t{t}.png. Returns the path written."""
    frames = load_frames(run_dir)
    i = check_time(frames, t)
    out = Path(out) if out is not None else Path(run_dir) / f"still_t{frames.t[i]:.3f}.png"
    _check_out(out, (".png", ".pdf", ".svg"))
    if color_by is not None and color_by not in FIELDS:
        raise OutputError(f"unknown field {color_by!r} (choose {', '.join(FIELDS)} or none)")
    fig = Figure(figsize=STILL_SIZE, dpi=dpi)
    ax = fig.add_subplot()
    draw_packing(ax, frames, i, color_by=color_by, forces=forces, colorbar=True)
    ax.set_title(f"t = {frames.t[i]:.3f} s  (snapshot {i}), wall D at x = {frames.wall_x[i]:.4f} m"
                 + ("; line width ∝ fn" if forces else ""), fontsize=9)
    fig.tight_layout()
    tmp = _tmp_sibling(out)
    try:
        fig.savefig(tmp, dpi=dpi)
        _commit(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    return out


def ffmpeg_available() -> bool:
    """Whether .mp4 can be written: the imageio-ffmpeg wheel's ffmpeg (a dependency), or one
    on PATH."""
    return ffmpeg_exe() is not None


def animate(run_dir, out=None, field="speed", every=1, fps=10, forces=True, dpi=100) -> Path:
    """An animation of the run, one frame per `every`-th snapshot: the packing coloured by
    `field` (colour scale and force scale fixed over the whole animation), force chains of width
    ∝ fn, wall D where it is; beside it f(t) and f_g(t) [kN] and x(t) [mm] with a cursor at the
    frame's time. out: .gif (Pillow) or .mp4 (H.264, through imageio-ffmpeg's ffmpeg); default
    RUN_DIR/animation.gif. Frames are MOVIE_SIZE × dpi pixels (rounded to even numbers).

    The figure is made once (MovieFigure); per frame the packing's artists are moved
    (PackingArtists) and drawn with the cursors over the figure's unchanging pixels, which are
    handed to the file's writer (movie.py). Returns the path written."""
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise OutputError(f"every must be an integer >= 1, got {every!r}")
    if not (np.isfinite(fps) and fps > 0):
        raise OutputError(f"fps must be a positive number, got {fps!r}")
    if field is not None and field not in FIELDS:
        raise OutputError(f"unknown field {field!r} (choose {', '.join(FIELDS)} or none)")
    out = Path(out) if out is not None else Path(run_dir) / "animation.gif"
    _check_out(out, (".gif", ".mp4"))
    mp4 = out.suffix.lower() == ".mp4"
    if mp4 and not ffmpeg_available():
        raise OutputError("writing .mp4 needs ffmpeg: pip install imageio-ffmpeg (or write a .gif)")
    frames = load_frames(run_dir)
    series = load_series(run_dir)
    movie = MovieFigure(frames, series, range(0, len(frames), every), field, forces, dpi)
    tmp = _tmp_sibling(out)
    try:
        with movie_writer(tmp, movie.size, fps) as write:
            for i in movie.indices:
                write(movie.render(i))
        _commit(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    return out


class MovieFigure:
    """The animation's figure, made once: the packing (PackingArtists) with the colour bar, and
    f(t), f_g(t), x(t) with a cursor. render(i) gives snapshot i's frame as (h, w, 4) uint8.

    What does not change from frame to frame (axes, ticks, labels, the colour bar, the three
    curves) is drawn once on the Agg canvas and kept as pixels; a frame restores them and draws
    only the moving artists over them, in their z-order (render_full draws everything, the
    reference the tests compare with). Colour and force scales are fixed over `indices`."""

    def __init__(self, frames, series, indices, field="speed", forces=True, dpi=100):
        self.frames, self.series, self.field = frames, series, field
        self.indices = idx = list(indices)
        clim = field_limits(frames, field, idx) if field is not None else None
        fscale = largest_chain(frames, idx)
        self.size = tuple(2 * max(1, round(v * dpi / 2)) for v in MOVIE_SIZE)   # pixels, even
        fig = self.fig = Figure(figsize=(self.size[0] / dpi, self.size[1] / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(fig)
        gs = fig.add_gridspec(2, 2, width_ratios=(2.4, 1), hspace=0.3, wspace=0.22,
                              left=0.075, right=0.98, bottom=0.11, top=0.93)
        ax = fig.add_subplot(gs[:, 0])
        axf = fig.add_subplot(gs[0, 1])
        axx = fig.add_subplot(gs[1, 1], sharex=axf)
        ts = series["t"]
        axf.plot(ts, series["f"] / 1e3, color="k", lw=1.0, label="f (applied)")
        axf.plot(ts, series["f_g"] / 1e3, color=FORCE_COLOUR, lw=0.8, label="f_g (grains)")
        axf.set_ylabel("force on D [kN]")
        legend = axf.legend(fontsize=7, loc="upper right")
        axx.plot(ts, 1e3 * series["x"], color="#1f77b4", lw=1.0)
        axx.set_ylabel("x of D [mm]")
        axx.set_xlabel("t [s]")
        if field is not None:
            from matplotlib.cm import ScalarMappable
            cmap = (ListedColormap(SIZE_COLOURS[: len(frames.classes)]) if field == "size"
                    else FIELDS[field][1])
            cb = fig.colorbar(ScalarMappable(field_norm(field, clim), cmap), ax=ax, shrink=0.9,
                              pad=0.015, extend="neither" if field == "size" else "max")
            cb.set_label(FIELDS[field][0], fontsize=8)
            if field == "size":
                cb.set_ticks(range(len(frames.classes)))
                cb.set_ticklabels([f"{100 * d:g} cm" for d in frames.classes])
        self.cursors = [a.axvline(frames.t[0], color="0.4", lw=0.8, ls="--") for a in (axf, axx)]
        self.dot_f = axf.plot([], [], "o", color=FORCE_COLOUR, ms=4)[0]
        self.dot_x = axx.plot([], [], "o", color="#1f77b4", ms=4)[0]
        self.art = PackingArtists(ax, frames, idx, color_by=field, forces=forces,
                                  force_scale=fscale, clim=clim)
        self.title = ax.set_title("", fontsize=9)
        a = self.art
        self.moving = [m for m in (a.grains, a.forces, a.walls, self.title, self.cursors[0],
                                   self.dot_f, legend, self.cursors[1], self.dot_x) if m is not None]
        self._background = None

    def _move(self, i):
        f, s = self.frames, self.series
        self.art.update(i)
        self.title.set_text(f"t = {f.t[i]:.3f} s"
                            + (f", colour: {FIELDS[self.field][0]}" if self.field else ""))
        for c in self.cursors:
            c.set_xdata([f.t[i], f.t[i]])
        k = int(np.argmin(np.abs(s["t"] - f.t[i])))
        self.dot_f.set_data([s["t"][k]], [s["f_g"][k] / 1e3])
        self.dot_x.set_data([s["t"][k]], [1e3 * s["x"][k]])

    def render(self, i) -> np.ndarray:
        """Frame of snapshot i: the kept background, the moving artists drawn over it."""
        if self._background is None:
            for m in self.moving:
                m.set_animated(True)      # left out of canvas.draw()
            self.canvas.draw()
            self._background = self.canvas.copy_from_bbox(self.fig.bbox)
        self._move(i)
        self.canvas.restore_region(self._background)
        for m in self.moving:
            self.fig.draw_artist(m)
        return np.asarray(self.canvas.buffer_rgba())

    def render_full(self, i) -> np.ndarray:
        """Frame of snapshot i with the whole figure drawn anew."""
        for m in self.moving:
            m.set_animated(False)
        self._background = None
        self._move(i)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())
