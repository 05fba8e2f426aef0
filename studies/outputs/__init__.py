"""A study's outputs: tables, figures, the engines' comparison and the report.

    results.py     run directories → tables/runs.csv, periods.csv, points.csv, summary.json
    figures.py     the paper's figures 2–21 (one function per figure, one entry point)
    crosscheck.py  several engines on the same packings: ratios, exponents, figures
    longtime.py    long-time compaction: φ(n), x_j(n), jammed fraction, anisotropy, law fits
    report.py      report.md: paper against ours with intervals, parameters, wall time

May import `studies.analysis`, `studies.views`, `incore.experiment.rundir` (atomic writes),
pandas and matplotlib; never the solver's mechanics or `studies.running`.
"""
