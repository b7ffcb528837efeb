"""Montages: several runs side by side, on one colour scale and one world scale."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..runfolder import select_frames
from .pictures import RenderOptionError, _check_size, _image_out, _write_image
from .scene import Picture, _Scene
from .series import _check_field, _colormap, color_limits, open_series


def montage(run_folders: Sequence[str | Path], out: str | Path | None = None,
            field: str = "re_psi", frame: int | str = -1, *, size: int = 500,
            mesh: bool = False, colorbar: bool = True, time_label: bool = True,
            titles: Sequence[str] | None = None, clim: tuple[float, float] | None = None,
            cmap: str | None = None) -> Picture:
    """Several runs side by side, on one colour scale with one colour bar.

    Each panel is titled with its container (``case.container.describe()`` of the run's
    ``case.toml``) and labelled with its time (lower left). All panels share one world
    scale (pixels per unit length), so containers appear at their relative sizes; the
    largest container's longer side is ``size`` pixels.

    Parameters
    ----------
    run_folders : sequence of str or Path
        One or more run folders (see :func:`open_run`), shown left to right.
    out : str or Path, optional
        Image file to write (``.png``, ...).
    field : str
        ``re_psi`` (default), ``im_psi``, ``abs_psi`` or ``rho``; the same for all runs.
    frame : int or str
        The frame shown of every run: ``-1``/``"last"`` (default), ``"first"``, an index.
    size, mesh, colorbar, time_label, cmap
        As for :func:`render_series`.
    titles : sequence of str, optional
        Panel titles instead of the containers.
    clim : tuple of float, optional
        Colour limits; default :func:`color_limits` over the frames shown.

    Returns
    -------
    Picture
        The image, with one :class:`Panel` per run; ``path`` is ``out`` or None.

    Raises
    ------
    RunFolderError, UnknownField, RenderOptionError
        A bad run folder, field (in any run), frame, size or output name.
    """
    dest = _image_out(out) if out is not None else None
    folders = [run_folders] if isinstance(run_folders, str | Path) else list(run_folders)
    if not folders:
        raise RenderOptionError("montage: give at least one run folder.")
    if titles is not None and len(titles) != len(folders):
        raise RenderOptionError(f"montage: {len(titles)} titles for {len(folders)} runs.")
    size = _check_size(size)
    runs, grids, ks = [], [], []
    for folder in folders:
        series = open_series(folder)
        _check_field(series, field)
        (k,) = select_frames(len(series), frame)
        runs.append(series)
        ks.append(k)
        grids.append(series.grid(k))
    arrays = [np.asarray(g.point_data[field], dtype=float) for g in grids]
    clim = clim if clim is not None else color_limits(field, arrays)
    cmap = _colormap(field, cmap)
    names = list(titles) if titles is not None else [s.title() for s in runs]
    scene = _Scene(grids, field, clim, cmap, size=size, mesh=mesh, colorbar=colorbar,
                   time_label=time_label, titles=names, time_corner="lower_left")
    try:
        for i, (series, k) in enumerate(zip(runs, ks, strict=True)):
            scene.show(i, arrays[i], series.times[k])
        panels = tuple(scene.panel(i, s, k, names[i])
                       for i, (s, k) in enumerate(zip(runs, ks, strict=True)))
        pic = Picture(scene.image(), field, clim, cmap, panels, scene.layout.colorbar)
    finally:
        scene.close()
    if dest is None:
        return pic
    return dataclasses.replace(pic, path=_write_image(dest, pic.image))
