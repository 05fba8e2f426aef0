"""Looking at one run: its snapshots as pictures, animations and a ParaView time series.

    snapshots.py  reading sample.json and snapshots.npz into frames (json and numpy only)
    pictures.py   a packing with its force network, a still, an animation (matplotlib)
    vtkexport.py  the snapshots as VTK XML files for ParaView

Reads run directories written by either engine. May import `studies.analysis`, numpy and
matplotlib; never `incore` (no solver) and never `studies.running` (no runner).
"""
