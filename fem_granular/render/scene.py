"""The picture: its layout, and one off-screen plotter with a panel per run.

:func:`_layout` sizes the panels (one world scale for all, every dimension even), and
:class:`_Scene` draws each run's field, walls, title and time label and the colour bar,
and swaps frames in; :class:`Picture` and :class:`Panel` are what a picture returns (the
image, and where each container is in it).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyvista as pv
from vtkmodules.vtkRenderingAnnotation import vtkScalarBarActor
from vtkmodules.vtkRenderingCore import vtkTextActor

from ..inline import InlineImage
from .series import FrameSeries

#: Background colour of every picture (8-bit RGB), outside the container and behind the
#: colour bar. Tests check the corners of a disk's frame against it.
BACKGROUND: tuple[int, int, int] = (255, 255, 255)
#: Colour of the container outline (the mesh's boundary edges) and of all text.
OUTLINE_COLOR: tuple[int, int, int] = (0, 0, 0)
TEXT_COLOR: tuple[int, int, int] = (0, 0, 0)
#: Colour of the mesh edges drawn with ``mesh=True``: red, visible on the gray code.
MESH_COLOR: tuple[int, int, int] = (204, 40, 40)
#: Number of colours in the lookup table (8-bit gray has 256 levels).
N_COLORS = 256
#: Margin around the container, as a fraction of its extent on each side.
PAD = 0.03


@dataclass(frozen=True)
class Panel:
    """Where one run's container is in a :class:`Picture`.

    The camera looks down the z axis with a parallel projection; ``parallel_scale`` is half
    the panel's height in world units, so one pixel is ``2 * parallel_scale / height``
    world units, and world (x, y) is at column
    ``col0 + (col1 - col0) / 2 + (x - focal[0]) / px`` and row
    ``height / 2 - (y - focal[1]) / px`` (row 0 at the top; :meth:`world_to_pixel`).

    Attributes
    ----------
    run_folder : Path
    frame : int
        Frame index shown.
    t : float
        Simulated time of the frame.
    title : str or None
        The title drawn above the panel (the container), if any.
    col0, col1 : int
        The panel's pixel columns are ``col0 <= c < col1``; it spans all rows.
    focal : tuple of float
        World (x, y) at the panel's centre.
    parallel_scale : float
        Half the panel height in world units.
    """

    run_folder: Path
    frame: int
    t: float
    title: str | None
    col0: int
    col1: int
    focal: tuple[float, float]
    parallel_scale: float

    def world_to_pixel(self, x: float, y: float, height: int) -> tuple[float, float]:
        """(row, column) of world point (x, y) in an image ``height`` pixels high.

        Pixel (r, c) covers [r, r + 1) x [c, c + 1); its centre is (r + 0.5, c + 0.5).
        """
        px = 2.0 * self.parallel_scale / height
        col = self.col0 + 0.5 * (self.col1 - self.col0) + (x - self.focal[0]) / px
        row = 0.5 * height - (y - self.focal[1]) / px
        return row, col


@dataclass(frozen=True)
class Picture(InlineImage):
    """A rendered image and what is in it.

    Attributes
    ----------
    image : numpy.ndarray
        (height, width, 3) uint8 RGB, row 0 at the top.
    field : str
        The field shown.
    clim : tuple of float
        Colour limits (the colour map's ends).
    cmap : str
        The matplotlib colour map.
    panels : tuple of Panel
        One per run shown, left to right.
    colorbar : tuple of int or None
        Pixel columns ``(c0, c1)`` of the colour bar strip, or None without one.
    path : Path or None
        The file written, if any.
    """

    image: np.ndarray = dataclasses.field(repr=False)  # a notebook shows it: _repr_png_
    field: str
    clim: tuple[float, float]
    cmap: str
    panels: tuple[Panel, ...]
    colorbar: tuple[int, int] | None
    path: Path | None = None


def _even(x: float) -> int:
    return max(2, 2 * math.ceil(x / 2 - 1e-9))


@dataclass(frozen=True)
class _Layout:
    width: int
    height: int
    columns: tuple[tuple[int, int], ...]
    px: float  # world units per pixel
    title_band: int
    colorbar: tuple[int, int] | None
    time_band: int = 0       # kept free for the time label, above or below the container
    time_top: bool = True


#: The band kept free for the time label: a fraction of ``size``, at least this many pixels
#: (two lines of the smallest font), so that the label never touches a wall.
TIME_BAND, MIN_TIME_BAND = 0.06, 24


def _layout(boxes: Sequence[tuple[float, float, float, float]], size: int, titled: bool,
            colorbar: bool, time_corner: str | None = None) -> _Layout:
    """Panel sizes: one world scale for all panels, the largest container's longer side
    ``size`` pixels (plus margins); every dimension even, so MP4 frames need no padding.
    With a ``time_corner`` (``"upper_left"``, ``"lower_left"``) a band of its own is kept
    free for the time label above or below the containers: a square fills its panel, and
    a label in the margin alone touched its wall."""
    grow = 1.0 + 2.0 * PAD
    extents = [(b[1] - b[0], b[3] - b[2]) for b in boxes]
    px = max(max(w, h) for w, h in extents) * grow / size
    band = _even(0.07 * size) if titled else 0
    time_band = _even(max(TIME_BAND * size, MIN_TIME_BAND)) if time_corner else 0
    content = max(max(h for _, h in extents) * grow / px, size / 4)
    height = _even(content + band + time_band)
    columns, c = [], 0
    for w, _ in extents:
        wide = _even(max(w * grow / px, size / 4))
        columns.append((c, c + wide))
        c += wide
    bar = None
    if colorbar:
        bar = (c, c + _even(max(96.0, 0.2 * height)))
        c = bar[1]
    return _Layout(c, height, tuple(columns), px, band, bar, time_band,
                   (time_corner or "upper").startswith("upper"))


def _text_actor(text: str, size: int, x: float, y: float, *, halign: str = "left",
                valign: str = "top") -> vtkTextActor:
    actor = vtkTextActor()
    actor.SetInput(text)
    prop = actor.GetTextProperty()
    prop.SetFontSize(size)
    prop.SetColor(*(c / 255 for c in TEXT_COLOR))
    prop.SetFontFamilyToArial()
    {"left": prop.SetJustificationToLeft, "center": prop.SetJustificationToCentered,
     "right": prop.SetJustificationToRight}[halign]()
    {"top": prop.SetVerticalJustificationToTop,
     "bottom": prop.SetVerticalJustificationToBottom}[valign]()
    actor.SetPosition(x, y)  # pixels within the renderer's viewport
    return actor


class _Scene:
    """One plotter with a panel per grid; frames are swapped in by :meth:`show`."""

    def __init__(self, grids: Sequence[pv.UnstructuredGrid], field: str,
                 clim: tuple[float, float], cmap: str, *, size: int, mesh: bool,
                 colorbar: bool, time_label: bool, titles: Sequence[str | None],
                 time_corner: str = "upper_left") -> None:
        # the package owns the headless set-up (and its library finder); it has loaded
        # by the time a scene opens
        from . import configure_headless

        configure_headless()
        boxes = [g.bounds[:4] for g in grids]
        lay = _layout(boxes, size, titled=any(titles), colorbar=colorbar,
                      time_corner=time_corner if time_label else None)
        self.layout, self.field, self.clim, self.cmap = lay, field, clim, cmap
        n = len(grids) + (1 if colorbar else 0)
        self.plotter = p = pv.Plotter(off_screen=True, window_size=(lay.width, lay.height),
                                      shape=(1, n), border=False)
        p.set_background([c / 255 for c in BACKGROUND])
        # no anti-aliasing: pixels inside the container are exactly the colour map's, and
        # MSAA (the default, 8 samples) leaves 1-pixel gaps in wide lines with Mesa llvmpipe
        p.disable_anti_aliasing()
        font = max(10, round(lay.height / 36))
        self.grids, self.time_actors, self.focals = [], [], []
        mapper = None
        for i, (grid, box, title) in enumerate(zip(grids, boxes, titles, strict=True)):
            c0, c1 = lay.columns[i]
            p.subplot(0, i)
            ren = p.renderer
            ren.SetViewport(c0 / lay.width, 0.0, c1 / lay.width, 1.0)
            shown = pv.UnstructuredGrid(grid.cells, grid.celltypes, grid.points)
            shown.point_data["values"] = np.asarray(grid.point_data[field], dtype=float)
            actor = p.add_mesh(shown, scalars="values", cmap=cmap, clim=clim,
                               n_colors=N_COLORS, lighting=False, show_scalar_bar=False,
                               show_edges=mesh, edge_color=[c / 255 for c in MESH_COLOR],
                               line_width=1.0)
            mapper = actor.mapper
            extent = max(box[1] - box[0], box[3] - box[2])
            walls = grid.extract_feature_edges(boundary_edges=True, feature_edges=False,
                                               manifold_edges=False, non_manifold_edges=False)
            if walls.n_points:
                # joined into polylines (separate segments leave 1-pixel gaps at joints),
                # just above the field as seen from the camera
                walls = walls.strip()
                walls.points[:, 2] = 1e-3 * extent
                p.add_mesh(walls, color=[c / 255 for c in OUTLINE_COLOR], lighting=False,
                           line_width=max(2, round(lay.height / 400)))
            cx, cy = 0.5 * (box[0] + box[1]), 0.5 * (box[2] + box[3])
            # the containers in the middle of what the title and time bands leave
            above = lay.title_band + (lay.time_band if lay.time_top else 0)
            below = 0 if lay.time_top else lay.time_band
            focal = (cx, cy + 0.5 * (above - below) * lay.px)
            cam = ren.camera
            cam.focal_point = (*focal, 0.0)
            cam.position = (*focal, 10.0 * extent + 1.0)
            cam.up = (0.0, 1.0, 0.0)
            cam.parallel_projection = True
            cam.parallel_scale = 0.5 * lay.height * lay.px
            cam.clipping_range = (1.0, 20.0 * extent + 2.0)
            ren.camera_set = True
            margin = 0.4 * font
            if title:
                label = _text_actor(title, round(1.1 * font), 0.5 * (c1 - c0),
                                    lay.height - 0.25 * lay.title_band, halign="center")
                ren.add_actor(label, reset_camera=False, pickable=False)
            text = None
            if time_label:
                top = lay.time_top
                text = _text_actor("", font, margin,
                                   lay.height - lay.title_band - margin if top else margin,
                                   valign="top" if top else "bottom")
                ren.add_actor(text, reset_camera=False, pickable=False)
            self.grids.append(shown)
            self.time_actors.append(text)
            self.focals.append(focal)
        if colorbar and mapper is not None:
            p.subplot(0, n - 1)
            c0, c1 = lay.colorbar
            p.renderer.SetViewport(c0 / lay.width, 0.0, 1.0, 1.0)
            p.renderer.add_actor(self._colorbar(mapper, font), reset_camera=False,
                                 pickable=False)

    def _colorbar(self, mapper: pv.DataSetMapper, font: int) -> vtkScalarBarActor:
        bar = vtkScalarBarActor()
        bar.SetLookupTable(mapper.lookup_table)
        bar.SetMaximumNumberOfColors(N_COLORS)
        bar.SetTitle(self.field)
        bar.SetNumberOfLabels(5)
        bar.SetLabelFormat("%.3g")
        bar.SetOrientationToVertical()
        bar.SetPosition(0.12, 0.08)
        bar.SetWidth(0.6)  # of the strip; the bar itself is 0.35 of that, labels beside it
        bar.SetHeight(0.82)
        bar.SetBarRatio(0.35)
        bar.UnconstrainedFontSizeOn()
        bar.SetTextPad(4)
        for prop, fs in ((bar.GetLabelTextProperty(), font * 0.85),
                         (bar.GetTitleTextProperty(), font)):
            prop.SetColor(*(c / 255 for c in TEXT_COLOR))
            prop.SetFontSize(round(fs))
            prop.SetFontFamilyToArial()
            prop.ShadowOff()
            prop.BoldOff()
            prop.ItalicOff()
        return bar

    def show(self, i: int, values: np.ndarray, t: float) -> None:
        """Put ``values`` (nodal) into panel ``i`` and label it with time ``t``."""
        self.grids[i].point_data["values"][:] = values
        if self.time_actors[i] is not None:
            self.time_actors[i].SetInput(f"t = {t:g}")

    def panel(self, i: int, series: FrameSeries, k: int, title: str | None = None) -> Panel:
        """The :class:`Panel` record of panel ``i`` showing frame ``k`` of ``series``."""
        lay = self.layout
        return Panel(series.folder, k, series.times[k], title, *lay.columns[i], self.focals[i],
                     0.5 * lay.height * lay.px)

    def image(self) -> np.ndarray:
        self.plotter.render()  # screenshot() renders by itself only the first time
        img = self.plotter.screenshot(return_img=True)
        return np.ascontiguousarray(img[..., :3])

    def close(self) -> None:
        self.plotter.close()
