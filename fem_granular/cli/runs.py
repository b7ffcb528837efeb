"""``run``, ``resume`` and ``cases``: run a case into a run folder, continue one, and
list or copy the shipped cases (:func:`fem_granular.simulation.run`,
:func:`~fem_granular.simulation.resume`, :mod:`fem_granular.examples`)."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from ..errors import InputError
from .common import EXIT_STOPPED, case_from, count, set_option, verbosity

if TYPE_CHECKING:
    from ..simulation import Run


def _report(r: Run) -> int:
    d = r.diagnostics
    print(f"{r.status}: t = {r.state.t:g} after {count(r.state.step, 'step')} in "
          f"{r.wall_time:.1f} s; {count(len(r.files), 'frame')} in {r.folder}")
    print(f"max|psi| = {d['max_abs_psi'][-1]:.6g}, rho in [{d['min_rho'][-1]:.4g}, "
          f"{d['max_rho'][-1]:.4g}], mass drift {d['mass_drift'][-1]:.2e}")
    if r.status in EXIT_STOPPED:
        print(f"fem-granular: {r.status} at t = {r.state.t:g}; the last state is saved. "
              f"Continue with: fem-granular resume {r.folder}", file=sys.stderr)
    return EXIT_STOPPED.get(r.status, 0)


def _cmd_run(args: argparse.Namespace) -> int:
    from ..simulation import run
    from ..validation import path_problem

    problem = None if args.output is None else path_problem(args.output, recorded=True)
    if problem is not None:       # case.toml records the folder
        raise InputError(f"-o {args.output!r}: not a usable path: {problem}.")
    return _report(run(case_from(args), folder=args.output, overwrite=args.overwrite,
                       progress=not args.quiet, catch_signals=True))


def _cmd_resume(args: argparse.Namespace) -> int:
    from ..simulation import resume

    return _report(resume(args.folder, progress=not args.quiet, catch_signals=True))


def _cmd_cases(args: argparse.Namespace) -> int:
    from .. import examples

    if args.copy is None:
        if args.dest is not None:
            raise InputError(f"fem-granular cases: a destination ({args.dest}) goes with "
                             "--copy NAME: fem-granular cases --copy NAME [DEST].")
        names = examples.example_names()
        width = max(map(len, names))
        for name in names:
            print(f"{name:<{width}}  {examples.describe(examples.example_path(name))}")
        print(f"({examples.data_root() / 'cases'}; copy one with: fem-granular cases --copy "
              "NAME [DEST])")
        return 0
    paths = examples.copy_example(args.copy, args.dest or ".")
    print("\n".join(map(str, paths)))
    if args.copy != "all":
        command = "study" if args.copy.startswith("studies/") else "run"
        print(f"run it with: fem-granular {command} {paths[0]}")
    return 0


def add_run(sub: argparse._SubParsersAction) -> None:
    """``fem-granular run``: its options."""
    r = sub.add_parser("run", help="run a case file, writing VTU/PVD frames and diagnostics")
    r.add_argument("case", help="TOML case file")
    r.add_argument("-o", "--output", help="run folder (default: [output] folder)")
    r.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    set_option(r)
    verbosity(r)
    r.set_defaults(func=_cmd_run)


def add_resume(sub: argparse._SubParsersAction) -> None:
    """``fem-granular resume``: its options."""
    c = sub.add_parser("resume", help="continue an interrupted run from its last checkpoint")
    c.add_argument("folder", help="run folder")
    verbosity(c)
    c.set_defaults(func=_cmd_resume)


def add_cases(sub: argparse._SubParsersAction) -> None:
    """``fem-granular cases``: its options."""
    e = sub.add_parser("cases", help="list the shipped cases and studies, or copy one (with "
                       "the meshes it uses) to run or edit")
    e.add_argument("--copy", metavar="NAME", help="copy the case or study NAME (or 'all') "
                   "into DEST/cases/, its meshes into DEST/meshes/")
    e.add_argument("dest", nargs="?", help="folder to copy into (default: the current one)")
    e.set_defaults(func=_cmd_cases)
