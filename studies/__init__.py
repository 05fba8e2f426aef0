"""studies: what is done with runs, whichever engine made them.

    analysis/   pure functions on a run's tables (the jam/unjam cycle, the model, scaling
                laws): imports neither incore nor matplotlib, so it reads any engine's runs
    views/      looking at one run: snapshot reading, pictures and animations, VTK export
    running/    studies as data, the packings they need, the runner (local pool or Dask),
                the YADE engine
    outputs/    a study's tables, figures, cross-check and report
    cli.py      the `vibro` command line, on top of all of them; bench.py, `vibro bench`
"""
