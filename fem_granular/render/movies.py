"""Movies of a run's frames: MP4 (H.264, through imageio-ffmpeg) or GIF (Pillow)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from ..controller import progress_bar
from ..destination import destination
from ..runfolder import IMAGES, select_frames
from .pictures import RenderOptionError, _default_out, render_series
from .scene import BACKGROUND
from .series import _check_field, open_series

#: Movie formats.
MOVIE_SUFFIXES = (".mp4", ".gif")


def _pad_even(image: np.ndarray) -> np.ndarray:
    """Pad an image with background to even height and width (libx264 needs them even)."""
    h, w = image.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return image
    out = np.empty((h + h % 2, w + w % 2, 3), dtype=np.uint8)
    out[...] = BACKGROUND
    out[:h, :w] = image
    return out


def make_movie(run_folder: str | Path, out: str | Path | None = None, field: str = "re_psi", *,
               fps: float = 10.0, frames: str | Sequence[int] = "all", size: int = 600,
               mesh: bool = False, clim: tuple[float, float] | None = None,
               cmap: str | None = None, progress: bool = True) -> Path:
    """Make an MP4 (H.264, through imageio-ffmpeg) or GIF movie of a run's frames.

    All frames share the colour limits (the global min/max over the frames, see
    :func:`color_limits`) and are labelled with their time. Frame sizes are even
    (:func:`_layout` makes them so, and odd ones are padded), as libx264 needs.

    Parameters
    ----------
    run_folder : str, Path or Run
        A run folder (see :func:`fem_granular.runfolder.open_run`), or a
        :class:`~fem_granular.simulation.Run` (its frames in memory, or its folder).
    out : str or Path, optional
        The movie file, ending in ``.mp4`` or ``.gif``, checked before any frame is
        rendered; written in a private folder beside it and renamed into place, so an
        interrupted movie leaves no partial file under this name.
        Default: ``RUN/images/FIELD.mp4``.
    field : str
        ``re_psi`` (default), ``im_psi``, ``abs_psi`` or ``rho``.
    fps : float
        Frames per second.
    frames : str or sequence of int
        ``"all"`` (default) or a selection (see :func:`select_frames`).
    size, mesh, clim, cmap
        As for :func:`render_series`.
    progress : bool
        Show a progress bar (tqdm) of the frames written.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    RunFolderError, UnknownField, RenderOptionError
        A bad run folder, field, frame selection, size, frame rate or output name.
    """
    path = (Path(out) if out is not None else
            _default_out(open_series(run_folder)) / IMAGES / f"{field}.mp4")
    kind = path.suffix.lower()
    if kind not in MOVIE_SUFFIXES:
        raise RenderOptionError(f"{path}: a movie must end in .mp4 or .gif.")
    dest = destination("movie file", path, replace=True, make_folders=True)
    if not (isinstance(fps, int | float) and not isinstance(fps, bool) and 0 < fps <= 240):
        raise RenderOptionError(f"fps {fps!r}: give a frame rate between 0 and 240.")
    series = open_series(run_folder)
    _check_field(series, field)
    ks = select_frames(len(series), frames)
    pictures = render_series(run_folder, field, ks, size=size, mesh=mesh, clim=clim, cmap=cmap)

    def encode(file: Path) -> None:
        writer = _MovieWriter(file, kind, fps)
        bar = progress_bar(progress, total=len(ks), unit="frame", desc="movie")
        try:
            with bar:
                for pic in pictures:
                    writer.write(_pad_even(pic.image))
                    bar.update()
        finally:
            writer.close()

    return dest.write_with(encode)


class _MovieWriter:
    """Writes RGB frames to an MP4 (libx264 through imageio-ffmpeg) or a GIF (Pillow)."""

    def __init__(self, path: Path, kind: str, fps: float) -> None:
        self.path, self.kind, self.fps = path, kind, fps
        self._gen = None
        self._gif = None
        self.n_frames = 0

    def write(self, image: np.ndarray) -> None:
        """Append one (height, width, 3) uint8 frame."""
        image = np.ascontiguousarray(image)
        if self.kind == ".mp4":
            if self._gen is None:
                import imageio_ffmpeg

                h, w = image.shape[:2]
                self._gen = imageio_ffmpeg.write_frames(
                    str(self.path), (w, h), fps=self.fps, codec="libx264",
                    pix_fmt_in="rgb24", pix_fmt_out="yuv420p", quality=8, macro_block_size=1,
                    ffmpeg_log_level="error", output_params=["-movflags", "+faststart"])
                self._gen.send(None)  # start ffmpeg
            self._gen.send(image)
        else:
            if self._gif is None:
                self._gif = iio.imopen(self.path, "w", plugin="pillow", extension=".gif")
            # duration is in milliseconds per frame; loop=0 repeats for ever
            self._gif.write(image, duration=1000.0 / self.fps, loop=0)
        self.n_frames += 1

    def close(self) -> None:
        """Finish the file."""
        if self._gen is not None:
            self._gen.close()
        if self._gif is not None:
            self._gif.close()
