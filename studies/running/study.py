"""Studies as data: a TOML file expanded into runs, each identified by a key (YADE's sweep tables).

A study file has `name`, `engine` (or `engines`, a list: every point then runs on each engine,
from the same prepared packings; an entry may name a `[variants.NAME]` table, an engine with
settings of its own: YADE `options` such as its time step, or for incore `params`, RunParams
values that replace the base's and the sweep's, e.g. half the time step; and for either engine
`prep`, PrepConfig values its packings are prepared with, e.g. another box width: a variant with
`prep` runs on packings of its own), `seeds`, `min_periods`, `min_duration`, a `[base]` table of
RunParams fields, `[[sweep]]` tables (name, parameter, values), an optional `[analysis]` table
and an optional `[quick]` table that replaces `seeds`, `engines`, `min_periods`, `min_duration` and the
values of named sweeps. An optional `n_grains` list (default [95], the paper's box; also in
`[quick]`) gives the sizes of the packings: every point runs on packings of each size, prepared
with the paper's aspect ratio. Every (sweep point, size, seed) is one run; the duration is
max(min_duration, min_periods / ν) unless the base or a sweep sets `duration`. A run's key is
readable and unique: ``nu5-fmax20000-g9.81-s0-<8 hex of the resolved parameters>``, with
``-n380`` before the seed for packings of another size than 95 grains (so the keys of the
paper's box are what they were before sizes existed); a variant's `prep` enters the hash only
when it has one (the keys of the other studies are what they were before).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from incore.experiment.params import RunParams, without_later_defaults
from incore.experiment.prepare import PAPER_N_GRAINS

ENGINES = ("incore", "yade")
BUILTIN = ("paper", "crosscheck", "convergence", "size", "longtime", "choices")
# PrepConfig fields a variant's `prep` may set (n_grains and g come from the study and the run)
PREP_FIELDS = ("width", "density", "lid_gap", "pitch", "lid_speed", "stop_force")


class StudyError(ValueError):
    """A study file that cannot be used (message is one line)."""


@dataclass(frozen=True)
class RunSpec:
    key: str
    engine: str                   # the solver: "incore" or "yade"
    seed: int
    params: dict                  # every RunParams field, resolved
    sweeps: tuple = ()            # names of the sweeps this point belongs to
    label: str = ""               # the engine's name in the study (a variant's name), default engine
    options: dict = field(default_factory=dict)   # engine settings of a variant (e.g. yade dt_factor)
    n_grains: int = PAPER_N_GRAINS                # grains of its packing (paper's aspect ratio)
    prep: dict = field(default_factory=dict)      # PrepConfig values of its packing (a variant's)

    def run_params(self) -> RunParams:
        return RunParams(**self.params)


@dataclass(frozen=True)
class Study:
    name: str
    engine: str                   # the first engine (the one the paper's numbers come from)
    seeds: tuple
    base: dict
    sweeps: tuple                 # ((name, parameter, values), ...)
    min_periods: float = 4.0
    min_duration: float = 1.0
    analysis: dict = field(default_factory=dict)
    description: str = ""
    source: str = ""
    engines: tuple = ()           # every engine, each runs every point on the same packings
    variants: dict = field(default_factory=dict)  # name -> {"engine", "options", "params"}
    n_grains: tuple = (PAPER_N_GRAINS,)           # the sizes of the packings

    def all_engines(self) -> tuple:
        return self.engines or (self.engine,)

    def runs(self) -> list:
        """The runs of the study, one per distinct (parameters, seed), in a stable order."""
        specs = {}
        for sname, param, values in self.sweeps:
            for val in values:
                point = dict(self.base)
                point[param] = val
                if "duration" not in point:
                    nu = float(point.get("nu", RunParams.nu))
                    point["duration"] = max(self.min_duration, self.min_periods / nu)
                for n, seed, label in ((n, s, e) for e in self.all_engines() for n in self.n_grains
                                       for s in self.seeds):
                    var = self.variants.get(label, {})
                    engine, options = var.get("engine", label), dict(var.get("options", {}))
                    values_ = dict(point, **var.get("params", {}), seed=int(seed))
                    try:
                        rp = RunParams(**values_).validate()
                    except (TypeError, ValueError) as e:
                        raise StudyError(f"study {self.name}: sweep {sname} value {val}: {e}") from None
                    # the NLGS order for its box; YADE has none: its keys keep "sequential"
                    rp = rp.for_grains(n if engine == "incore" else 1)
                    params = dataclasses.asdict(rp)
                    prep = dict(var.get("prep", {}))
                    key = run_key(label, params, options, n, prep)
                    if key in specs:
                        old = specs[key]
                        specs[key] = dataclasses.replace(old, sweeps=old.sweeps + (sname,))
                    else:
                        specs[key] = RunSpec(key, engine, int(seed), params, (sname,), label,
                                             options, int(n), prep)
        return list(specs.values())

    def record(self) -> dict:
        return {"name": self.name, "engine": self.engine, "engines": list(self.all_engines()),
                "variants": self.variants,
                "seeds": list(self.seeds), "n_grains": list(self.n_grains),
                "base": self.base, "sweeps": [list(s) for s in self.sweeps],
                "min_periods": self.min_periods, "min_duration": self.min_duration,
                "analysis": self.analysis, "description": self.description,
                "source": self.source}


def run_key(engine: str, params: dict, options: dict | None = None,
            n_grains: int = PAPER_N_GRAINS, prep: dict | None = None) -> str:
    """Readable key of a run; `engine` is the study's name for it (an engine or a variant);
    the size of the packing enters the key (and its hash) only when it is not the paper's, and
    the preparation's settings only when a variant sets some."""
    other = n_grains != PAPER_N_GRAINS
    blob = ([engine, without_later_defaults(params)] + ([options] if options else [])
            + ([{"n_grains": int(n_grains)}] if other else [])
            + ([{"prep": dict(sorted(prep.items()))}] if prep else []))
    h = hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:8]
    pre = "" if engine == "incore" else f"{engine}-"
    size = f"-n{n_grains}" if other else ""
    return (f"{pre}nu{params['nu']:g}-fmax{params['fmax']:g}-g{params['g']:g}{size}"
            f"-s{params['seed']}-{h}")


def _need(cond, msg):
    if not cond:
        raise StudyError(msg)


def parse(data: dict, quick: bool = False, source: str = "") -> Study:
    """A Study from the parsed TOML tables (StudyError on anything malformed)."""
    where = source or "study"
    known = {f.name for f in dataclasses.fields(RunParams)}
    name = data.get("name", Path(source).stem if source else "study")
    _need(isinstance(name, str) and name, f"{where}: name must be a non-empty string")
    engines = data.get("engines", [data.get("engine", "incore")])
    _need(isinstance(engines, list) and engines and len(set(engines)) == len(engines),
          f"{where}: engines must be a non-empty list without repeats")
    variants = data.get("variants", {})
    _need(isinstance(variants, dict), f"{where}: [variants] must be a table")
    for vname, var in variants.items():
        _need(re.fullmatch(r"[a-z][a-z0-9_]*", vname) is not None,
              f"{where}: variant name {vname!r} must be lower-case letters, digits and _")
        _need(isinstance(var, dict) and var.get("engine") in ENGINES,
              f"{where}: variant {vname!r} needs engine = one of {', '.join(ENGINES)}")
        _need(vname not in ENGINES, f"{where}: a variant cannot be named like an engine ({vname!r})")
        opts = var.get("options", {})
        _need(isinstance(opts, dict), f"{where}: variant {vname!r}: options must be a table")
        prep = var.get("prep", {})
        _need(isinstance(prep, dict), f"{where}: variant {vname!r}: prep must be a table")
        for k, v in prep.items():
            _need(k in PREP_FIELDS, f"{where}: variant {vname!r}: prep has an unknown or fixed "
                  f"field {k!r} (one of {', '.join(PREP_FIELDS)})")
            _need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                  and v > 0, f"{where}: variant {vname!r}: prep {k} must be a positive number")
        over = var.get("params", {})
        _need(isinstance(over, dict), f"{where}: variant {vname!r}: params must be a table")
        _need(not over or var["engine"] == "incore",
              f"{where}: variant {vname!r}: only incore variants take params")
        for k, v in over.items():
            _need(k in known and k != "seed",
                  f"{where}: variant {vname!r}: params has an unknown parameter {k!r}")
            if k == "drive_scaling":   # checked by RunParams.validate with the runs
                _need(isinstance(v, str), f"{where}: variant {vname!r}: params {k} must be a string")
                continue
            _need(isinstance(v, (int, float)) and not isinstance(v, bool),
                  f"{where}: variant {vname!r}: params {k} must be a number")
        if var["engine"] == "yade":
            from .yade_engine import DEFAULT_OPTIONS   # importable without YADE
            bad = sorted(set(opts) - set(DEFAULT_OPTIONS))
            _need(not bad, f"{where}: variant {vname!r}: unknown yade option(s) {', '.join(bad)}")
            _need(all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0
                      for v in opts.values() if not isinstance(v, str)),
                  f"{where}: variant {vname!r}: yade options must be positive numbers")
        else:
            _need(not opts, f"{where}: variant {vname!r}: the incore engine takes no options "
                  "(give RunParams values as params = {...} instead)")
    q = data.get("quick", {}) if quick else {}
    _need(isinstance(q, dict), f"{where}: [quick] must be a table")
    if "engines" in q:
        _need(isinstance(q["engines"], list) and q["engines"]
              and all(e in engines for e in q["engines"]),
              f"{where}: [quick] engines must be a non-empty list of the study's engines")
        engines = q["engines"]
    for engine in engines:
        _need(engine in ENGINES or engine in variants,
              f"{where}: engine must be one of {', '.join(ENGINES)} or a [variants] name, got {engine!r}")
    engine = engines[0]
    base = data.get("base", {})
    _need(isinstance(base, dict), f"{where}: [base] must be a table")
    for k, v in base.items():
        _need(k in known, f"{where}: [base] has an unknown parameter {k!r}")
        if k == "drive_scaling":
            _need(isinstance(v, str), f"{where}: [base] {k} must be a string")
            continue
        _need(isinstance(v, (int, float)) and not isinstance(v, bool),
              f"{where}: [base] {k} must be a number")
    seeds = data.get("seeds", [0])
    sweeps_in = data.get("sweep", [])
    _need(isinstance(sweeps_in, list) and sweeps_in, f"{where}: needs at least one [[sweep]]")
    seeds = q.get("seeds", seeds)
    sizes = q.get("n_grains", data.get("n_grains", [PAPER_N_GRAINS]))
    _need(isinstance(sizes, list) and sizes and len(set(sizes)) == len(sizes)
          and all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in sizes),
          f"{where}: n_grains must be a non-empty list of distinct integers >= 1")
    _need(isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool)
                                                   and s >= 0 for s in seeds),
          f"{where}: seeds must be a non-empty list of integers >= 0")
    sweeps = []
    for i, sw in enumerate(sweeps_in):
        _need(isinstance(sw, dict), f"{where}: sweep {i} must be a table")
        sname = sw.get("name", sw.get("parameter"))
        param = sw.get("parameter")
        _need(param in known, f"{where}: sweep {sname!r} varies an unknown parameter {param!r}")
        values = q.get(sname, sw.get("values"))
        _need(isinstance(values, list) and values and
              all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                  for v in values),
              f"{where}: sweep {sname!r} needs a non-empty list of numbers")
        sweeps.append((str(sname), str(param), tuple(float(v) for v in values)))
    for k in q:
        _need(k in ("seeds", "engines", "n_grains", "min_periods", "min_duration") or any(k == s[0] for s in sweeps),
              f"{where}: [quick] names no sweep {k!r}")
    mp = q.get("min_periods", data.get("min_periods", 4))
    md = q.get("min_duration", data.get("min_duration", 1.0))
    _need(isinstance(mp, (int, float)) and mp > 0, f"{where}: min_periods must be > 0")
    _need(isinstance(md, (int, float)) and md > 0, f"{where}: min_duration must be > 0")
    analysis = data.get("analysis", {})
    _need(isinstance(analysis, dict), f"{where}: [analysis] must be a table")
    swept = {s[1] for s in sweeps}
    for vname, var in variants.items():
        both = sorted(swept & set(var.get("params", {})))
        _need(not both, f"{where}: variant {vname!r}: params sets the swept {', '.join(both)}")
    st = Study(name=name + ("-quick" if quick else ""), engine=engine,
               seeds=tuple(int(s) for s in seeds), base=dict(base), sweeps=tuple(sweeps),
               min_periods=float(mp), min_duration=float(md), analysis=analysis,
               description=str(data.get("description", "")), source=source,
               engines=tuple(engines) if len(engines) > 1 else (), n_grains=tuple(sizes),
               variants={k: {"engine": v["engine"], "options": dict(v.get("options", {})),
                             **({"params": dict(v["params"])} if v.get("params") else {}),
                             **({"prep": {p: float(x) for p, x in v["prep"].items()}}
                                if v.get("prep") else {})}
                         for k, v in variants.items()})
    st.runs()   # validates every run's parameters
    return st


def load(name_or_path: str, quick: bool = False) -> Study:
    """A built-in study by name ('paper') or a study TOML file."""
    if name_or_path in BUILTIN:
        text = resources.files("studies").joinpath(f"data/{name_or_path}.toml").read_text()
        source = f"built-in:{name_or_path}"
    else:
        p = Path(name_or_path)
        if p.suffix != ".toml" and not p.exists():
            raise StudyError(f"unknown study {name_or_path!r}: give one of "
                             f"{', '.join(BUILTIN)} or a .toml file")
        try:
            text = p.read_text()
        except FileNotFoundError:
            raise StudyError(f"study file not found: {p}") from None
        except IsADirectoryError:
            raise StudyError(f"study path is a directory: {p}") from None
        except UnicodeDecodeError:
            raise StudyError(f"study file {p} is not text") from None
        source = str(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise StudyError(f"study file {source} is not valid TOML ({e})") from None
    return parse(data, quick=quick, source=source)
