"""Looking at one run: its snapshots as pictures, animations and a ParaView time series.

    snapshots.py  reading sample.json and snapshots.npz into frames (json and numpy only)
    pictures.py   a packing with its force network, a still, an animation (matplotlib)
    movie.py      frames to a GIF (Pillow) or an MP4 (imageio-ffmpeg's bundled ffmpeg)
    vtkexport.py  the snapshots as VTK XML files for ParaView

Reads run directories written by either engine. May import `studies.analysis`, numpy,
matplotlib, pillow and imageio-ffmpeg; never `incore` (no solver) and never `studies.running`
(no runner).
"""
