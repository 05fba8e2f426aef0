"""Prepared packings, made once per (seed, preparation settings) and kept in a cache folder.

A study's packing is set by (seed, g, n_grains, a variant's prep): `study_config` gives its
preparation, the paper's protocol in a box of the paper's aspect ratio (PrepConfig(g=g) for 95
grains) with the variant's PrepConfig values, if any.

The cache is $VIBRO_CACHE/samples (default ~/.cache/vibro/samples); entries are written
atomically, and a damaged one is prepared again.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

from incore import __version__
from incore.experiment.prepare import (FAST_COMPRESS, PAPER_N_GRAINS, PrepConfig,
                                       paper_aspect_width, prepare, settle_order)
from incore.experiment.sample import SampleError, load_sample
from incore.experiment.rundir import write_json


def cache_dir() -> Path:
    return Path(os.environ.get("VIBRO_CACHE", Path.home() / ".cache" / "vibro"))


def study_config(g: float, n_grains: int = PAPER_N_GRAINS, prep: dict | None = None) -> PrepConfig:
    """How a study prepares its packings of `n_grains` under gravity g: the paper's protocol
    (scaled with the box) and aspect ratio; for 95 grains exactly PrepConfig(g=g). `prep`: a
    variant's PrepConfig values (width, density, lid_gap, ...), which replace those."""
    return PrepConfig(**{"n_grains": int(n_grains), "width": paper_aspect_width(n_grains), "g": g,
                         **(prep or {})})


# Rough CPU seconds of a preparation on this machine (95 grains ~8 s, 300 ~30 s, 950 ~2 min):
# the progress bar's weights and the longest-first order of the preparations.
def estimated_prep_cost(n_grains: int) -> float:
    return 8.0 * (n_grains / PAPER_N_GRAINS) ** 1.2


def sample_key(seed: int, cfg: PrepConfig = PrepConfig()) -> str:
    """The cache key of a packing: the seed and the settings it is prepared with, and for a box
    bigger than the paper's the fast compression's settings (prepare.FAST_COMPRESS: they are in
    the code, not in PrepConfig; a packing made before them is not served), and the settle's
    order where it is not the solver's (prepare.settle_order). The paper box's keys are what
    they always were."""
    blob = [__version__, seed, dataclasses.asdict(cfg)]
    if cfg.scaled and cfg.n_grains > PAPER_N_GRAINS:
        blob.append(FAST_COMPRESS)
        settle = settle_order(cfg.n_grains)      # from 5,000 grains the settle is coloured
        if settle:
            blob.append(settle)
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]


def prepared_sample(seed: int, cfg: PrepConfig = PrepConfig(), progress=None) -> dict:
    """The packing of this seed and preparation, from the cache or prepared now."""
    path = cache_dir() / "samples" / f"seed{seed}-{sample_key(seed, cfg)}.json"
    if path.exists():
        try:
            return load_sample(path)
        except SampleError:
            pass   # a damaged cache entry: prepare again
    sample = prepare(seed, cfg, progress=progress)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, sample)
    return sample
