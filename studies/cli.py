"""The `vibro` command line: prepare a packing, run the driven box, benchmark the solver, look
at a run (ParaView series, animation, still picture). Bad input gets one line on stderr
("vibro: error: ...") and exit code 2, before anything is written."""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import warnings
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from incore import __version__
from incore.experiment.params import RunParams, RunParamsError
from incore.mechanics.system import COLOURED_MIN_GRAINS
from incore.experiment.prepare import PrepConfig, PrepError, paper_aspect_width, prepare
from incore.experiment.sample import SampleError, load_sample, validate_sample
from incore.experiment.rundir import (RunDirError, RunawayError, check_out, check_parent, execute,
                                     params_record, write_json)

from .bench import add_bench_options
from .running import samples
from .running.progress import note_compiling, prep_reporter
from .views.snapshots import OutputError, SnapshotError

VIEW_ERRORS = (SnapshotError, OutputError)   # bad run dir or output: one line, exit 2


class UsageError(Exception):
    pass


class Parser(argparse.ArgumentParser):
    def error(self, message):   # one line, exit 2 (argparse prints the whole usage otherwise)
        raise UsageError(message)


def finite(kind):
    """argparse type: a finite float with a sign condition ('pos', 'nonneg' or 'any')."""
    def conv(text):
        try:
            val = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not math.isfinite(val):
            raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
        if kind == "pos" and val <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
        if kind == "nonneg" and val < 0:
            raise argparse.ArgumentTypeError(f"must be >= 0: {text!r}")
        return val
    conv.__name__ = "number"
    return conv


def integer(minimum):
    """argparse type: an integer >= minimum."""
    def conv(text):
        try:
            val = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if val < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}: {text!r}")
        return val
    conv.__name__ = "integer"
    return conv


count, positive_count = integer(0), integer(1)


def drive_scaling(text):
    from incore.experiment.params import DRIVE_SCALINGS
    if text not in DRIVE_SCALINGS:
        raise argparse.ArgumentTypeError(f"choose {' or '.join(DRIVE_SCALINGS)}, got {text!r}")
    return text


def field_name(text):
    from .views.pictures import FIELDS
    if text == "none":
        return None
    if text not in FIELDS:
        raise argparse.ArgumentTypeError(f"unknown field {text!r} (choose {', '.join(FIELDS)} or none)")
    return text


# Options of `vibro run` that map onto RunParams fields: (flag, field, type, help)
RUN_OPTIONS = [
    ("--nu", "nu", finite("pos"), "drive frequency ν [Hz] (5)"),
    ("--fmax", "fmax", finite("nonneg"), "largest compressive force on wall D [N] (2e4)"),
    ("--fmin", "fmin", finite("nonneg"), "smallest compressive force on wall D [N] (0)"),
    ("--g", "g", finite("nonneg"), "gravity [m/s²] (9.81)"),
    ("--duration", "duration", finite("pos"), "simulated time [s] (1)"),
    ("--seed", "seed", count, "seed of the packing prepared when no --sample is given (0)"),
    ("--dt", "dt", finite("pos"), "time step h [s] (2.5e-4)"),
    ("--tol", "tol", finite("pos"), "NLGS 'Quad' tolerance (1.666e-4)"),
    ("--max-iter", "max_iter", count, "NLGS sweeps per step at most (2000)"),
    ("--min-iter", "min_iter", count, "NLGS sweeps before convergence is checked (80; 200 "
     "reach the same accuracy with --chebyshev 0)"),
    ("--error-tol", "error_tol", finite("nonneg"), "NLGS also stops only when the step's "
     "natural-map error (column error) is at most this (0: the Quad rule alone) (1e-4)"),
    ("--res-tol", "res_tol", finite("nonneg"), "NLGS also stops only when the step's "
     "size-free accuracy measure (column res: the RMS residual velocity of the closed contacts "
     "over 9.81 m/s² · dt) is at most this (0: no bound) (0)"),
    ("--relax", "relax", finite("pos"), "NLGS over-relaxation ω in (0, 2) (1)"),
    ("--nlgs-order", "nlgs_order", str, "NLGS sweep order: sequential, coloured (strips "
     "side by side on NUMBA_NUM_THREADS threads: same bits on any number), or auto: coloured "
     f"from {COLOURED_MIN_GRAINS:,} grains, faster there on two free cores (auto)"),
    ("--nlgs-strips", "nlgs_strips", positive_count, "strips of the coloured order (2)"),
    ("--anderson", "anderson", count, "Anderson acceleration depth of NLGS, in [0, 20] (0: plain)"),
    ("--chebyshev", "chebyshev", finite("nonneg"), "ρ of the Chebyshev semi-iteration over NLGS's "
     "sweeps, in [0, 1); --anderson replaces it (0: plain sweeps) (0.95)"),
    ("--theta", "theta", finite("pos"), "θ of the Moreau–Jean scheme, in (0, 1] (0.5)"),
    ("--beta", "beta", finite("nonneg"), "fraction of an overlap beyond the slop removed per step, "
     "in [0, θ) (0.05)"),
    ("--slop", "slop", finite("nonneg"), "overlap left uncorrected [m] (0)"),
    ("--wall-mass", "wall_mass", finite("pos"), "mass of wall D [kg] (15)"),
    ("--drive-scaling", "drive_scaling", drive_scaling,
     "what --fmax, --fmin and --wall-mass mean in a box of another size: force (as given) or "
     "stress (given for the paper's wall height, 0.2249 m, and multiplied by the sample's wall "
     "height over it: the same stress on D); params.json records the values applied (force)"),
    ("--mu", "mu_gg", finite("nonneg"), "grain–grain friction (0.4)"),
    ("--mu-hwall", "mu_hwall", finite("nonneg"), "grain–floor/lid friction (0.4)"),
    ("--mu-vwall", "mu_vwall", finite("nonneg"), "grain–vertical wall friction (0)"),
    ("--stride", "stride", count, "record every N-th step (1)"),
    ("--snapshot-every", "snapshot_every", finite("nonneg"), "seconds between snapshots (0: 1/(20ν))"),
    ("--fclib-every", "fclib_every", finite("nonneg"),
     "write the local problem (W, q, mu) of the first step at or after every S simulated seconds, "
     "with incore's answer (r, u), as DIR/fclib/step_NNNNNNN.hdf5 in FCLIB's HDF5 layout "
     "(incore only; 0: none) (0)"),
]


def build_parser() -> Parser:
    p = Parser(prog="vibro", description="Vibrational dynamics of confined granular materials: "
               "2D contact dynamics of rigid polygons in a box with a harmonically driven wall.")
    p.add_argument("--version", action="version", version=f"vibro {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)

    pp = sub.add_parser("prepare", help="prepare one packing and write DIR/sample.json",
                        description="Grains on a square network, compressed at zero gravity by the "
                        "lid until jammed, gravity on, lid raised 1 cm, settled to rest. The "
                        "protocol scales with the box: for a network H high (s = H / 0.6 m, the "
                        "paper's 12 rows) the lid moves at 0.05·s m/s, and the packing counts as "
                        "jammed when the lid force stays above 5e4 N·(n/95)·s (1.4 M v/dt, M the "
                        "packing's mass) for 40 steps; the compression gives up after 20 s (the "
                        "same share of H at every size). For 95 grains in 0.4 m this is the "
                        "paper's protocol exactly; a bigger box compresses its loose packing at twice the "
                        "step and at most 10 sweeps until it starts to resist, then jams and settles "
                        "with the paper box's solver, the settle with the Chebyshev semi-iteration "
                        "(ρ 0.95) and at least one sweep a step per network row (a tall pile's "
                        "weight reaches the floor about a contact per sweep), from "
                        f"{COLOURED_MIN_GRAINS:,} grains in the coloured order (on both cores, "
                        "as a run of the box). sample.json records "
                        "the resolved values "
                        "(prep.resolved). A packing that does not jam or come to rest in time, or "
                        "whose lid goes past the jam (an overlap over a tenth of the pitch): one "
                        "line on stderr, exit 2, nothing written.")
    pp.add_argument("--seed", type=count, default=0, help="random seed of the grains (0)")
    pp.add_argument("--n-grains", type=count, default=PrepConfig.n_grains, help="number of grains (95)")
    pp.add_argument("--width", type=finite("pos"), default=None,
                    help="box width [m] (default: the paper's aspect, 8 network columns of 0.05 m "
                    "for 95 grains growing as √n, rounded to whole columns: 0.4 m for 95, 1.25 m "
                    "for 950, 4.0 m for 9,500)")
    pp.add_argument("--max-compress-time", type=finite("pos"), default=PrepConfig.max_compress_time,
                    help="give up when not jammed after this long [s] (20)")
    pp.add_argument("--max-settle", type=finite("pos"), default=PrepConfig.max_settle,
                    help="give up when not at rest after this long under gravity [s] (5)")
    pp.add_argument("--out", required=True, help="output folder (sample.json is written in it)")

    pr = sub.add_parser("run", help="one driven run, written as a run directory",
                        description="Run the confined box with wall D free in x under "
                        "f(t) = (fmax+fmin)/2 − (fmax−fmin)/2 sin(2πνt). Defaults are the paper's; "
                        "precedence: defaults < --config < flags.")
    pr.add_argument("--engine", choices=["incore", "yade"], default="incore",
                    help="solver: incore (ours) or yade (YADE 2023.02a on the same packing, "
                    "polygons as sphere clumps; needs `apt-get install yade`; records every "
                    "dt·stride s with its own smaller step; the NLGS options do not apply) (incore)")
    for flag, field, typ, hlp in RUN_OPTIONS:
        pr.add_argument(flag, dest=field, type=typ, default=None, help=hlp)
    pr.add_argument("--sample", help="sample.json to start from (default: prepare one from --seed)")
    pr.add_argument("--config", help="TOML file of run parameters (names as in params.json)")
    pr.add_argument("--out", required=True, help="run directory to write")
    pr.add_argument("--quiet", action="store_true", help="no progress output")

    ps = sub.add_parser("study", help="a whole study: runs, tables, figures, summary.json, report.md",
                        description="Prepare the packings and run every run of a study (a built-in "
                        "name or a study TOML file), skipping finished runs, then analyse them: "
                        "OUT/runs/<key>/, OUT/tables/ (CSV), OUT/figures/ (PNG and PDF), "
                        "OUT/summary.json, OUT/report.md and report.html (one page, figures "
                        "embedded). A killed study started again resumes.")
    ps.add_argument("name", metavar="NAME", help="built-in study (paper: the paper's; crosscheck: incore "
                    "against YADE on the same packings; convergence: incore against its own "
                    "time step, NLGS tolerances and overlap treatment; size: the paper's laws in "
                    "boxes of 95, 380 and 950 grains, same fmax or same stress; longtime: φ over 250 "
                    "periods, its logarithmic and stretched-exponential fits, ν_c from long runs; "
                    "choices: C, the ν exponent, f2/fmax and f3/(m g) against the box width, grain "
                    "density, wall mass, lid gap and wall friction, one at a time) or a study .toml file")
    ps.add_argument("--quick", action="store_true", help="the study's [quick] variant: fewer seeds and points")
    ps.add_argument("--jobs", type=positive_count, default=None,
                    help="worker processes of the local pool (default: the number of cores)")
    ps.add_argument("--scheduler", metavar="ADDR",
                    help="address of a running dask.distributed scheduler (tcp://host:port): run "
                    "there instead of the local pool; workers must see OUT at the same path")
    ps.add_argument("--out", required=True, help="study folder")
    ps.add_argument("--quiet", action="store_true", help="no progress output")

    pb = sub.add_parser("bench", help="performance figures of the solver on a prepared packing",
                        description="The solver's speed on a prepared packing (--sample; default "
                        "the packaged 95-grain paper box) under the paper's drive (5 Hz, 2e4 N): "
                        "ms per step (median and mean), NLGS sweeps, contacts, ns per contact "
                        "sweep, the first step's cost in a fresh process.")
    pb.add_argument("--json", action="store_true", help="print one JSON object")
    pb.add_argument("--duration", type=finite("pos"), default=1.0, help="simulated time [s] (1)")
    pb.add_argument("--sample", help="sample.json of any prepared packing (default: the packaged "
                    "paper box, seed 0; incore/data/box950_seed0.json is a 950-grain one)")
    add_bench_options(pb, RUN_OPTIONS, positive_count)

    fields = "speed, size, rotation, displacement or none"
    pe = sub.add_parser("export", help="write a run's snapshots for ParaView",
                        description="Write RUN_DIR's snapshots as a ParaView time series: run.pvd "
                        "(grains, contacts and walls per time step) and grains.pvd, contacts.pvd, "
                        "walls.pvd, over one .vtu file per part and snapshot (binary: zlib-compressed "
                        "appended data). A previous export in the output folder is replaced whole.")
    pe.add_argument("run_dir", metavar="RUN_DIR", help="a run directory (with snapshots.npz)")
    pe.add_argument("--vtk", action="store_true", help="VTK XML files for ParaView (the only format)")
    pe.add_argument("--every", metavar="N", type=positive_count, default=1,
                    help="every N-th snapshot from the first (1: all)")
    pe.add_argument("--out", metavar="DIR", help="output folder (default RUN_DIR/vtk)")
    pe.add_argument("--ascii", action="store_true",
                    help="values as text in the XML (about 3 times larger; for diffing)")

    pa = sub.add_parser("animate", help="an animation of a run (GIF or MP4)",
                        description="One frame per snapshot: the grains coloured by a field, force "
                        "chains of width ∝ normal force, wall D where it is; beside it f(t), f_g(t) "
                        "and x(t) with a cursor. Colour and force scales are fixed over the frames (speed on a "
                        "log scale of 3 decades).")
    pa.add_argument("run_dir", metavar="RUN_DIR", help="a run directory (with snapshots.npz)")
    pa.add_argument("--out", metavar="FILE", help="FILE.gif or FILE.mp4 (H.264); "
                    "default RUN_DIR/animation.gif")
    pa.add_argument("--field", metavar="F", type=field_name, default="speed",
                    help=f"grain colour: {fields} (speed)")
    pa.add_argument("--every", metavar="N", type=positive_count, default=1,
                    help="one frame per N-th snapshot from the first (1: all)")
    pa.add_argument("--fps", metavar="X", type=finite("pos"), default=10.0, help="frames per second (10)")
    pa.add_argument("--no-forces", dest="forces", action="store_false", help="no force chains")

    ps = sub.add_parser("show", help="a picture of the packing and force network at one instant",
                        description="The snapshot nearest to T: grains coloured by a field, force "
                        "chains of width ∝ normal force, the walls.")
    ps.add_argument("run_dir", metavar="RUN_DIR", help="a run directory (with snapshots.npz)")
    ps.add_argument("--t", type=finite("nonneg"), required=True, help="time T [s] (the nearest snapshot is drawn)")
    ps.add_argument("--out", metavar="FILE", help="FILE.png (or .pdf, .svg); default RUN_DIR/still_tT.png")
    ps.add_argument("--field", metavar="F", type=field_name, default="speed", help=f"grain colour: {fields} (speed)")
    ps.add_argument("--no-forces", dest="forces", action="store_false", help="no force chains")
    return p


def load_config(path) -> dict:
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise UsageError(f"config file not found: {path}") from None
    except IsADirectoryError:
        raise UsageError(f"config path is a directory: {path}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise UsageError(f"config file {path} is not valid TOML ({e})") from None
    data = data.get("run", data)
    if not isinstance(data, dict):
        raise UsageError(f"config file {path}: 'run' must be a table")
    known = {f.name: f.type for f in dataclasses.fields(RunParams)}
    values = {}
    for k, v in data.items():
        if k not in known:
            raise UsageError(f"config file {path}: unknown parameter {k!r}")
        if known[k] in (str, "str"):
            if not isinstance(v, str):
                raise UsageError(f"config file {path}: {k} must be a string, got {v!r}")
            values[k] = v
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise UsageError(f"config file {path}: {k} must be a number, got {v!r}")
        if known[k] in (int, "int"):
            if isinstance(v, float) and not v.is_integer():   # 1.5, inf, nan: no silent int()
                raise UsageError(f"config file {path}: {k} must be an integer, got {v!r}")
            values[k] = int(v)
        else:
            try:
                values[k] = float(v)
            except OverflowError:
                raise UsageError(f"config file {path}: {k} is too large, got {v!r}") from None
    return values


def resolve_run(args) -> RunParams:
    values = load_config(args.config) if args.config else {}
    for _, field, _, _ in RUN_OPTIONS:
        val = getattr(args, field)
        if val is not None:
            values[field] = val
    try:
        return RunParams(**values).validate()
    except ValueError as e:
        raise UsageError(str(e)) from None


def prepared_sample(seed: int, cfg: PrepConfig = PrepConfig(), quiet=False) -> dict:
    """The packing of this seed, prepared once and kept in the cache folder."""
    return samples.prepared_sample(seed, cfg, progress=None if quiet else prep_reporter())


def cmd_prepare(args):
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"output path exists and is not a directory: {out}")
    try:   # refuse before the (long) preparation, not at mkdir afterwards
        check_parent(out)
    except RunDirError as e:
        raise UsageError(str(e)) from None
    if args.n_grains < 1:
        raise UsageError("--n-grains must be at least 1")
    width = args.width if args.width is not None else paper_aspect_width(args.n_grains)
    try:
        cfg = PrepConfig(n_grains=args.n_grains, width=width,
                         max_compress_time=args.max_compress_time, max_settle=args.max_settle)
        note_compiling()
        sample = validate_sample(prepare(args.seed, cfg, progress=prep_reporter()))   # what run takes
    except (ValueError, PrepError) as e:
        raise UsageError(str(e)) from None
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "sample.json", sample)
    print(f"wrote {out / 'sample.json'}: {len(sample['grains'])} grains in {width:g} m, "
          f"phi (control volume) = {sample['phi_cv']:.4f}, phi (up to the top) = "
          f"{sample['phi_top']:.4f}, phi (box) = {sample['phi_box']:.4f}, "
          f"lid gap = {sample['box']['height'] - sample['top']:.4f} m, jammed after "
          f"{sample['log']['compress_time']:.2f} s, at rest after {sample['log']['settle_time']:.2f} s")


def cmd_run(args):
    run = resolve_run(args)
    out = Path(args.out)
    if args.engine == "yade":
        from .running.yade_engine import INSTALL_HINT, yade_available
        if run.fclib_every > 0:
            raise UsageError("--fclib-every needs --engine incore (YADE has no local problem)")
        if not yade_available():
            raise UsageError(INSTALL_HINT)
    if args.sample:
        try:
            sample = load_sample(args.sample)
        except SampleError as e:
            raise UsageError(str(e)) from None
    else:
        sample = None
    try:   # refuse a bad output folder before preparing anything
        if sample is not None:
            check_out(out, params_record(run, sample), engine=args.engine)
        elif run.drive_scaling == "force":      # the packing to prepare: PrepConfig's grains
            check_out(out, {"params": dataclasses.asdict(run.for_grains(PrepConfig().n_grains))},
                      engine=args.engine)
        else:   # "stress" on a packing still to prepare: its wall height is not known yet
            check_parent(out)
    except RunDirError as e:
        raise UsageError(str(e)) from None
    if args.engine != "yade" or sample is None:      # incore runs, or prepares the packing
        note_compiling(args.quiet)
    if sample is None:
        try:
            sample = prepared_sample(run.seed, quiet=args.quiet)
        except PrepError as e:
            raise UsageError(str(e)) from None
    from .running.progress import run_bar
    progress, close_bar = run_bar(run.n_steps, args.quiet)   # tqdm on a tty, else a line a tenth
    if args.engine == "yade":
        from .running.yade_engine import YadeError, execute_yade
        try:
            info = execute_yade(sample, run, out, sample_path=args.sample, progress=progress)
        except (YadeError, RunDirError) as e:
            raise UsageError(str(e)) from None
        finally:
            close_bar()
        print(f"wrote {out}: {info['steps']} YADE steps of {info['dt']:.3g} s, "
              f"{info['wall_time_s']:.1f} s")
        return
    try:
        info = execute(sample, run, out, sample_path=args.sample, progress=progress)
    except (RunDirError, RunParamsError) as e:
        raise UsageError(str(e)) from None
    finally:
        close_bar()
    print(f"wrote {out}: {info['steps']} steps, {info['unconverged_steps']} not converged, "
          f"{info['wall_time_s']:.1f} s")


def cmd_study(args):
    from .outputs import report
    from .running import runner, study as study_mod
    try:
        st = study_mod.load(args.name, quick=args.quick)
    except study_mod.StudyError as e:
        raise UsageError(str(e)) from None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"output path exists and is not a directory: {out}")
    try:
        check_parent(out)
    except RunDirError as e:
        raise UsageError(str(e)) from None
    if out.exists() and any(out.iterdir()) and not (out / "study.json").exists():
        raise UsageError(f"output folder {out} is not empty and holds no study")
    jobs = args.jobs or os.cpu_count() or 1
    if args.scheduler:   # reach the cluster before anything is written
        try:
            runner.check_scheduler(args.scheduler)
        except RuntimeError as e:
            raise UsageError(str(e)) from None
    info = runner.run_study(st, out, jobs=jobs, scheduler=args.scheduler, quiet=args.quiet)
    info.update(jobs=jobs, scheduler=args.scheduler)
    fin = report.finish(st, out, info, jobs=min(jobs, os.cpu_count() or 1))   # analysis: here
    s = fin["summary"]
    print(f"wrote {out}: {info['ran']} runs made, {info['skipped']} already done, "
          f"{len(info['failed'])} failed; {fin['wall_time_s']:.1f} s; "
          f"Δx_max ∝ ν^{s['dx_max_exponent_nu']['value']:.2f}, C = {s['C']['value']:.3g}; "
          f"report: {out / 'report.md'}")
    for line in fin.get("headline", []):
        print(line)
    return 1 if info["failed"] else 0


def cmd_bench(args):
    from .bench import bench, solver_overrides
    try:   # SampleError is a ValueError
        sample = load_sample(args.sample) if args.sample else None
        note_compiling()
        res = bench(sample=sample, duration=args.duration, threads=args.threads,
                    tile=tuple(args.tile), **solver_overrides(vars(args)))
    except ValueError as e:
        raise UsageError(str(e)) from None
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:28s} {v}")


def cmd_export(args):
    from .views.vtkexport import export_vtk
    if not args.vtk:
        raise UsageError("choose an output format: --vtk")
    pvd = export_vtk(args.run_dir, args.out, every=args.every, ascii=args.ascii)
    print(f"wrote {pvd} (open it in ParaView)")


def cmd_animate(args):
    from .views.pictures import animate
    out = animate(args.run_dir, args.out, field=args.field, every=args.every, fps=args.fps,
                  forces=args.forces)
    print(f"wrote {out}")


def cmd_show(args):
    from .views.pictures import show
    out = show(args.run_dir, args.t, args.out, color_by=args.field, forces=args.forces)
    print(f"wrote {out}")


def main(argv=None) -> int:
    parser = build_parser()
    warnings.formatwarning = lambda msg, *a, **k: f"vibro: warning: {msg}\n"   # one line each
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        rc = {"prepare": cmd_prepare, "run": cmd_run, "study": cmd_study, "bench": cmd_bench,
              "export": cmd_export, "animate": cmd_animate, "show": cmd_show}[args.command](args)
    except (UsageError, *VIEW_ERRORS) as e:
        print(f"vibro: error: {e}", file=sys.stderr)
        return 2
    except RunawayError as e:          # the run failed: its folder keeps the last checkpoint
        print(f"vibro: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("vibro: interrupted", file=sys.stderr)
        return 130
    return rc or 0


if __name__ == "__main__":
    sys.exit(main())
