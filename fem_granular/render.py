"""Pictures of a run folder: frames, movies and montages of the VTU/PVD series, with pyvista.

Every picture is a top-down orthographic (parallel projection) view of the container,
which fills its panel up to a margin of :data:`PAD`; the container's walls are drawn as an
outline, the mesh optionally on top, a colour bar with the field's name on the right and
the time in a corner. Rendering is off screen and needs no display (see
:func:`configure_headless` and ``docs/rendering.md``).

Colour conventions (:data:`COLORMAPS`):

* ``re_psi`` and ``im_psi``: the paper's gray code, black = maximum, white = minimum, with
  limits symmetric about 0 (so 0 is mid gray);
* ``abs_psi``: a sequential map from light (0) to dark (the maximum), limits [0, max];
* ``rho``: ``cividis`` between the smallest and largest density.

A picture of several frames (:func:`render_frames`, :func:`make_movie`) or of several runs
(:func:`montage`) uses one pair of colour limits for all of them, the global minimum and
maximum over what is shown (:func:`color_limits`), so that shades compare.

>>> from fem_granular.render import render_frame, make_movie, montage    # doctest: +SKIP
>>> pic = render_frame("runs/oscillon_disk", "re_psi", frame=-1, out="a.png")  # doctest: +SKIP
>>> pic.image.shape, pic.clim                                            # doctest: +SKIP
>>> make_movie("runs/oscillon_disk", "oscillon.mp4", fps=10)             # doctest: +SKIP
"""

from __future__ import annotations

import ctypes.util
import dataclasses
import functools
import math
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from .destination import Destination, destination
from .errors import InputError
from .extras import needs
from .runfolder import (
    FIELDS,
    IMAGES,
    Frame,
    RunFolder,
    RunFolderError,
    RunRecord,
    open_run,
    select_frames,
)

with needs("render", "Rendering (fem-granular render, movie and montage; fem_granular.render)"):
    import imageio.v3 as iio
    import pyvista as pv
    from vtkmodules.vtkRenderingAnnotation import vtkScalarBarActor
    from vtkmodules.vtkRenderingCore import vtkTextActor

__all__ = [
    "BACKGROUND",
    "COLORMAPS",
    "FIELDS",
    "FrameSeries",
    "HeadlessRenderError",
    "Panel",
    "Picture",
    "RenderOptionError",
    "UnknownField",
    "color_limits",
    "configure_headless",
    "make_movie",
    "montage",
    "open_series",
    "render_backend",
    "render_frame",
    "render_frames",
    "render_series",
]

#: Background colour of every picture (8-bit RGB), outside the container and behind the
#: colour bar. Tests check the corners of a disk's frame against it.
BACKGROUND: tuple[int, int, int] = (255, 255, 255)
#: Colour of the container outline (the mesh's boundary edges) and of all text.
OUTLINE_COLOR: tuple[int, int, int] = (0, 0, 0)
TEXT_COLOR: tuple[int, int, int] = (0, 0, 0)
#: Colour of the mesh edges drawn with ``mesh=True``: red, visible on the gray code.
MESH_COLOR: tuple[int, int, int] = (204, 40, 40)
#: Default matplotlib colour map of each field; other point arrays get DEFAULT_COLORMAP.
#: ``gray_r`` maps the minimum to white and the maximum to black (the paper's gray code).
COLORMAPS: dict[str, str] = {"re_psi": "gray_r", "im_psi": "gray_r", "abs_psi": "magma_r",
                             "rho": "cividis"}
DEFAULT_COLORMAP = "viridis"
#: Fields whose colour limits are symmetric about zero (diverging).
SYMMETRIC: frozenset[str] = frozenset({"re_psi", "im_psi"})
#: Fields whose colour limits start at zero.
FROM_ZERO: frozenset[str] = frozenset({"abs_psi"})
#: Number of colours in the lookup table (8-bit gray has 256 levels).
N_COLORS = 256
#: Margin around the container, as a fraction of its extent on each side.
PAD = 0.03
#: Image formats a picture can be written to, and movie formats.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
MOVIE_SUFFIXES = (".mp4", ".gif")
#: Environment variable through which VTK (>= 9.4) picks its OpenGL render window.
VTK_WINDOW_ENV = "VTK_DEFAULT_OPENGL_WINDOW"
#: A series keeps the frames' values in memory between the colour-limit pass and the
#: rendering pass up to this many values (8 bytes each); beyond, frames are read twice.
CACHE_VALUES = 20_000_000


# ------------------------------------------------------------------------------- errors


class UnknownField(InputError):
    """The field asked for is not a point array of the frames."""


class RenderOptionError(InputError):
    """A frame selection, size, frame rate or output path that cannot be used."""


class HeadlessRenderError(InputError, RuntimeError):
    """No way to render without a display was found (no EGL and no OSMesa library).

    The machine's set-up is input like an environment variable: the CLI prints the one
    paragraph that says what to install and exits 2 (it used to end in a traceback)."""


# ----------------------------------------------------------------------------- headless


@functools.cache
def _find_library(name: str) -> str | None:
    return ctypes.util.find_library(name)


def configure_headless() -> str | None:
    """Make VTK render off screen without trying an X server when there is no display.

    VTK wheels (9.4 and newer) choose their OpenGL window at run time: X first, then EGL,
    then OSMesa. With no ``DISPLAY`` the X attempt fails with the warning "bad X server
    connection" before EGL takes over. When neither ``DISPLAY`` nor ``WAYLAND_DISPLAY`` is
    set, and the user has not chosen a window through ``VTK_DEFAULT_OPENGL_WINDOW``, this
    sets that variable to ``vtkEGLRenderWindow`` if the EGL library (``libEGL``, Debian's
    ``libegl1`` with ``libegl-mesa0`` and ``libgl1-mesa-dri``) is installed, else to
    ``vtkOSOpenGLRenderWindow`` if OSMesa (``libosmesa6``) is. It is called before every
    plotter this module makes; calling it again does nothing new.

    Returns
    -------
    str or None
        The window class chosen or found in the environment, or None where a display is
        used (or on a platform other than Linux).

    Raises
    ------
    HeadlessRenderError
        There is no display and neither EGL nor OSMesa is installed (VTK would crash).
    """
    chosen = os.environ.get(VTK_WINDOW_ENV)
    if chosen or sys.platform != "linux":
        return chosen
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    if _find_library("EGL"):
        chosen = "vtkEGLRenderWindow"
    elif _find_library("OSMesa"):
        chosen = "vtkOSOpenGLRenderWindow"
    else:
        raise HeadlessRenderError(
            "cannot render: there is no display (DISPLAY is not set) and neither the EGL nor "
            "the OSMesa library is installed. On Debian/Ubuntu install one of them "
            "(apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri, or libosmesa6), or run "
            "under a virtual X server (xvfb-run fem-granular ...)."
        )
    os.environ[VTK_WINDOW_ENV] = chosen
    return chosen


def render_backend() -> str:
    """The class of VTK render window used here, e.g. ``"vtkEGLRenderWindow"``.

    Opens (and closes) a tiny off-screen window; useful to check a machine's set-up.

    Returns
    -------
    str
        The VTK class name of the render window.
    """
    configure_headless()
    plotter = pv.Plotter(off_screen=True, window_size=(16, 16))
    try:
        plotter.screenshot(return_img=True)
        return type(plotter.ren_win).__name__
    finally:
        plotter.close()


# --------------------------------------------------------------------------- run folders


@dataclass(frozen=True)
class FrameSeries:
    """The frames of one run folder as pyvista grids, for drawing.

    A thin view over :class:`fem_granular.runfolder.RunFolder`, which lists and reads the
    frames (with meshio); this only turns a frame into an ``UnstructuredGrid``.

    Attributes
    ----------
    run : RunFolder
        The run folder.
    fields : tuple of str
        The point arrays of the frames (those of the first frame).
    n_points : int
        Number of mesh nodes (the same in every frame).
    """

    run: RunFolder
    fields: tuple[str, ...]
    n_points: int

    @property
    def folder(self) -> Path:
        """The run folder."""
        return self.run.path

    @property
    def times(self) -> tuple[float, ...]:
        """Simulated time of each frame."""
        return self.run.times

    def __len__(self) -> int:
        return len(self.run)

    def grid(self, k: int) -> pv.UnstructuredGrid:
        """The mesh and all fields of frame ``k`` as a pyvista grid."""
        frame = self.run.frame(k)
        if len(frame.points) != self.n_points:
            raise RunFolderError(
                f"{self.folder}: frame {k} ({self.run.label(k)}) has {len(frame.points)} "
                f"nodes, frame 0 has {self.n_points}; the run folder is inconsistent.")
        return _grid(frame)

    def values(self, k: int, field: str) -> np.ndarray:
        """The nodal values of ``field`` in frame ``k``."""
        frame = self.run.frame(k)
        if field not in frame.fields:
            raise RunFolderError(f"{self.folder}: frame {k} ({self.run.label(k)}) has no "
                                 f"point field {field!r}.")
        return frame.fields[field]

    def title(self) -> str:
        """The container of the run, e.g. ``"disk R=20"``, from its ``case.toml``.

        Falls back to the folder's name when the case cannot be read.
        """
        try:
            return self.run.case().container.describe()
        except InputError:
            return self.folder.name if self.folder else "run"


def _grid(frame: Frame) -> pv.UnstructuredGrid:
    points = np.column_stack([frame.points, np.zeros(len(frame.points))])
    grid = pv.UnstructuredGrid({pv.CellType.TRIANGLE: frame.triangles}, points)
    for name, values in frame.fields.items():
        grid.point_data[name] = values
    return grid


def open_series(run_folder: str | Path | RunRecord) -> FrameSeries:
    """The :class:`FrameSeries` of a run folder (see :func:`fem_granular.runfolder.open_run`),
    an opened one, or a run kept in memory (a :class:`~fem_granular.simulation.Run` of
    ``write=False``, or its ``series()``).

    Raises
    ------
    RunFolderError
        Not a run folder with frames, or an unreadable first frame.
    """
    if hasattr(run_folder, "series"):          # a Run: its frames, in memory or on disk
        run_folder = run_folder.series()
    run = run_folder if isinstance(run_folder, RunRecord) else open_run(run_folder)
    if not len(run):
        raise RunFolderError("the run holds no frames to draw (was it run with "
                             "keep_frames=False?)")
    first = run.frame(0)
    return FrameSeries(run, tuple(first.fields), len(first.points))


def _check_field(series: FrameSeries, field: str) -> None:
    if field not in series.fields:
        raise UnknownField(f"unknown field {field!r}: the frames of {series.folder} hold "
                           f"{', '.join(series.fields)} (choose one with --field).")


def color_limits(field: str, arrays: Sequence[np.ndarray]) -> tuple[float, float]:
    """Colour limits of ``field`` shared by all ``arrays`` (one per frame or per run).

    ``re_psi`` and ``im_psi`` get ``(-m, m)`` with m the largest absolute value,
    ``abs_psi`` ``(0, max)``, any other field ``(min, max)``. A constant field gets limits
    widened around its value (by 1 if it is 0, else by half its magnitude) so that it maps to
    the middle of the colour map.

    Returns
    -------
    tuple of float
        ``(low, high)`` with ``low < high``.
    """
    lo = float(min(np.min(a) for a in arrays))
    hi = float(max(np.max(a) for a in arrays))
    if field in SYMMETRIC:
        m = max(abs(lo), abs(hi))
        lo, hi = -m, m
    elif field in FROM_ZERO:
        lo = 0.0
    if not hi > lo:
        pad = 0.5 * abs(lo) if lo else 1.0
        lo, hi = lo - pad, hi + pad
    return lo, hi


def _colormap(field: str, cmap: str | None) -> str:
    return cmap or COLORMAPS.get(field, DEFAULT_COLORMAP)


# ------------------------------------------------------------------------------ pictures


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
class Picture:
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

    image: np.ndarray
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
    bar = tqdm(total=len(ks), unit="frame", desc="render",
               disable=None if progress and len(ks) > 1 else True)
    with bar:
        for dest, pic in zip(dests, pictures, strict=True):
            _write_image(dest, pic.image)
            bar.update()
    return [d.path for d in dests]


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
        bar = tqdm(total=len(ks), unit="frame", desc="movie",
                   disable=None if progress else True)
        try:
            with bar:
                for pic in pictures:
                    writer.write(_pad_even(pic.image))
                    bar.update()
        finally:
            writer.close()

    return dest.write_with(encode)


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
