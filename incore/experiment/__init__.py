"""The experiment built on the mechanics: the paper's confined box and what a run writes.

    params.py     `RunParams`: every parameter of a driven run (SI), as params.json records it
    sample.py     the sample file (a prepared packing): format, validation, loading, impulses
    box.py        the box's walls, the control volume of φ, `build_run` (wall D under f(t))
    prepare.py    `PrepConfig` and `prepare`: square network, zero-g compression, settling
    recorder.py   the columns of timeseries.csv and snapshots: one row per recorded step
    rundir.py     one run as a run directory: atomic files, checkpoint and resume, DONE
    fclib.py      a step's local problem as an FCLIB HDF5 file (h5py), and its reader

May import `incore.mechanics`, numpy, scipy.sparse and h5py (fclib.py) and the standard
library; never `studies` or plotting.
"""
