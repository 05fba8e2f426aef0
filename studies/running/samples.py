"""Prepared packings, made once per (seed, preparation settings) and kept in a cache folder.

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
from incore.experiment.prepare import PrepConfig, prepare
from incore.experiment.sample import SampleError, load_sample
from incore.experiment.rundir import write_json


def cache_dir() -> Path:
    return Path(os.environ.get("VIBRO_CACHE", Path.home() / ".cache" / "vibro"))


def sample_key(seed: int, cfg: PrepConfig = PrepConfig()) -> str:
    return hashlib.sha256(json.dumps([__version__, seed, dataclasses.asdict(cfg)],
                                     sort_keys=True).encode()).hexdigest()[:16]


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
