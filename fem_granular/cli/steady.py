"""``steady`` and ``continue``: the steady state nearest a frame and its branch in a model
parameter (:func:`fem_granular.steady.steady`, :func:`fem_granular.branch.continue_branch`)."""

from __future__ import annotations

import argparse
import json
import re
import sys

from .common import EXIT_STOPPED, print_json


def _interrupted(what: str) -> int:
    print(f"fem-granular: interrupted {what}; nothing was written.", file=sys.stderr)
    return EXIT_STOPPED["interrupted"]


def _cmd_steady(args: argparse.Namespace) -> int:
    from ..steady import steady

    frame = int(args.frame) if re.fullmatch(r"-?\d+", args.frame.strip()) else args.frame
    try:
        if args.output:
            from ..steady_frames import steady_run

            s, folder = steady_run(args.source, args.output, frame=frame, eigs=args.eigs,
                                   tol=args.tol)
        else:
            s, folder = steady(args.source, frame=frame, eigs=args.eigs, tol=args.tol), None
    except KeyboardInterrupt:        # steady_run removed its folder
        return _interrupted("before the steady state was found")
    lam = [[float(z.real), float(z.imag)] for z in s.eigenvalues]
    if args.json:
        print_json({"residual": s.residual, "iterations": s.iterations,
                    "psi_abs_max": s.psi_abs_max, "psi_abs_center": s.psi_abs_center,
                    "mass": s.mass, "eigenvalues": lam,
                    "run_folder": None if folder is None else str(folder)})
        return 0
    print(f"steady state: residual {s.residual:.2e} after {s.iterations} Newton steps, "
          f"max|psi| = {s.psi_abs_max:.10f}, |psi| at the centre = {s.psi_abs_center:.10f}, "
          f"mass = {s.mass:.10g}")
    for re_, im in lam:
        print(f"  lambda = {re_:+.6e} {im:+.6e}i")
    if folder is not None:
        modes = f", frames 1..{len(lam)} its eigenvectors" if lam else ""
        print(f"{folder}: frame 0 the steady state{modes}")
    return 0


def _cmd_continue(args: argparse.Namespace) -> int:
    """Continue, write the table (CSV, JSON) and the figure into ``-o`` (default
    :func:`~fem_granular.branch.default_folder`), print a summary (or the JSON). Exit 0,
    or 1 if the continuation stopped early (what it found is written), 130 if interrupted
    (before the first point: a one-line message and no file).
    """
    from ..branch import continue_branch, default_folder, outputs, parameter, write_outputs

    key = parameter(args.param)
    dests = outputs(args.output or default_folder(args.source, key))  # refused before the work
    try:
        branch = continue_branch(args.source, args.param, args.to, ds=args.ds, eigs=args.eigs)
    except KeyboardInterrupt:        # in the starting Newton: no point yet, no file made
        return _interrupted("before the first point of the branch was found")
    data = write_outputs(branch, dests)
    if args.json:
        print(json.dumps(data, indent=2, allow_nan=False))
    else:
        print(f"continuation in {branch.name}: {branch.message}")
        for e in branch.events:
            print(f"  {e.kind} at {key} = {e.parameter:.8g} (|psi| at the centre "
                  f"{e.psi_abs_center:.6f}, after point {e.index})")
        print(dests[0].path)
    if not branch.complete:
        print(f"fem-granular: the continuation stopped early: {branch.message}",
              file=sys.stderr)
    return {"stalled": 1, "interrupted": EXIT_STOPPED["interrupted"]}.get(branch.stopped, 0)


def add_steady(sub: argparse._SubParsersAction) -> None:
    """``fem-granular steady``: its options."""
    y = sub.add_parser("steady", help="the steady state nearest a run's frame (or a case's "
                       "initial state) by Newton's method on the mesh, and its leading "
                       "eigenvalues (docs/steady.md)")
    y.add_argument("source", help="run folder or case file (.toml)")
    y.add_argument("--frame", default="last", help="first, last (default) or a frame number "
                   "of a run folder")
    y.add_argument("--eigs", type=int, default=6, help="how many leading eigenvalues "
                   "(default 6; 0 for none)")
    y.add_argument("--tol", type=float, default=1e-10, help="residual norm to reach "
                   "(default 1e-10)")
    y.add_argument("--json", action="store_true", help="print one JSON object (eigenvalues "
                   "as [re, im], largest real part first, mass mode removed)")
    y.add_argument("-o", "--output", help="write a new run folder: frame 0 the steady "
                   "state, frames 1..K the leading eigenvectors as perturbations (psi', "
                   "rho'), for `fem-granular render` (docs/steady_folds.md; never "
                   "overwritten)")
    y.set_defaults(func=_cmd_steady)


def add_continue(sub: argparse._SubParsersAction) -> None:
    """``fem-granular continue``: its options."""
    c = sub.add_parser("continue", help="continue a run's steady state in a model parameter "
                       "(pseudo-arclength): the branch as CSV and JSON, its folds and branch "
                       "points, a figure (docs/steady.md)")
    c.add_argument("source", help="run folder (its last frame) or case file (.toml)")
    c.add_argument("--param", default="model.gamma", help="model.KEY to continue in: gamma "
                   "(default), omega, b, alpha, beta or mu")
    c.add_argument("--to", type=float, required=True, help="the parameter value to reach")
    c.add_argument("--ds", type=float, default=0.05, help="first arclength step (default "
                   "0.05; the largest is 8 times it)")
    c.add_argument("--eigs", type=int, default=6, help="leading eigenvalues at each point "
                   "(default 6; 0 for none)")
    c.add_argument("-o", "--output", help="folder for branch.csv, branch.json, branch.png "
                   "(default branches/SOURCE_KEY; never overwritten)")
    c.add_argument("--json", action="store_true", help="print the branch as one JSON object")
    c.set_defaults(func=_cmd_continue)
