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

The package is split by concern: ``series`` (the frames of a run as pyvista grids, and
the colour scales), ``scene`` (the layout and the off-screen plotter), ``pictures``
(single pictures and image files), ``movies`` and ``montages``; this module sets up
headless rendering (:func:`configure_headless`, :func:`render_backend`) and gathers the
public names, so ``fem_granular.render.<name>`` is the one place to import them from.

>>> from fem_granular.render import render_frame, make_movie, montage    # doctest: +SKIP
>>> pic = render_frame("runs/oscillon_disk", "re_psi", frame=-1, out="a.png")  # doctest: +SKIP
>>> pic.image.shape, pic.clim                                            # doctest: +SKIP
>>> make_movie("runs/oscillon_disk", "oscillon.mp4", fps=10)             # doctest: +SKIP
"""

from __future__ import annotations

import ctypes.util
import functools
import os
import sys

from ..errors import InputError
from ..extras import needs
from ..runfolder import FIELDS

# every module of the package needs pyvista, VTK or imageio: one guard turns a missing one
# into the message that names the extra. The names of __all__, and the constants of the
# conventions (``X as X``: re-exported), are here as they were before the package was split
with needs("render", "Rendering (fem-granular render, movie and montage; fem_granular.render)"):
    import pyvista as pv

    from .montages import montage
    from .movies import MOVIE_SUFFIXES as MOVIE_SUFFIXES
    from .movies import make_movie
    from .pictures import CACHE_VALUES as CACHE_VALUES
    from .pictures import IMAGE_SUFFIXES as IMAGE_SUFFIXES
    from .pictures import RenderOptionError, render_frame, render_frames, render_series
    from .scene import BACKGROUND, Panel, Picture
    from .scene import MESH_COLOR as MESH_COLOR
    from .scene import MIN_TIME_BAND as MIN_TIME_BAND
    from .scene import N_COLORS as N_COLORS
    from .scene import OUTLINE_COLOR as OUTLINE_COLOR
    from .scene import PAD as PAD
    from .scene import TEXT_COLOR as TEXT_COLOR
    from .scene import TIME_BAND as TIME_BAND
    from .series import COLORMAPS as COLORMAPS
    from .series import DEFAULT_COLORMAP as DEFAULT_COLORMAP
    from .series import FROM_ZERO as FROM_ZERO
    from .series import SYMMETRIC as SYMMETRIC
    from .series import FrameSeries, UnknownField, color_limits, open_series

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

#: Environment variable through which VTK (>= 9.4) picks its OpenGL render window.
VTK_WINDOW_ENV = "VTK_DEFAULT_OPENGL_WINDOW"


class HeadlessRenderError(InputError, RuntimeError):
    """No way to render without a display was found (no EGL and no OSMesa library).

    The machine's set-up is input like an environment variable: the CLI prints the one
    paragraph that says what to install and exits 2 (it used to end in a traceback)."""


# the scene's plotter asks configure_headless here, so that replacing this one name
# (fem_granular.render._find_library, as the tests do) stands in for the machine's libraries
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
    plotter this package makes; calling it again does nothing new.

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
