"""Pure analysis: table in, table out, with documented columns and units (SI).

    cycle.py    the wall's jam/unjam cycle per drive period, states, compaction, inertia number,
                ensemble means and intervals
    model.py    the paper's model of the wall's motion (active and passive branches) and its fit
    scaling.py  power laws, the collapse Δx_max = C (m g / fmax)(g / ν²), ν_c of η(ν)
    compaction_laws.py  φ per period, the logarithmic and stretched-exponential laws, AIC, η short/long

Reads the run directory's tables only (one schema for every engine). May import numpy, scipy
and pandas; never `incore`, matplotlib, or another sub-package of `studies`.
"""
