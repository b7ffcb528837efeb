"""``render``, ``movie``, ``montage`` and ``plot``: pictures of run folders
(:mod:`fem_granular.render`, :func:`fem_granular.plots.plot_diagnostics`)."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from ..errors import InputError
from .common import count

#: The fields a picture shows (the help of --field).
FIELDS = "re_psi, im_psi, abs_psi or rho"


def picture_options(parser: argparse.ArgumentParser, size: int) -> None:
    """``--mesh``, ``--size`` and ``-q`` of ``render`` and ``movie``."""
    parser.add_argument("--mesh", action="store_true", help="draw the mesh edges")
    parser.add_argument("--size", type=int, default=size,
                        help=f"panel size in pixels (default {size})")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def _cmd_render(args: argparse.Namespace) -> int:
    from ..render import render_frames

    paths = render_frames(args.run, args.field, args.frames, args.output, size=args.size,
                          mesh=args.mesh, progress=not args.quiet)
    print(paths[0] if len(paths) == 1 else f"{count(len(paths), 'image')}: {paths[0]} ... "
          f"{paths[-1]}")
    return 0


def _cmd_movie(args: argparse.Namespace) -> int:
    from ..render import make_movie

    print(make_movie(args.run, args.output, args.field, fps=args.fps, frames=args.frames,
                     size=args.size, mesh=args.mesh, progress=not args.quiet))
    return 0


def _cmd_montage(args: argparse.Namespace) -> int:
    from ..render import montage

    # like render and movie: without -o, beside the (first) run, in its images/
    out = args.output or Path(args.runs[0]) / "images" / f"montage_{args.field}.png"
    frame = args.frame.strip()
    if frame not in ("first", "last") and not re.fullmatch(r"-?\d+", frame):
        raise InputError(f"--frames {args.frame!r}: a montage shows one frame of each run; "
                         "give first, last or a frame number N (negative from the end).")
    print(montage(args.runs, out, args.field, frame, size=args.size, mesh=args.mesh).path)
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from ..plots import plot_diagnostics

    print(plot_diagnostics(args.run, args.output))
    return 0


def add_render(sub: argparse._SubParsersAction) -> None:
    """``fem-granular render``: its options."""
    g = sub.add_parser("render", help="render frames of a run folder to PNG images")
    g.add_argument("run", help="run folder")
    g.add_argument("--field", default="re_psi", help=f"{FIELDS} (default re_psi)")
    g.add_argument("--frames", default="last", help="all, first, last (default), a frame "
                   "number N (-1 = last) or A:B[:STEP] (frames A to B-1, every STEP-th)")
    g.add_argument("-o", "--output", help="image file, or folder for several frames "
                   "(default RUN/images/FIELD_NNNNNN.png)")
    picture_options(g, 800)
    g.set_defaults(func=_cmd_render)


def add_movie(sub: argparse._SubParsersAction) -> None:
    """``fem-granular movie``: its options."""
    m = sub.add_parser("movie", help="make an MP4 or GIF movie of a run's frames")
    m.add_argument("run", help="run folder")
    m.add_argument("--field", default="re_psi", help=f"{FIELDS} (default re_psi)")
    m.add_argument("-o", "--output", help="movie file, .mp4 or .gif "
                   "(default RUN/images/FIELD.mp4)")
    m.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10)")
    m.add_argument("--frames", default="all", help="all (default), A:B[:STEP] (frames A to "
                   "B-1, every STEP-th, as a Python slice: 0:20:2, ::5, 10:) or a frame number")
    picture_options(m, 600)
    m.set_defaults(func=_cmd_movie)


def add_montage(sub: argparse._SubParsersAction) -> None:
    """``fem-granular montage``: its options."""
    n = sub.add_parser("montage", help="several runs side by side on one colour scale")
    n.add_argument("runs", nargs="+", help="run folders")
    n.add_argument("-o", "--output", help="image file (.png; default "
                   "RUN_A/images/montage_FIELD.png, beside the first run)")
    n.add_argument("--field", default="re_psi", help=f"{FIELDS} (default re_psi)")
    n.add_argument("--frames", "--frame", dest="frame", default="last",
                   help="the one frame of each run shown: first, last (default) or a frame "
                   "number (--frame is the same)")
    n.add_argument("--mesh", action="store_true", help="draw the mesh edges")
    n.add_argument("--size", type=int, default=500, help="largest panel's size (default 500)")
    n.set_defaults(func=_cmd_montage)


def add_plot(sub: argparse._SubParsersAction) -> None:
    """``fem-granular plot``: its options."""
    d = sub.add_parser("plot", help="plot a run's diagnostics over time")
    d.add_argument("run", help="run folder")
    d.add_argument("-o", "--output", help="image file (default RUN/images/diagnostics.png)")
    d.set_defaults(func=_cmd_plot)
