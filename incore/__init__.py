"""incore: a nonsmooth contact dynamics (Moreau–Jean, NLGS) solver for rigid 2D polygons.

    mechanics/    geometry, flat-array layout, the numba kernels by stage, the numpy reference
                  backend, and `Simulation` (imports nothing from experiment/)
    experiment/   the paper's confined box built on it: run parameters, sample format,
                  preparation protocol, recorder, run directory
"""
__version__ = "0.1.0"
