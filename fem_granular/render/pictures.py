"""Single pictures: one frame (:func:`render_frame`), frames one after the other
(:func:`render_series`) and frames written to image files (:func:`render_frames`), with
the checks of a picture's size and output file that movies and montages share.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pyvista as pv

from ..controller import progress_bar
from ..destination import Destination, destination
from ..errors import InputError
from ..runfolder import IMAGES, select_frames
from .scene import Picture, _Scene
from .series import FrameSeries, _check_field, _colormap, color_limits, open_series

#: Image formats a picture can be written to.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
#: A series keeps the frames' values in memory between the colour-limit pass and the
#: rendering pass up to this many values (8 bytes each); beyond, frames are read twice.
CACHE_VALUES = 20_000_000


class RenderOptionError(InputError):
    """A frame selection, size, frame rate or output path that cannot be used."""


def _check_size(size: int) -> int:
    if isinstance(size, bool) or not isinstance(size, int | np.integer) or not 32 <= size <= 8192:
        raise RenderOptionError(f"size {size!r}: give the picture's size in pixels, a whole "
                                "number from 32 to 8192.")
    return int(size)


def _image_out(out: str | Path) -> Destination:
    """An image file to write, checked before the rendering (its missing folders are made
    when it is written; an earlier image of the name is replaced)."""
    path = Path(out)
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        raise RenderOptionError(f"{path}: unknown image type {path.suffix or '(none)'!r}; "
                                f"give a file name ending in {', '.join(IMAGE_SUFFIXES)}.")
    return destination("image file", path, replace=True, make_folders=True)


def _write_image(dest: Destination, image: np.ndarray) -> Path:
    return dest.write_with(lambda path: iio.imwrite(path, image))


def render_series(run_folder: str | Path, field: str = "re_psi",
                  frames: str | int | Sequence[int] = "all", *, size: int = 800,
                  mesh: bool = False, colorbar: bool = True, time_label: bool = True,
                  clim: tuple[float, float] | None = None,
                  cmap: str | None = None) -> Iterator[Picture]:
    """Render frames of one run one after the other, on one colour scale.

    Parameters
    ----------
    run_folder : str, Path or Run
        A run folder (see :func:`fem_granular.runfolder.open_run`), or a
        :class:`~fem_granular.simulation.Run` (its frames in memory, or its folder).
    field : str
        ``re_psi``, ``im_psi``, ``abs_psi`` or ``rho`` (any point array of the frames).
    frames : str, int or sequence of int
        Which frames (see :func:`select_frames`).
    size : int
        Longer side of the container's panel in pixels (margins included); the colour bar
        adds a strip on the right. Every image dimension is even.
    mesh : bool
        Draw the mesh edges on top of the field.
    colorbar, time_label : bool
        Draw the colour bar (right) and the time (upper left).
    clim : tuple of float, optional
        Colour limits; default :func:`color_limits` over the selected frames (read once
        more for that, before rendering).
    cmap : str, optional
        A matplotlib colour map; default :data:`COLORMAPS`.

    Returns
    -------
    iterator of Picture
        One per selected frame, in order, rendered as the iterator is advanced (not
        written to a file). The arguments are checked when this function is called.

    Raises
    ------
    RunFolderError, UnknownField, RenderOptionError
        A bad run folder, field, frame selection or size; raised before anything renders.
    """
    series = open_series(run_folder)
    _check_field(series, field)
    ks = select_frames(len(series), frames)
    size = _check_size(size)
    first = series.grid(ks[0])
    cache = {ks[0]: np.asarray(first.point_data[field], dtype=float)}
    keep = series.n_points * len(ks) <= CACHE_VALUES
    if clim is None:
        lows, highs = [], []
        for k in dict.fromkeys(ks):
            values = cache[k] if k in cache else series.values(k, field)
            lows.append(values.min())
            highs.append(values.max())
            if keep:
                cache[k] = values
        clim = color_limits(field, [np.array(lows), np.array(highs)])
    return _render_series(series, first, ks, cache, field, clim, _colormap(field, cmap), size,
                          mesh, colorbar, time_label)


def _render_series(series: FrameSeries, first: pv.UnstructuredGrid, ks: list[int],
                   cache: dict[int, np.ndarray], field: str, clim: tuple[float, float],
                   cmap: str, size: int, mesh: bool, colorbar: bool,
                   time_label: bool) -> Iterator[Picture]:
    scene = _Scene([first], field, clim, cmap, size=size, mesh=mesh, colorbar=colorbar,
                   time_label=time_label, titles=[None])
    try:
        for k in ks:
            values = cache.get(k)
            if values is None:
                values = series.values(k, field)
            scene.show(0, values, series.times[k])
            yield Picture(scene.image(), field, clim, cmap, (scene.panel(0, series, k),),
                          scene.layout.colorbar)
    finally:
        scene.close()


def render_frame(run_folder: str | Path, field: str = "re_psi", frame: int | str = -1,
                 out: str | Path | None = None, *, size: int = 800, mesh: bool = False,
                 colorbar: bool = True, time_label: bool = True,
                 clim: tuple[float, float] | None = None, cmap: str | None = None) -> Picture:
    """Render one frame of a run, and write it to ``out`` if given.

    Parameters
    ----------
    run_folder : str, Path or Run
        A run folder (see :func:`fem_granular.runfolder.open_run`), or a
        :class:`~fem_granular.simulation.Run` (its frames in memory, or its folder).
    field : str
        ``re_psi`` (default), ``im_psi``, ``abs_psi`` or ``rho``.
    frame : int or str
        Frame index (-1, the default, is the last; see :func:`select_frames`).
    out : str or Path, optional
        Image file to write (``.png``, ``.jpg``, ...); its folder is created.
    size, mesh, colorbar, time_label, clim, cmap
        As for :func:`render_series`; by default the colour limits are this frame's.

    Returns
    -------
    Picture
        The image with its colour limits and camera; ``path`` is ``out`` or None.

    Raises
    ------
    RunFolderError, UnknownField, RenderOptionError
        A bad run folder, field, frame, size or output file name.
    """
    dest = _image_out(out) if out is not None else None
    if isinstance(frame, str) and frame.strip().lower() == "all":
        raise RenderOptionError("render_frame draws one frame; use render_frames for all.")
    (pic,) = render_series(run_folder, field, frame, size=size, mesh=mesh, colorbar=colorbar,
                           time_label=time_label, clim=clim, cmap=cmap)
    if dest is None:
        return pic
    return dataclasses.replace(pic, path=_write_image(dest, pic.image))


def _default_out(series: FrameSeries) -> Path:
    if series.folder is None:
        raise RenderOptionError("a run kept in memory has no folder for its pictures: give "
                                "an output path (out=...)")
    return series.folder


def _frame_paths(series: FrameSeries, field: str, ks: list[int],
                 out: str | Path | None) -> list[Destination]:
    """The checked files for frames ``ks``: ``out`` itself for one frame and an image name;
    ``STEM_NNNNNN.SUFFIX`` beside it for several; ``FIELD_NNNNNN.png`` inside ``out`` if
    it is a folder (no image suffix), by default ``RUN/images/``."""
    if out is None:
        out = _default_out(series) / IMAGES
    out = Path(out)
    if out.suffix.lower() in IMAGE_SUFFIXES:
        if len(ks) == 1:
            return [_image_out(out)]
        return [_image_out(out.with_name(f"{out.stem}_{k:06d}{out.suffix}")) for k in ks]
    if out.suffix and not out.is_dir():
        _image_out(out)  # raises: an unknown suffix is more likely a typo than a folder name
    return [_image_out(out / f"{field}_{k:06d}.png") for k in ks]


def render_frames(run_folder: str | Path, field: str = "re_psi",
                  frames: str | int | Sequence[int] = "last", out: str | Path | None = None,
                  *, size: int = 800, mesh: bool = False, colorbar: bool = True,
                  time_label: bool = True, clim: tuple[float, float] | None = None,
                  cmap: str | None = None, progress: bool = False) -> list[Path]:
    """Render frames of a run to image files, all on one colour scale.

    Parameters
    ----------
    run_folder : str, Path or Run
        A run folder (see :func:`fem_granular.runfolder.open_run`), or a
        :class:`~fem_granular.simulation.Run` (its frames in memory, or its folder).
    field : str
        ``re_psi`` (default), ``im_psi``, ``abs_psi`` or ``rho``.
    frames : str, int or sequence of int
        ``"last"`` (default), ``"all"``, an index, ... (see :func:`select_frames`).
    out : str or Path, optional
        An image file name (one frame: that file; several: ``STEM_NNNNNN.png`` beside it)
        or a folder (``FIELD_NNNNNN.png`` inside it). Default: the run's ``images/``.
    size, mesh, colorbar, time_label, clim, cmap
        As for :func:`render_series`.
    progress : bool
        Show a progress bar.

    Returns
    -------
    list of Path
        The files written, in frame order.

    Raises
    ------
    RunFolderError, UnknownField, RenderOptionError
        A bad run folder, field, frame selection, size or output name.
    """
    series = open_series(run_folder)
    _check_field(series, field)
    ks = select_frames(len(series), frames)
    dests = _frame_paths(series, field, ks, out)
    pictures = render_series(run_folder, field, ks, size=size, mesh=mesh, colorbar=colorbar,
                             time_label=time_label, clim=clim, cmap=cmap)
    bar = progress_bar(progress and len(ks) > 1, total=len(ks), unit="frame", desc="render")
    with bar:
        for dest, pic in zip(dests, pictures, strict=True):
            _write_image(dest, pic.image)
            bar.update()
    return [d.path for d in dests]
