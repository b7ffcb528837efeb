"""Command line: ``fem-granular run|resume|theory|...``; each command is a thin layer
over a documented function.

Exit codes: 0 success, 2 bad input (a one-paragraph message, no traceback), 3 blow-up
(last good state and a checkpoint kept), 130 stopped by SIGINT (Ctrl-C) and 143 by
SIGTERM (a final frame and checkpoint written: ``fem-granular resume`` continues).
"""

from __future__ import annotations

import argparse
import sys

from .case import load_case
from .errors import InputError
from .simulation import Run, RunBlewUp, resume, run
from .theory import summary

EXIT_INPUT, EXIT_BLOWUP = 2, 3
EXIT_STOPPED = {"interrupted": 130, "terminated": 143}


def _report(r: Run) -> int:
    d = r.diagnostics
    print(f"{r.status}: t = {r.state.t:g} after {r.state.step} steps in {r.wall_time:.1f} s; "
          f"{len(r.frames)} frames in {r.folder}")
    print(f"max|psi| = {d['max_abs_psi'][-1]:.6g}, rho in [{d['min_rho'][-1]:.4g}, "
          f"{d['max_rho'][-1]:.4g}], mass drift {d['mass_drift'][-1]:.2e}")
    if r.status in EXIT_STOPPED:
        print(f"fem-granular: {r.status} at t = {r.state.t:g}; the last state is saved. "
              f"Continue with: fem-granular resume {r.folder}", file=sys.stderr)
    return EXIT_STOPPED.get(r.status, 0)


def _cmd_run(args: argparse.Namespace) -> int:
    return _report(run(load_case(args.case), folder=args.output, overwrite=args.overwrite,
                       progress=not args.quiet, catch_signals=True))


def _cmd_resume(args: argparse.Namespace) -> int:
    return _report(resume(args.folder, progress=not args.quiet, catch_signals=True))


def _cmd_theory(args: argparse.Namespace) -> int:
    case = load_case(args.case)
    for key, value in summary(case.model).items():
        print(f"{key:>18}: {value:.6g}" if isinstance(value, float) else f"{key:>18}: {value}")
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    from .render import render_frames

    paths = render_frames(args.run, args.field, args.frames, args.output, size=args.size,
                          mesh=args.mesh, progress=not args.quiet)
    print(paths[0] if len(paths) == 1 else f"{len(paths)} images: {paths[0]} ... {paths[-1]}")
    return 0


def _cmd_movie(args: argparse.Namespace) -> int:
    from .render import make_movie

    print(make_movie(args.run, args.output, args.field, fps=args.fps, frames=args.frames,
                     size=args.size, mesh=args.mesh, progress=not args.quiet))
    return 0


def _cmd_montage(args: argparse.Namespace) -> int:
    from .render import montage

    print(montage(args.runs, args.output, args.field, args.frame, size=args.size,
                  mesh=args.mesh).path)
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from .plots import plot_diagnostics

    print(plot_diagnostics(args.run, args.output))
    return 0


def parser() -> argparse.ArgumentParser:
    """The argument parser of ``fem-granular``."""
    p = argparse.ArgumentParser(prog="fem-granular", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a case file, writing VTU/PVD frames and diagnostics")
    r.add_argument("case", help="TOML case file")
    r.add_argument("-o", "--output", help="run folder (default: [output] folder)")
    r.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_run)
    c = sub.add_parser("resume", help="continue an interrupted run from its last checkpoint")
    c.add_argument("folder", help="run folder")
    c.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=_cmd_resume)
    t = sub.add_parser("theory", help="print the linear theory (k_c, gamma_c, epsilon) of a case")
    t.add_argument("case", help="TOML case file")
    t.set_defaults(func=_cmd_theory)
    # further commands register here, one block each
    g = sub.add_parser("render", help="render frames of a run folder to PNG images")
    g.add_argument("run", help="run folder")
    g.add_argument("--field", default="re_psi", help=f"{fields} (default re_psi)")
    g.add_argument("--frames", default="last",
                   help="all, first, last (default) or a frame number N (-1 = last)")
    g.add_argument("-o", "--output", help="image file, or folder for several frames "
                   "(default RUN/images/FIELD_NNNNNN.png)")
    g.add_argument("--mesh", action="store_true", help="draw the mesh edges")
    g.add_argument("--size", type=int, default=800, help="panel size in pixels (default 800)")
    g.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_render)
    m = sub.add_parser("movie", help="make an MP4 or GIF movie of a run's frames")
    m.add_argument("run", help="run folder")
    m.add_argument("--field", default="re_psi", help=f"{fields} (default re_psi)")
    m.add_argument("-o", "--output", help="movie file, .mp4 or .gif "
                   "(default RUN/images/FIELD.mp4)")
    m.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10)")
    m.add_argument("--frames", default="all", help="all (default), or a frame number")
    m.add_argument("--mesh", action="store_true", help="draw the mesh edges")
    m.add_argument("--size", type=int, default=600, help="panel size in pixels (default 600)")
    m.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    m.set_defaults(func=_cmd_movie)
    n = sub.add_parser("montage", help="several runs side by side on one colour scale")
    n.add_argument("runs", nargs="+", help="run folders")
    n.add_argument("-o", "--output", required=True, help="image file (.png)")
    n.add_argument("--field", default="re_psi", help=f"{fields} (default re_psi)")
    n.add_argument("--frame", default="last", help="first, last (default) or a frame number")
    n.add_argument("--mesh", action="store_true", help="draw the mesh edges")
    n.add_argument("--size", type=int, default=500, help="largest panel's size (default 500)")
    n.set_defaults(func=_cmd_montage)
    d = sub.add_parser("plot", help="plot a run's diagnostics over time")
    d.add_argument("run", help="run folder")
    d.add_argument("-o", "--output", help="image file (default RUN/images/diagnostics.png)")
    d.set_defaults(func=_cmd_plot)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fem-granular`` console script."""
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except InputError as err:
        print(f"fem-granular: error: {err}", file=sys.stderr)
        return EXIT_INPUT
    except RunBlewUp as err:
        print(f"fem-granular: {err}", file=sys.stderr)
        return EXIT_BLOWUP
