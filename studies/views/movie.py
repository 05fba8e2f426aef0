"""Frames to a movie file: GIF through Pillow, MP4 (H.264) through the ffmpeg that the
imageio-ffmpeg wheel bundles.

`movie_writer(path, size, fps)` is a context manager yielding `write(rgba)`, one call per frame
of `size` = (width, height) pixels, rgba an (height, width, 4) uint8 array as the Agg canvas
gives it (`np.asarray(canvas.buffer_rgba())`). The file is whole when the block ends without
an error.

Why not matplotlib's animation writers: their grab_frame re-renders the whole figure through
savefig for every frame, where the caller has just drawn it on its canvas; and FFMpegWriter
finds ffmpeg through a process-wide rcParam. `imageio_ffmpeg.write_frames` takes the raw
frames on a pipe, runs the binary it ships (so a pip install is enough, no system ffmpeg),
builds the H.264 command line (yuv420p for every player, crf from a quality, frame size
aligned to the codec's macro blocks) and reports ffmpeg's errors.
"""
from __future__ import annotations

import shutil
from contextlib import contextmanager

import numpy as np
from PIL import Image

MP4_QUALITY = 7        # imageio-ffmpeg's 0–10 scale: crf 15, thin force chains stay sharp


def ffmpeg_exe():
    """Path of an ffmpeg binary: the one of the imageio-ffmpeg wheel, else one on PATH, else
    None."""
    try:
        import imageio_ffmpeg
        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


@contextmanager
def movie_writer(path, size, fps, quality=MP4_QUALITY):
    width, height = size
    if str(path).lower().endswith(".mp4"):
        import imageio_ffmpeg
        if width % 2 or height % 2:
            raise ValueError(f"H.264 needs an even frame size, got {width} x {height}")
        gen = imageio_ffmpeg.write_frames(str(path), (width, height), fps=fps, quality=quality,
                                          pix_fmt_in="rgb24", macro_block_size=2,
                                          ffmpeg_log_level="error")
        gen.send(None)

        def write(rgba):
            gen.send(np.ascontiguousarray(rgba[:, :, :3]).tobytes())
        try:
            yield write
        finally:
            gen.close()          # waits for ffmpeg to finish the file
        return
    images = []

    def write(rgba):       # as matplotlib's PillowWriter: RGBA frames, quantized at the end
        images.append(Image.fromarray(np.array(rgba, np.uint8), "RGBA"))
    yield write
    if not images:
        raise ValueError("no frames to write")
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:],
                   duration=int(1000 / fps), loop=0)
