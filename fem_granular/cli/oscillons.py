"""``oscillon``, ``oscillon-branch`` and ``oscillon-pairs``: the radial oscillon of Fig. 2,
its branch of Fig. 3 and the interaction law of two oscillons (:mod:`fem_granular.oscillon`,
with 2D pair runs of :mod:`fem_granular.pairs`), and the parsers of their options."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import InputError
from .common import Stages, figure_file, figure_output, print_json, quiet_option, table_file

if TYPE_CHECKING:
    from ..destination import Destination
    from ..model import ModelParams


def model_params(gamma: float, mu: float, b: float, omega: float, alpha: float,
                 eta: float) -> ModelParams:
    r"""Model parameters from the command line's values, with :math:`\beta = \alpha/\eta`.

    Checked like the case file's ``[model]`` (:mod:`fem_granular.validation`).

    Raises
    ------
    InputError
        If ``alpha`` or ``eta`` is not positive, ``gamma`` or ``mu`` is negative, or any
        value is not finite.
    """
    from ..model import ModelParams
    from ..validation import real

    def flag(name: str, value: float, low: float | None = None, strict: bool = False) -> float:
        return real(f"--{name}", value, low=low, strict=strict, error=InputError)

    return ModelParams(gamma=flag("gamma", gamma, 0), omega=flag("omega", omega),
                       b=flag("b", b), alpha=flag("alpha", alpha, 0, strict=True),
                       beta=alpha / flag("eta", eta, 0, strict=True),
                       mu=flag("mu", mu, 0), given_eta=True)


#: Largest azimuthal order accepted on the command line (the far-field limit is reached
#: well before: the centrifugal barrier m^2/r^2 empties the core).
MAX_MODE = 50


def parse_modes(text: str) -> tuple[int, ...]:
    """Azimuthal orders from ``"0-6"``, ``"2"`` or ``"0,2,3"`` (ranges and lists may mix).

    Raises
    ------
    InputError
        For anything but non-negative integers and increasing ranges ``a-b``, or more than
        :data:`MAX_MODE`.
    """
    modes: list[int] = []
    bad = InputError(
        f"--modes {text!r}: give azimuthal orders m as non-negative integers, a range "
        f"such as 0-6, or a comma-separated list such as 0,2,3 (each m at most "
        f"{MAX_MODE}).")
    for part in text.split(","):
        ends = part.strip().split("-")
        if len(ends) > 2 or not all(e.strip().isdigit() for e in ends):
            raise bad
        lo, hi = int(ends[0]), int(ends[-1])
        if hi < lo or hi > MAX_MODE:
            raise bad
        modes.extend(range(lo, hi + 1))
    return tuple(sorted(set(modes)))


def parse_pair_runs(items: list[str]) -> list[tuple[str, float]]:
    """``--run`` values ``PHASE:D0[,D0...]`` as (phase, d0) pairs.

    Raises
    ------
    InputError
        A phase other than like or opposite, or a distance that is not a positive number.
    """
    from ..oscillon.interaction import PHASES

    runs = []
    for item in items:
        phase, _, rest = item.partition(":")
        try:
            d0s = [float(x) for x in rest.split(",")]
        except ValueError:
            d0s = []
        if phase not in PHASES or not d0s or not all(0 < d < 1e3 for d in d0s):
            raise InputError(f"--run {item!r}: give PHASE:D0[,D0...] with PHASE one of "
                             f"{', '.join(PHASES)} and positive distances below 1000, e.g. "
                             "--run opposite:28,30 --run like:34.")
        runs += [(phase, d) for d in d0s]
    return runs


def model_options(parser: argparse.ArgumentParser) -> None:
    """``--gamma`` ... ``--eta`` at the Fig. 2 values, for the radial commands."""
    for name, default in (("gamma", 1.8), ("mu", 0.527), ("b", 2.0), ("omega", 1.0),
                          ("alpha", 1.0), ("eta", 2.78)):
        parser.add_argument(f"--{name}", type=float, default=default,
                            help=f"(default {default:g})")


def radial_options(parser: argparse.ArgumentParser, order: bool = False,
                   mode: bool = True) -> None:
    """The radial problem's ``--R``, ``--h`` (with ``order``, ``--order``; with ``mode``,
    ``--mode``), shared by the radial commands."""
    parser.add_argument("--R", type=float, default=60.0, help="disk radius (default 60)")
    parser.add_argument("--h", type=float, default=0.1, help="element length (default 0.1)")
    if order:
        parser.add_argument("--order", type=int, choices=(1, 2), default=2,
                            help="P1 or P2 (default 2)")
    if mode:
        parser.add_argument("--mode", choices=("far-field", "mass"), default="far-field",
                            help="fix rho0 = mu (far-field, default) or the mean density "
                            "(mass)")


def _cmd_oscillon(args: argparse.Namespace) -> int:
    from .. import oscillon

    p = model_params(args.gamma, args.mu, args.b, args.omega, args.alpha, args.eta)
    output = figure_file(args.output, "fig2.png")
    try:
        sol = oscillon.solve(p, R=args.R, h=args.h, order=args.order, mode=args.mode)
    except oscillon.ConvergenceError as err:
        print(f"fem-granular: no oscillon found: {err}", file=sys.stderr)
        return 1
    tail = oscillon.tail_fit(sol)
    lam = oscillon.stability(sol).largest
    output.write_with(lambda path: oscillon.plot_profile(sol, path, tail))
    if args.json:
        print_json({
            "model": {k: getattr(args, k) for k in ("gamma", "mu", "b", "omega", "alpha", "eta")},
            "R": args.R, "h": args.h, "order": args.order, "mode": sol.mode,
            "psi0": sol.psi0, "mass_deficit": sol.mass_deficit, "rho0": sol.rho0,
            "residual": sol.residual, "iterations": sol.iterations,
            "tail": {"p": tail.p, "window": tail.window, "p_asymptotic": tail.p_asymptotic,
                     "p_predicted": tail.p_predicted},
            "largest_eigenvalue": lam, "stable": lam.real < 0, "figure": str(output.path)})
        return 0
    print(f"|psi(0)| = {sol.psi0:.10f}, m = {sol.mass_deficit:.8f}, rho0 = {sol.rho0:.8f} "
          f"({sol.mode}), residual {sol.residual:.1e} after {sol.iterations} iterations")
    print(f"tail p: measured {tail.p:.6f} (K0 fit on r in [{tail.window[0]:g}, "
          f"{tail.window[1]:g}]), r^-1/2 exp(pr) fit {tail.p_asymptotic:.6f}, "
          f"predicted {tail.p_predicted:.6f}")
    print(f"largest eigenvalue {lam.real:.3e}: {'stable' if lam.real < 0 else 'unstable'}")
    print(output.path)
    return 0


def _cmd_oscillon_branch(args: argparse.Namespace) -> int:
    from .. import oscillon
    from ..oscillon.figures import plot_mode_branch
    from ..oscillon.modes import mode_branch, summary

    modes = None if args.modes is None else parse_modes(args.modes)
    if modes is not None and args.convergence:
        raise InputError("--modes and --convergence exclude each other: the convergence "
                         "table has no spectra; run them separately.")
    table = table_file(args.table)
    if args.convergence:
        Stages(args, 1)("the convergence table: 9 branches, R = 40, 60, 80 by h = 0.2, "
                        "0.1, 0.05")
        rows = oscillon.convergence_study(mode=args.mode)
        for row in rows:
            print("  ".join(f"{k} = {v:.10g}" for k, v in row.items()))
        if table:
            table.write_with(lambda p: oscillon.write_csv(rows, p))
        return 0
    output = figure_file(args.output, "fig3.png" if modes is None else "fig3_modes.png")
    stage = Stages(args, 4 if modes is None else 5)
    space = oscillon.radial_space(args.R, args.h)
    stage(f"the Fig. 2 oscillon (R = {args.R:g}, h = {args.h:g})")
    fig2 = oscillon.solve(oscillon.FIG2, space=space, mode=args.mode)
    stage("the start of the branch, gamma = 1.8")
    start = oscillon.solve(oscillon.fig3_params(1.8), space=space, mode=args.mode, guess=fig2.X)
    stage("continuing the branch" + (" (and the spectrum at every point)" if modes is None
                                     else ""))
    branch = oscillon.continue_branch(start, eigen=modes is None)
    if modes is not None:
        stage(f"the spectra of modes {', '.join(map(str, modes))} at "
              f"{len(branch.points)} points")
        mb = mode_branch(branch, modes)
        print("\n".join(summary(mb)))
        stage(f"drawing {output.path}")
        output.write_with(lambda p: plot_mode_branch(mb, p))
        if table:
            table.write_with(lambda p: oscillon.write_csv(mb.table(), p))
        stage.finish()
        print(output.path)
        return 0
    for name, fold in zip(("gamma_c1", "gamma_c2"), branch.bounding_folds(), strict=True):
        if fold is not None:
            print(f"{name} = {fold.gamma:.7f} (|psi(0)| = {fold.psi0:.5f}, m = "
                  f"{fold.mass_deficit:.4f})")
    print("all folds: " + ", ".join(f"{f.gamma:.7f}" for f in branch.folds))
    print("lambda = 0 at: " + ", ".join(f"{g:.7f}" for g in branch.crossings))
    stage(f"drawing {output.path}")
    output.write_with(lambda p: oscillon.plot_branch(branch, p))
    if table:
        table.write_with(lambda p: oscillon.write_csv(branch.table(), p))
    stage.finish()
    print(output.path)
    return 0


def _cmd_oscillon_pairs(args: argparse.Namespace) -> int:
    from .. import oscillon
    from ..oscillon.figures import plot_interaction
    from ..oscillon.interaction import PHASES, interaction_law

    p = model_params(args.gamma, args.mu, args.b, args.omega, args.alpha, args.eta)
    output = figure_file(args.output, "pairs.png")
    runs, write = _pair_runs(args.run, args.write, args.t_end) if args.run else ([], None)
    try:
        law = interaction_law(oscillon.solve(p, R=args.R, h=args.h))
    except oscillon.ConvergenceError as err:
        print(f"fem-granular: no oscillon found: {err}", file=sys.stderr)
        return 1
    data = list(args.data or [])
    if runs:
        data.append(_run_pairs(runs, write, args.t_end, args.run))
    measured = []
    if data:
        from .. import pairs

        tracks = [tr for path in data for tr in pairs.read_pairs(path)[1]]
        for tr in tracks:
            d, ddot = pairs.velocity(tr, which="fit")
            measured.append((tr.phase, "2D runs (fitted centres)", d, ddot))
    output.write_with(lambda path: plot_interaction(law, path, measured, (8.0, args.d_max)))
    rest = {ph: [{"d": d, "bound": b, "peak_distance": law.peak_distance(d, ph)}
                 for d, b in law.rest_distances(ph, 8.0, args.d_max)] for ph in PHASES}
    if args.json:
        print_json({"model": {k: getattr(args, k) for k in ("gamma", "mu", "b", "omega",
                                                            "alpha", "eta")},
                    "R": args.R, "h": args.h, "p": law.p, "K": law.K,
                    "amplitude": law.amplitude, "phi": {ph: law.phi(ph) for ph in PHASES},
                    "rest_distances": rest, "figure": str(output.path)})
        return 0
    print(f"tail p = {law.p:.5f}; ddot = -2 sigma Re[K K_1(-p d)], K = {law.K:.5f}")
    for ph in PHASES:
        print(f"{ph}: ddot ~ {law.amplitude:.4f} exp({law.p.real:.4f} d)/sqrt(d) "
              f"cos({law.p.imag:.4f} d {law.phi(ph):+.4f})")
        for row in rest[ph]:
            print(f"  rest at d = {row['d']:.3f} ({'bound' if row['bound'] else 'unstable'}; "
                  f"|psi| maxima {row['peak_distance']:.3f} apart)")
    print(output.path)
    return 0


def _pair_runs(items: list[str], write: str | None,
               t_end: float) -> tuple[list[tuple[str, float]], Destination]:
    """The checked ``--run`` pairs and their ``--write`` file, before anything runs: it must
    be a new file in an existing, writable folder."""
    from ..destination import destination

    runs = parse_pair_runs(items)
    if write is None:
        raise InputError("--run needs --write FILE.json: the runs' data are kept there.")
    dest = destination("--write", write, replace=False)
    from ..pairs import SKIP, WINDOW

    if not (SKIP + WINDOW < t_end < 1e6):
        raise InputError(f"--t-end {t_end:g}: give a simulated time above the transient and "
                         f"one fit window, {SKIP + WINDOW:g} (the velocities are measured "
                         "after them), and below 1e6.")
    return runs, dest


def _run_pairs(runs: list[tuple[str, float]], write: Destination, t_end: float,
               items: list[str]) -> Path:
    """Run ``runs`` (:func:`fem_granular.pairs.measure_pair`) and write them to
    ``write`` (never over a file: one made there meanwhile is kept); return its path."""
    from .. import pairs

    tracks = []
    for phase, d0 in runs:
        tracks.append(tr := pairs.measure_pair(d0, phase, t_end=t_end))
        print(f"{phase} pair from d0 = {d0:g}: fitted centres {tr.d_fit[0]:.3f} -> "
              f"{tr.d_fit[-1]:.3f} by t = {tr.t[-1]:g} ({tr.wall_time:.0f} s)"
              + (f", flags {', '.join(tr.flags)}" if tr.flags else ""), flush=True)
    return pairs.write_pairs(write, tracks, command="fem-granular oscillon-pairs --run "
                             + " --run ".join(items))


def add_oscillon(sub: argparse._SubParsersAction) -> None:
    """``fem-granular oscillon``: its options."""
    o = sub.add_parser("oscillon", help="Fig. 2: the stationary axisymmetric oscillon")
    model_options(o)
    radial_options(o, order=True)
    figure_output(o, "fig2.png")
    o.add_argument("--json", action="store_true", help="print the numbers as one JSON object "
                   "(complex numbers as {re, im})")
    o.set_defaults(func=_cmd_oscillon)


def add_oscillon_branch(sub: argparse._SubParsersAction) -> None:
    """``fem-granular oscillon-branch``: its options."""
    b = sub.add_parser("oscillon-branch", help="Fig. 3: the oscillon branch for eta = 5/gamma, "
                       "its stability and folds")
    figure_output(b, "fig3.png", "with --modes fig3_modes.png; ")
    b.add_argument("--table", help="also write the branch (or the convergence table) as CSV "
                   "(in an existing folder; an earlier table is replaced)")
    radial_options(b)
    b.add_argument("--convergence", action="store_true",
                   help="instead: |psi(0)|, m and the folds for R = 40, 60, 80, h = 0.2, 0.1, "
                   "0.05")
    b.add_argument("--modes", help="instead of Fig. 3: the largest Re lambda of each azimuthal "
                   "mode cos(m theta) along the branch, e.g. 0-6, 2 or 0,2,3 (-o the plot, "
                   "--table one row per branch point)")
    quiet_option(b)
    b.set_defaults(func=_cmd_oscillon_branch)


def add_oscillon_pairs(sub: argparse._SubParsersAction) -> None:
    """``fem-granular oscillon-pairs``: its options."""
    q = sub.add_parser("oscillon-pairs", help="the interaction law of two oscillons: ddot "
                       "against d from the tail, its bound distances, and 2D data")
    model_options(q)
    radial_options(q, mode=False)
    figure_output(q, "pairs.png")
    q.add_argument("--data", action="append", help="measured pair runs to overlay (a JSON "
                   "file of fem_granular.pairs.write_pairs, e.g. "
                   "docs/data/oscillon_pairs.json; may be given more than once)")
    q.add_argument("--run", action="append", metavar="PHASE:D0[,D0...]",
                   help="first run pairs in 2D (fem_granular.pairs: walls 30 away, "
                   "far field held, h = 0.7), e.g. like:31,34; repeatable; needs --write")
    q.add_argument("--write", help="new JSON file for the data of --run, in an existing "
                   "folder (checked before the runs; never overwritten)")
    q.add_argument("--t-end", type=float, default=2000.0,
                   help="simulated time of each --run pair (default 2000)")
    q.add_argument("--d-max", type=float, default=36.0, help="largest d (default 36)")
    q.add_argument("--json", action="store_true", help="print the numbers as one JSON object "
                   "(complex numbers as {re, im})")
    q.set_defaults(func=_cmd_oscillon_pairs)
