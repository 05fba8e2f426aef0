"""The mechanics: rigid 2D polygons, their contacts, and the Moreau–Jean / NLGS time step.

    layout.py     the flat arrays' columns, the step's parameter vector, shared constants and
                  the warm-start key codec: the only thing the two backends share
    geometry.py   polygons: area, centroid, inertia, the paper's grain mix, exact clipped areas
    detect.py     stage 1 of the step: vertices at q_m, broad phase, narrow phase (numba)
    solve.py      stages 2–4: local problem and its free term q, warm start, NLGS, impulse
                  memory (numba); residual.py: the natural-map error and the accuracy measure
    kernels.py    the step itself, calling the stages in order (numba)
    reference.py  the same step in plain numpy and Python, written apart, to test the kernels
                  (its detection stage in reference_detect.py)
    system.py     `Simulation`: bodies and walls as flat arrays, the wrapper that steps them
                  (threads.py: the thread count it steps on, chosen by timing)
    problem.py    the last step's local problem as matrices: H, W = H M⁻¹ Hᵀ (scipy.sparse),
                  q, μ and the answer (r, u), checked against the kernels' blocks

May import numpy and numba only (problem.py: scipy.sparse too, outside the step); knows
nothing of the confined box, sample files or run directories (those are `incore.experiment`), and never imports `studies` or plotting.
"""
