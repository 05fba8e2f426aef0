"""Running things: studies as data, the packings they need, the runner, the YADE engine, Siconos.

    study.py        a study (TOML in studies/data) expanded into runs, each with a key and a seed
    samples.py      the prepared packings of a study, cached by their preparation parameters
    runner.py       runs a study's runs (local process pool or a Dask cluster), with progress
    progress.py     the study's bar, moved during runs by their progress.json; vibro run's bar
    yade_engine.py  the same run directory made by YADE (a subprocess under Debian's python)
    siconos_engine.py  Siconos's fc2d solvers on a run's FCLIB files (a subprocess under
                    Debian's python3) and their answers compared with incore's

May import `incore` and the standard library; never `studies.outputs` or plotting.
"""
