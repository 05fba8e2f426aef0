"""The shape every study kind plugs in through, below every output module.

A study kind (size, long-time, convergence, choices, the engines' cross-check) is one module of
`outputs/` with a module-level `KIND = Kind(...)`; `outputs/kinds.py` lists them once. The
generic path (report.finish) asks the study's kind for the runs its paper table is made of
(`reference`), then for its `Section`: its summary.json entry, its tables, its figures and its
part of the report. report.md's writer lists the sections in one place (report.sections).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np


@dataclass
class Section:
    """What one study kind adds to a study's outputs."""
    key: str                      # summary.json key
    title: str                    # the report's section title
    summary: dict                 # summary.json[key] (NaN allowed: cleaned on writing)
    lines: list = field(default_factory=list)     # the section's Markdown body, no title
    figures: list = field(default_factory=list)   # [(name, builder(fig), figsize)]
    tables: dict = field(default_factory=dict)    # name -> DataFrame: tables/<name>.csv
    extra: dict = field(default_factory=dict)     # more summary.json entries, by key


def _default_applies(name):
    return lambda study: study.analysis.get(name) is not None


@dataclass(frozen=True)
class Kind:
    """A study kind. section(res_all, res, study, summ) -> Section, with res_all every run, res
    the reference runs (`reference(res_all, study)`, default: the first engine's) and summ the
    generic summary made of res. headline(entry) -> lines `vibro study` prints."""
    name: str
    title: str
    section: Callable
    applies: Callable | None = None    # default: the study's [analysis] has a `name` entry
    reference: Callable | None = None
    headline: Callable | None = None

    def is_for(self, study) -> bool:
        return (self.applies or _default_applies(self.name))(study)


def clean(o):
    """JSON-safe: NaN/inf → None, numpy scalars → Python."""
    if isinstance(o, dict):
        return {k: clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [clean(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o
