"""Pixel tests of fem_granular.render (pyvista, off screen) and fem_granular.plots.

The runs are tiny (a disk of radius 10 and a 24 x 16 rectangle, h = 1, a few steps) and the
pictures small (size 300 or less), so the file takes about 20 s on 2 cores. Pixel checks are
on the t = 0 frames, whose nodal values are the seeded Gaussians exactly; the expected colour of a
pixel is computed here independently: the P1 interpolant of the frame's nodal values at the
pixel's centre (matplotlib's LinearTriInterpolator on the frame's own triangles), mapped
through the 256-level gray code, at the pixel that the camera's parallel scale and the
image size put that world point at.

Tolerances, in 8-bit gray levels (0..255) unless said otherwise:

* rendered vs expected colour inside the container: at most 2 levels. The lookup table has
  256 entries, so the level is floor(256 (v - lo) / (hi - lo)) up to where the rasteriser
  puts a pixel centre that falls on a level boundary: 1 level, plus 1 for safety. Measured:
  at most 1.
* mirror images: a symmetric field sampled on a mesh that is not mirror symmetric differs
  from its mirror image by up to twice the P1 interpolation error, h^2/8 |f''| per side.
  For the centred bump (A = 0.5, w = 3, f'' <= 2A/w^2) that is 0.028 of a 1.0 wide range,
  about 7 levels; we allow 8 (measured 2 left-right, 4 up-down). For the +-1 pair (w = 2,
  range 2) it is 0.125, 1/16 of the range, 16 levels; we allow 16 (measured 8).
  The outline (2 px, snapped to pixels) is left out: within 3 px of a wall.
* the gray at a seeded bump centre: the nodes of the triangle holding it lie within h = 1
  of it, so the P1 value there is at least exp(-h^2/w^2) = 0.78 of the amplitude (w = 2),
  that is gray 27 or darker for +1 and 228 or lighter for -1; we check < 30 and > 225 on
  the 3 x 3 pixels around it (measured 4 and 250). On the line x = 0 the bumps cancel
  (psi = 0); the P1 values there are off by at most h^2/8 |f''| ~ 0.008 per bump, 2 levels
  for both, plus 1 of quantisation: mid gray 127.5 within 4 levels (measured 0.5).
"""

from __future__ import annotations

import copy
import os
import re
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import imageio_ffmpeg
import matplotlib
import matplotlib.tri as mtri
import meshio
import numpy as np
import pytest
import pyvista

import fem_granular as fg
from fem_granular import render as R
from fem_granular.cli import main
from fem_granular.errors import InputError
from fem_granular.plots import DiagnosticsError, diagnostics_figure, plot_diagnostics
from fem_granular.render.movies import _pad_even
from fem_granular.runfolder import FrameSelectionError, RunFolderError, select_frames

pyvista.OFF_SCREEN = True

MODEL = {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527}
RADIUS = 10.0
LX, LY = 24.0, 16.0
# +1 at x = +4 and -1 at x = -4 (phase 0: psi is real), far apart (overlap e^-16).
PAIR = [{"x": 4.0, "y": 0.0, "amplitude": 1.0, "width": 2.0, "phase": 0.0},
        {"x": -4.0, "y": 0.0, "amplitude": -1.0, "width": 2.0, "phase": 0.0}]
CENTRED = [{"x": 0.0, "y": 0.0, "amplitude": 0.5, "width": 3.0, "phase": 0.0}]
N_PAIR_FRAMES = 5  # t = 0, 0.5, 1, 1.5, 2


def _case(container: dict, bumps: list, t_end: float) -> dict:
    return {"model": copy.deepcopy(MODEL), "container": container, "mesh": {"h": 1.0},
            "initial": {"psi": "gaussians", "bumps": bumps},
            "time": {"dt": 0.5, "t_end": t_end}, "output": {"folder": "unused",
                                                            "save_every": 0.5}}


@pytest.fixture(scope="module")
def pair_run(tmp_path_factory) -> Path:
    """Disk R = 10, the +-1 pair, 5 frames."""
    folder = tmp_path_factory.mktemp("render") / "pair"
    fg.run(_case({"shape": "disk", "radius": RADIUS}, PAIR, 2.0), folder=folder)
    return folder


@pytest.fixture(scope="module")
def centred_run(tmp_path_factory) -> Path:
    """Rectangle 24 x 16, one centred bump of amplitude 0.5, 2 frames."""
    folder = tmp_path_factory.mktemp("render") / "centred"
    fg.run(_case({"shape": "rectangle", "lx": LX, "ly": LY}, CENTRED, 0.5), folder=folder)
    return folder


def _pixel_world(pic: R.Picture, panel: int = 0):
    """World (x, y) of every pixel centre of a panel, from the camera and the image size."""
    p = pic.panels[panel]
    height = pic.image.shape[0]
    px = 2.0 * p.parallel_scale / height  # world units per pixel
    rows, cols = np.mgrid[0:height, p.col0:p.col1]
    x = p.focal[0] + (cols + 0.5 - 0.5 * (p.col0 + p.col1)) * px
    y = p.focal[1] - (rows + 0.5 - 0.5 * height) * px
    return x, y, px


def _expected_gray(run: Path, frame: int, x, y, clim) -> np.ndarray:
    """The gray level the gray code gives the P1 interpolant of re_psi at (x, y)."""
    m = meshio.read(run / "frames" / f"frame_{frame:06d}.vtu")
    tri = mtri.Triangulation(m.points[:, 0], m.points[:, 1], m.cells_dict["triangle"])
    v = mtri.LinearTriInterpolator(tri, m.point_data["re_psi"])(x, y)
    lo, hi = clim
    level = np.clip(np.floor(256 * (v.data - lo) / (hi - lo)), 0, 255)
    return np.ma.masked_array(255 - level, mask=np.ma.getmaskarray(v))


def _mp4_info(path: Path) -> tuple[int, int, int]:
    """Frame count (decoded by ffmpeg), width and height of an H.264 MP4."""
    n, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    # "ffmpeg -i FILE" describes the streams on stderr (and exits 1: no output given)
    info = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)],
                          capture_output=True, text=True, check=False).stderr
    width, height = re.search(r"Video: h264.*?, (\d+)x(\d+)", info).groups()
    return n, int(width), int(height)


def _gray(pic: R.Picture, panel: int = 0) -> np.ndarray:
    p = pic.panels[panel]
    rgb = pic.image[:, p.col0:p.col1].astype(int)
    assert np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 0], rgb[..., 2])
    return rgb[..., 0]


# --------------------------------------------------------------------------- the picture


def test_not_blank_and_background_outside_the_disk(pair_run):
    pic = R.render_frame(pair_run, "re_psi", frame=0, size=300)
    img = pic.image
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    x, y, px = _pixel_world(pic)
    inside = np.hypot(x, y) < RADIUS - 3 * px
    panel = img[:, pic.panels[0].col0:pic.panels[0].col1]
    colours = np.unique(panel[inside].reshape(-1, 3), axis=0)
    assert len(colours) > 100  # measured 233 levels of gray
    # the corners of a disk's frame are outside the container: background exactly
    # (the time label is in the upper left corner, the colour bar right of the panel)
    h, w = panel.shape[:2]
    for corner in (panel[h - 12:, :12], panel[h - 12:, w - 12:], panel[:12, w - 12:]):
        assert (corner == R.BACKGROUND).all()
    outside = np.hypot(x, y) > RADIUS + 3 * px
    assert (panel[outside & (y < 0)] == R.BACKGROUND).all()  # the lower half: no text there
    # the outline: every point of the wall is within a pixel of a black pixel
    gray = panel[..., 0].astype(int)
    for angle in np.linspace(0, 2 * np.pi, 48, endpoint=False):
        r, c = pic.panels[0].world_to_pixel(RADIUS * np.cos(angle), RADIUS * np.sin(angle),
                                            h)
        assert gray[int(r) - 1:int(r) + 2, int(c) - 1:int(c) + 2].min() <= 10


def test_upper_left_corner_is_background_without_the_time(pair_run):
    pic = R.render_frame(pair_run, frame=0, size=200, time_label=False, colorbar=False)
    assert pic.colorbar is None and pic.image.shape[1] == pic.panels[0].col1
    assert (pic.image[:12, :12] == R.BACKGROUND).all()


def test_time_label_is_drawn(pair_run):
    """The label has a band of its own above the container (tests/test_time_label.py): below
    it the picture is the one without a label, pixel for pixel."""
    with_t = R.render_frame(pair_run, frame=-1, size=200, colorbar=False).image
    without = R.render_frame(pair_run, frame=-1, size=200, colorbar=False,
                             time_label=False).image
    band = with_t.shape[0] - without.shape[0]
    assert band >= R.MIN_TIME_BAND
    np.testing.assert_array_equal(with_t[band:], without)
    rows, cols = np.nonzero(np.any(with_t[:band] != R.BACKGROUND, axis=2))
    assert len(rows) > 30  # "t = 2" in black
    assert cols.max() < 0.4 * with_t.shape[1]  # upper left


def test_pixels_are_the_gray_code_of_the_p1_field(pair_run):
    """Every pixel inside the disk has the gray of the P1 interpolant at its centre."""
    pic = R.render_frame(pair_run, "re_psi", frame=0, size=300, time_label=False)
    m = meshio.read(pair_run / "frames" / "frame_000000.vtu")
    peak = np.abs(m.point_data["re_psi"]).max()
    assert pic.clim == pytest.approx((-peak, peak), rel=1e-12)  # symmetric about 0
    x, y, px = _pixel_world(pic)
    expected = _expected_gray(pair_run, 0, x, y, pic.clim)
    inside = ~expected.mask & (np.hypot(x, y) < RADIUS - 3 * px)
    err = np.abs(_gray(pic) - expected.data)[inside]
    assert inside.sum() > 40_000
    assert err.max() <= 2


def test_positive_bump_dark_negative_bump_light(pair_run):
    pic = R.render_frame(pair_run, "re_psi", frame=0, size=300)
    height = pic.image.shape[0]
    p = pic.panels[0]
    px = 2.0 * p.parallel_scale / height

    def gray_at(x: float, y: float) -> float:
        col = p.col0 + 0.5 * (p.col1 - p.col0) + (x - p.focal[0]) / px
        row = 0.5 * height - (y - p.focal[1]) / px
        return float(pic.image[int(row) - 1:int(row) + 2, int(col) - 1:int(col) + 2, 0].mean())

    assert gray_at(4.0, 0.0) < 30     # +1: black = maximum
    assert gray_at(-4.0, 0.0) > 225   # -1: white = minimum
    assert abs(gray_at(0.0, 0.0) - 127.5) < 4  # psi = 0 between them: mid gray
    assert abs(gray_at(0.0, 7.0) - 127.5) < 4


def test_mirror_symmetric_field_renders_symmetric(centred_run):
    pic = R.render_frame(centred_run, frame=0, size=300, colorbar=False, time_label=False)
    x, y, px = _pixel_world(pic)
    assert pic.panels[0].focal == (0.0, 0.0)  # the container's centre is the image's
    gray = _gray(pic)
    inner = (np.abs(x) < LX / 2 - 3 * px) & (np.abs(y) < LY / 2 - 3 * px)
    assert np.abs(gray - gray[:, ::-1])[inner].max() <= 8
    assert np.abs(gray - gray[::-1, :])[inner].max() <= 8
    assert gray[inner].min() < 70  # the bump is there (0.5 of the limit 0.5: black)


def test_antisymmetric_pair_renders_as_inverted_mirror(pair_run):
    """psi(-x) = -psi(x) and limits symmetric about 0: gray(-x) = 255 - gray(x)."""
    pic = R.render_frame(pair_run, frame=0, size=300, time_label=False)
    x, y, px = _pixel_world(pic)
    gray = _gray(pic)
    inner = np.hypot(x, y) < RADIUS - 3 * px
    both = inner & inner[:, ::-1]
    assert np.abs(gray + gray[:, ::-1] - 255)[both].max() <= 16


def test_mesh_overlay(pair_run):
    plain = R.render_frame(pair_run, frame=0, size=300, colorbar=False).image.astype(int)
    meshed = R.render_frame(pair_run, frame=0, size=300, colorbar=False, mesh=True).image
    red = (meshed[..., 0].astype(int) - meshed[..., 2] > 80)
    assert red.sum() > 1000 and (plain[..., 0] - plain[..., 2] == 0).all()


def test_other_fields_have_their_maps(pair_run):
    for field, cmap in (("abs_psi", "magma_r"), ("rho", "cividis"), ("im_psi", "gray_r")):
        pic = R.render_frame(pair_run, field, frame=-1, size=120)
        assert pic.cmap == cmap
    assert R.render_frame(pair_run, "abs_psi", frame=0, size=64).clim[0] == 0.0


# ------------------------------------------------------------------- series and movies


def test_colour_limits_are_global_over_the_frames(pair_run):
    peak = max(np.abs(meshio.read(f).point_data["re_psi"]).max()
               for f in sorted((pair_run / "frames").glob("*.vtu")))
    pictures = list(R.render_series(pair_run, "re_psi", "all", size=64))
    assert len(pictures) == N_PAIR_FRAMES
    assert all(p.clim == pytest.approx((-peak, peak), rel=1e-12) for p in pictures)
    assert [p.panels[0].t for p in pictures] == [0.0, 0.5, 1.0, 1.5, 2.0]
    # frames differ (the field decays, the time label changes)
    assert all(np.any(a.image != b.image) for a, b in zip(pictures[:-1], pictures[1:], strict=True))


def test_render_frames_writes_one_png_per_frame(pair_run, tmp_path):
    paths = R.render_frames(pair_run, "rho", "all", tmp_path / "png", size=64)
    assert [p.name for p in paths] == [f"rho_{k:06d}.png" for k in range(N_PAIR_FRAMES)]
    assert all(iio.imread(p).shape[:2] == iio.imread(paths[0]).shape[:2] for p in paths)
    (one,) = R.render_frames(pair_run, "rho", "last", tmp_path / "last.png", size=64)
    assert one == tmp_path / "last.png" and one.exists()


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_movie_has_one_frame_per_saved_frame(pair_run, tmp_path, suffix):
    out = R.make_movie(pair_run, tmp_path / f"pair{suffix}", fps=4, size=100, progress=False)
    assert out.exists() and not list(tmp_path.glob(".*partial*"))
    if suffix == ".gif":
        frames = iio.imread(out, index=None)
        n, height, width = frames.shape[:3]
    else:
        n, width, height = _mp4_info(out)
    assert n == N_PAIR_FRAMES
    assert width % 2 == 0 and height % 2 == 0  # libx264 needs even sizes


def test_odd_frames_are_padded_even():
    odd = np.zeros((7, 9, 3), dtype=np.uint8)
    padded = _pad_even(odd)
    assert padded.shape == (8, 10, 3)
    assert (padded[7] == R.BACKGROUND).all() and (padded[:, 9] == R.BACKGROUND).all()


def test_movie_writes_odd_sizes(pair_run, tmp_path):
    """A size whose layout would be odd still gives an MP4 (every dimension is even)."""
    out = R.make_movie(pair_run, tmp_path / "odd.mp4", size=33, frames=[0, 1], progress=False)
    assert _mp4_info(out)[0] == 2


# ----------------------------------------------------------------------------- montage


def test_montage_shares_one_colour_scale(pair_run, centred_run, tmp_path):
    pic = R.montage([pair_run, centred_run], tmp_path / "m.png", frame=0, size=240)
    assert pic.path.exists() and iio.imread(pic.path).shape == pic.image.shape
    assert [p.title for p in pic.panels] == [f"disk R={RADIUS:g}", f"rectangle {LX:g}x{LY:g}"]
    assert pic.panels[0].col1 <= pic.panels[1].col0 and pic.colorbar[0] >= pic.panels[1].col1
    peak = np.abs(meshio.read(pair_run / "frames/frame_000000.vtu").point_data["re_psi"]).max()
    assert pic.clim == pytest.approx((-peak, peak))  # the larger of the two runs' ranges
    # both panels are the gray code of their own field on the shared limits
    for i, (run, inside) in enumerate([(pair_run, lambda x, y, px: np.hypot(x, y) <
                                        RADIUS - 3 * px),
                                       (centred_run, lambda x, y, px:
                                        (np.abs(x) < LX / 2 - 3 * px)
                                        & (np.abs(y) < LY / 2 - 3 * px))]):
        x, y, px = _pixel_world(pic, i)
        expected = _expected_gray(run, 0, x, y, pic.clim)
        mask = ~expected.mask & inside(x, y, px)
        assert mask.sum() > 5000
        assert np.abs(_gray(pic, i) - expected.data)[mask].max() <= 2
    # the amplitude-0.5 bump is mid-dark gray on the shared scale, not black
    x, y, px = _pixel_world(pic, 1)
    centre = _gray(pic, 1)[np.hypot(x, y) < 2 * px]
    assert 50 < centre.mean() < 75  # 255 (1 - (0.5 + peak) / (2 peak)), peak ~ 1: ~64
    # one colour bar: a strip holding the whole gray ramp, black at the top
    c0, c1 = pic.colorbar
    ramp = pic.image[:, c0:c1, 0].astype(int)
    column = ramp[:, np.argmax((ramp < 5).sum(axis=0))]
    dark, light = np.nonzero(column < 5)[0], np.nonzero(column > 250)[0]
    assert dark.size and light.size and dark.mean() < light.mean()
    # same world scale in both panels (pixels per unit length)
    assert pic.panels[0].parallel_scale == pic.panels[1].parallel_scale


# ------------------------------------------------------------------------------- plots


def test_plot_writes_a_png(pair_run, tmp_path):
    out = plot_diagnostics(pair_run, tmp_path / "d.png")
    img = iio.imread(out)
    assert img.shape[:2] == (600, 900) and len(np.unique(img.reshape(-1, img.shape[2]),
                                                          axis=0)) > 20
    fig = diagnostics_figure(pair_run)
    assert len(fig.axes) == 4 and len(fig.axes[0].lines[0].get_xdata()) == N_PAIR_FRAMES
    assert matplotlib.get_backend()  # untouched; the figure has its own Agg canvas


# --------------------------------------------------------------------------- errors, CLI


def test_bad_inputs_are_input_errors(pair_run, tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "file.txt").write_text("x")
    (tmp_path / "started").mkdir()
    (tmp_path / "started" / "case.toml").write_text("")
    for folder in (tmp_path / "missing", tmp_path / "empty", tmp_path / "file.txt",
                   tmp_path / "started"):
        with pytest.raises(RunFolderError, match=str(folder.name)):
            R.render_frame(folder)
    with pytest.raises(R.UnknownField, match="re_psi, im_psi, abs_psi, rho"):
        R.render_frame(pair_run, "phase")
    with pytest.raises(FrameSelectionError, match="5 frames"):
        R.render_frame(pair_run, frame=5)
    with pytest.raises(R.RenderOptionError):
        R.render_frame(pair_run, out=tmp_path / "a.txt")
    with pytest.raises(R.RenderOptionError):
        R.make_movie(pair_run, tmp_path / "a.avi")
    with pytest.raises(R.RenderOptionError):
        R.make_movie(pair_run, tmp_path / "a.gif", fps=0)
    with pytest.raises(DiagnosticsError):
        plot_diagnostics(tmp_path / "empty")
    for err in (RunFolderError, FrameSelectionError, R.UnknownField, R.RenderOptionError,
                DiagnosticsError):
        assert issubclass(err, InputError)


def test_selection_of_frames():
    assert select_frames(4, "all") == [0, 1, 2, 3]
    assert select_frames(4, "last") == [3] == select_frames(4, -1) == select_frames(4, "-1")
    assert select_frames(4, "first") == [0] == select_frames(4, "0")
    assert select_frames(4, [0, -1]) == [0, 3]
    for bad in ("every", 4, -5, [], [1.5], True):
        with pytest.raises(FrameSelectionError):
            select_frames(4, bad)


def test_cli_commands(pair_run, centred_run, tmp_path, capsys):
    png, gif = tmp_path / "r.png", tmp_path / "r.gif"
    assert main(["render", str(pair_run), "--frames", "0", "-o", str(png), "--size", "100",
                 "--mesh"]) == 0
    assert png.exists()
    assert main(["movie", str(pair_run), "--field", "abs_psi", "-o", str(gif), "--fps", "5",
                 "--size", "64", "-q"]) == 0
    assert len(iio.imread(gif, index=None)) == N_PAIR_FRAMES
    assert main(["montage", str(pair_run), str(centred_run), "-o", str(tmp_path / "m.png"),
                 "--size", "100", "--frame", "0"]) == 0
    assert main(["plot", str(pair_run), "-o", str(tmp_path / "d.png")]) == 0
    assert (tmp_path / "m.png").exists() and (tmp_path / "d.png").exists()
    capsys.readouterr()
    assert main(["render", str(tmp_path / "nope")]) == 2
    assert "no such run folder" in capsys.readouterr().err
    assert main(["render", str(pair_run), "--field", "psi"]) == 2
    assert "unknown field 'psi'" in capsys.readouterr().err


@pytest.mark.skipif(sys.platform != "linux", reason="EGL/OSMesa selection is for Linux")
def test_renders_headless_without_the_x_warning(tmp_path):
    """With no DISPLAY, VTK renders through EGL (or OSMesa) and prints no X warning."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", R.VTK_WINDOW_ENV)}
    code = "from fem_granular.render import render_backend; print(render_backend())"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=120, check=True)
    assert done.stdout.strip() in ("vtkEGLRenderWindow", "vtkOSOpenGLRenderWindow")
    assert "bad X server" not in done.stderr


@pytest.mark.skipif(sys.platform != "linux", reason="EGL/OSMesa selection is for Linux")
def test_configure_headless_choices(monkeypatch):
    """No display: EGL if libEGL is there, else OSMesa, else a clear error; a display or a
    user's own choice is left alone."""
    found: dict[str, str | None] = {}
    monkeypatch.setattr(R, "_find_library", lambda name: found.get(name))
    for var in ("DISPLAY", "WAYLAND_DISPLAY", R.VTK_WINDOW_ENV):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(R.HeadlessRenderError, match="libosmesa6"):
        R.configure_headless()
    found["OSMesa"] = "libOSMesa.so.8"
    assert R.configure_headless() == "vtkOSOpenGLRenderWindow"
    monkeypatch.delenv(R.VTK_WINDOW_ENV)
    found["EGL"] = "libEGL.so.1"
    assert R.configure_headless() == "vtkEGLRenderWindow" == os.environ[R.VTK_WINDOW_ENV]
    monkeypatch.setenv(R.VTK_WINDOW_ENV, "vtkXOpenGLRenderWindow")
    assert R.configure_headless() == "vtkXOpenGLRenderWindow"  # the user's choice
    monkeypatch.delenv(R.VTK_WINDOW_ENV)
    monkeypatch.setenv("DISPLAY", ":0")
    assert R.configure_headless() is None and R.VTK_WINDOW_ENV not in os.environ


def test_a_rendered_picture_shows_in_a_notebook_as_its_own_pixels(pair_run):
    # Jupyter asks an object for _repr_png_; the PNG (lossless) must be the picture itself
    import io

    from PIL import Image

    pic = R.render_frame(pair_run, "re_psi", frame=0, size=120)
    shown = np.asarray(Image.open(io.BytesIO(pic._repr_png_())).convert("RGB"))
    np.testing.assert_array_equal(shown, pic.image)
    assert "image" not in repr(pic)        # a notebook cell's text is not a pixel dump
