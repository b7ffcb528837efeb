"""Command line: ``fem-granular run|resume|theory|...``; each command is a thin layer
over a documented function.

Exit codes: 0 success; 1 nothing found or not converged (``oscillon``: no oscillon at
these parameters) or a study with failed runs; 2 bad input (a one-paragraph message, no
traceback); 3 blow-up (last good state and a checkpoint kept); 4 an I/O error while
writing (a full disk, a file-size limit, a read-only file system: ``status.json`` says
``io-error``, the newest checkpoint is whole, ``fem-granular resume`` continues once the
fault is gone); 130 stopped by SIGINT (Ctrl-C) and 143 by SIGTERM (a final frame and
checkpoint written: ``fem-granular resume`` continues).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import __version__
from .errors import InputError

if TYPE_CHECKING:
    from types import ModuleType

    from .case import Case
    from .destination import Destination
    from .model import ModelParams
    from .simulation import Run

EXIT_INPUT, EXIT_BLOWUP, EXIT_IO = 2, 3, 4
EXIT_STOPPED = {"interrupted": 130, "terminated": 143}
#: Where ``phase-diagram``, ``oscillon`` and ``oscillon-branch`` put their figures by default.
FIGURES = Path("figures")
DESCRIPTION = "Finite elements for the Tsimring-Aranson model of vibrated granular layers."
EPILOG = """examples:
  fem-granular cases --copy oscillon_disk           copy a shipped case into ./cases/
  fem-granular run cases/oscillon_disk.toml         run it into runs/oscillon_disk/
  fem-granular run cases/oscillon_disk.toml --set model.gamma=1.805 -o runs/g1805
  fem-granular theory runs/oscillon_disk --json     k_c, gamma_c, epsilon of a run
  fem-granular render runs/oscillon_disk            last frame, into RUN/images/
  fem-granular movie runs/oscillon_disk --frames 0:20:2
  fem-granular oscillon                             Fig. 2, into figures/fig2.png

exit codes: 0 done, 1 not found / not converged or a study with failed runs, 2 bad input,
3 blow-up, 4 I/O error while writing, 130 SIGINT (Ctrl-C), 143 SIGTERM.
'fem-granular COMMAND --help' lists the options of one command."""
_SET_KEY = re.compile(r"([A-Za-z0-9_-]+)\.([A-Za-z0-9_-]+)")
#: A --set VALUE that is not TOML but is taken as a string (a word, a scheme, a path): it
#: starts with a letter, '_', '/' or '~' (not like a number) and has no spaces, quotes,
#: brackets, braces, commas, '=' or '#'.
_BARE_WORD = re.compile(r"[A-Za-z_/~][^\s\"'\[\]{},=#]*")


def _count(n: int, noun: str) -> str:
    """``n`` with ``noun`` in the right number: ``"1 frame"``, ``"2 frames"``."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _overrides(items: list[str]) -> dict[str, dict[str, Any]]:
    """The ``--set SECTION.KEY=VALUE`` options as :func:`~fem_granular.case.with_overrides`
    keywords. VALUE is one TOML value (``1.81``, ``'"noise"'``, ``[1, 2]``, ``{h = 0.2}``)
    or a bare word, which is a string (``noise``: the same as ``'"noise"'``); a later
    ``--set`` of the same key wins.

    Raises
    ------
    InputError
        An option that is not SECTION.KEY=VALUE, or a VALUE that is not a TOML value.
    """
    from .validation import parse_toml

    sections: dict[str, dict[str, Any]] = {}
    for item in items:
        name, equals, text = item.partition("=")
        found = _SET_KEY.fullmatch(name.strip())
        if not equals or found is None:
            raise InputError(f"--set {item}: give SECTION.KEY=VALUE, e.g. --set "
                             "model.gamma=1.81 or --set initial.psi=noise.")
        try:
            data = parse_toml(f"value = {text}", f"--set {item}")
        except InputError:
            # a bare word is a string: initial.psi=noise as initial.psi='"noise"'
            data = {"value": text.strip()} if _BARE_WORD.fullmatch(text.strip()) else {}
        if data.keys() != {"value"}:
            raise InputError(f"--set {item}: {text.strip()!r} is not a TOML value; give a "
                             "number, true/false, a word, a string in double quotes (quote "
                             f"it for the shell: --set {name.strip()}='\"{text.strip()}\"'),"
                             " an array [...] or an inline table {...}.")
        sections.setdefault(found.group(1), {})[found.group(2)] = data["value"]
    return sections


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
    from .model import ModelParams
    from .validation import real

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


def _picture_options(parser: argparse.ArgumentParser, size: int) -> None:
    """``--mesh``, ``--size`` and ``-q`` of ``render`` and ``movie``."""
    parser.add_argument("--mesh", action="store_true", help="draw the mesh edges")
    parser.add_argument("--size", type=int, default=size,
                        help=f"panel size in pixels (default {size})")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def _figure_output(parser: argparse.ArgumentParser, name: str, note: str = "") -> None:
    """``-o/--output`` of a command that draws one of the paper's figures into figures/."""
    parser.add_argument("-o", "--output", help=f"image file, or a folder for {name} "
                        f"({note}default {FIGURES / name}; missing folders are made, an "
                        "earlier figure is replaced)")


def _model_options(parser: argparse.ArgumentParser) -> None:
    """``--gamma`` ... ``--eta`` at the Fig. 2 values, for the radial commands."""
    for name, default in (("gamma", 1.8), ("mu", 0.527), ("b", 2.0), ("omega", 1.0),
                          ("alpha", 1.0), ("eta", 2.78)):
        parser.add_argument(f"--{name}", type=float, default=default,
                            help=f"(default {default:g})")


def _radial_options(parser: argparse.ArgumentParser, order: bool = False,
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


def _case(args: argparse.Namespace, run_folder: bool = False) -> Case:
    """The case named on the command line (with ``run_folder``, a run folder's
    ``case.toml`` too), with its ``--set`` overrides, validated like a case file."""
    from .case import load_case, with_overrides
    from .runfolder import CASE, checked_path

    path = checked_path(args.case, "case file or run folder")
    if run_folder and path.is_dir():
        if not (path / CASE).is_file():
            raise InputError(f"{path}: is a folder without a {CASE}, so not a run folder; "
                             "give a case file or a run folder.")
        path = path / CASE
    case = load_case(path)
    sets = _overrides(args.set or [])
    return with_overrides(case, **sets) if sets else case


def _jsonable(value: Any) -> Any:
    """``value`` with tuples as lists, complex numbers as ``{"re", "im"}``, numpy scalars as
    Python numbers and non-finite floats as None (JSON has no inf or nan)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, complex):
        return {"re": _jsonable(value.real), "im": _jsonable(value.imag)}
    if hasattr(value, "item"):                # a numpy scalar
        return _jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _print_json(data: dict[str, Any]) -> None:
    """``data`` as strict JSON on stdout, the only thing a ``--json`` command prints there."""
    print(json.dumps(_jsonable(data), indent=2, allow_nan=False))


def _figure(output: str | None, default: str) -> Destination:
    """The image file of a figure command, checked before the work: ``output`` if it names a
    file, ``default`` inside ``output`` if that is a folder (it exists, or its name has no
    suffix), else ``figures/default``. Missing folders are made when it is written; an
    earlier figure of that name is replaced."""
    from .destination import destination

    path = FIGURES / default if output is None else Path(output)
    if output is not None and (path.is_dir() or not path.suffix):
        path = path / default
    return destination("-o", path, replace=True, make_folders=True)


def _table(table: str | None) -> Destination | None:
    """The ``--table`` CSV file, checked before the work (its folder must exist; an earlier
    table of that name is replaced)."""
    from .destination import destination

    return None if table is None else destination("--table", table, replace=True)


def _current_folder() -> None:
    """Refuse to start in a current folder that was deleted: every relative path, and the
    absolute form of one, would fail somewhere in the middle of the command."""
    try:
        os.getcwd()
    except FileNotFoundError:
        raise InputError("the current folder no longer exists (it was deleted or moved "
                         "away); change to an existing folder and run the command "
                         "again.") from None


def _report(r: Run) -> int:
    d = r.diagnostics
    print(f"{r.status}: t = {r.state.t:g} after {_count(r.state.step, 'step')} in "
          f"{r.wall_time:.1f} s; {_count(len(r.files), 'frame')} in {r.folder}")
    print(f"max|psi| = {d['max_abs_psi'][-1]:.6g}, rho in [{d['min_rho'][-1]:.4g}, "
          f"{d['max_rho'][-1]:.4g}], mass drift {d['mass_drift'][-1]:.2e}")
    if r.status in EXIT_STOPPED:
        print(f"fem-granular: {r.status} at t = {r.state.t:g}; the last state is saved. "
              f"Continue with: fem-granular resume {r.folder}", file=sys.stderr)
    return EXIT_STOPPED.get(r.status, 0)


def _simulation() -> ModuleType:
    """fem_granular.simulation, imported only when a command raised an error that could be
    one of its run errors: ``--help`` starts without loading gmsh, scipy and scikit-fem."""
    from . import simulation

    return simulation


def _cmd_run(args: argparse.Namespace) -> int:
    from .simulation import run
    from .validation import path_problem

    problem = None if args.output is None else path_problem(args.output, recorded=True)
    if problem is not None:       # case.toml records the folder
        raise InputError(f"-o {args.output!r}: not a usable path: {problem}.")
    return _report(run(_case(args), folder=args.output, overwrite=args.overwrite,
                       progress=not args.quiet, catch_signals=True))


def _cmd_resume(args: argparse.Namespace) -> int:
    from .simulation import resume

    return _report(resume(args.folder, progress=not args.quiet, catch_signals=True))


def _cmd_theory(args: argparse.Namespace) -> int:
    import dataclasses

    from .theory import summary

    case = _case(args, run_folder=True)
    if args.json:
        model = {k: v for k, v in dataclasses.asdict(case.model).items() if k != "given_eta"}
        _print_json({"case": case.source, "model": model | {"eta": case.model.eta},
                     **summary(case.model)})
        return 0
    for key, value in summary(case.model).items():
        print(f"{key:>18}: {value:.6g}" if isinstance(value, float) else f"{key:>18}: {value}")
    return 0


def _cmd_cases(args: argparse.Namespace) -> int:
    from . import examples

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


def _cmd_render(args: argparse.Namespace) -> int:
    from .render import render_frames

    paths = render_frames(args.run, args.field, args.frames, args.output, size=args.size,
                          mesh=args.mesh, progress=not args.quiet)
    print(paths[0] if len(paths) == 1 else f"{_count(len(paths), 'image')}: {paths[0]} ... "
          f"{paths[-1]}")
    return 0


def _cmd_movie(args: argparse.Namespace) -> int:
    from .render import make_movie

    print(make_movie(args.run, args.output, args.field, fps=args.fps, frames=args.frames,
                     size=args.size, mesh=args.mesh, progress=not args.quiet))
    return 0


def _cmd_montage(args: argparse.Namespace) -> int:
    from .render import montage

    # like render and movie: without -o, beside the (first) run, in its images/
    out = args.output or Path(args.runs[0]) / "images" / f"montage_{args.field}.png"
    frame = args.frame.strip()
    if frame not in ("first", "last") and not re.fullmatch(r"-?\d+", frame):
        raise InputError(f"--frames {args.frame!r}: a montage shows one frame of each run; "
                         "give first, last or a frame number N (negative from the end).")
    print(montage(args.runs, out, args.field, frame, size=args.size, mesh=args.mesh).path)
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from .plots import plot_diagnostics

    print(plot_diagnostics(args.run, args.output))
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    from .analysis import analysis_destinations, analyze_run, describe, write_analysis
    from .runfolder import open_run

    open_run(args.run)                                  # a bad run folder is named first,
    analysis_destinations(args.run, args.output)       # then a bad output, before the work
    summary, rows = analyze_run(args.run, args.frame)
    paths = write_analysis(args.run, summary, rows, args.output)
    # the class and each registered measure's phrase
    print(f"t = {summary['t']:g}: {describe(summary)}; {_count(len(rows), 'frame')}")
    print(f"{paths[0]}\n{paths[1]}")
    return 0


class _Stages:
    """Progress of a command made of a few long steps: a line on stderr as each starts
    (``[2/3] what``, with the seconds so far) and the total time at the end; none with -q."""

    def __init__(self, args: argparse.Namespace, total: int) -> None:
        self.quiet, self.total, self.done = args.quiet, total, 0
        self.start = time.perf_counter()

    def _say(self, text: str) -> None:
        if not self.quiet:
            print(f"fem-granular: {text}", file=sys.stderr, flush=True)

    def __call__(self, what: str) -> None:
        self.done += 1
        self._say(f"[{self.done}/{self.total}] {what} "
                  f"({time.perf_counter() - self.start:.0f} s so far)")

    def finish(self) -> None:
        self._say(f"done in {time.perf_counter() - self.start:.0f} s")


def _cmd_phase_diagram(args: argparse.Namespace) -> int:
    from . import amplitude, oscillon

    if not args.kappa > 0:
        raise InputError(f"--kappa {args.kappa:g}: the quintic coefficient of Eq. (A) must be "
                         f"positive: {amplitude.PRINTED:g} as printed (the paper's Fig. 1) or "
                         f"{amplitude.DENSITY:g}, the density's own (docs/model.md).")
    name = "fig1.png" if args.kappa == amplitude.PRINTED else f"fig1_kappa{args.kappa:g}.png"
    output, table = _figure(args.output, name), _table(args.table)
    stage = _Stages(args, 2 if args.no_oscillons else 3)
    stage("the regions of Eq. (A), point by point")
    diagram = amplitude.phase_diagram(mu=args.mu, kappa=args.kappa,
                                      eps_range=(-0.05, args.eps_max))
    dots = []
    if not args.no_oscillons:
        stage("the stable oscillons for the dots (the Fig. 3 branch and its spectra)")
        dots = oscillon.stable_points()
    stage(f"drawing {output.path}")
    output.write_with(lambda p: amplitude.plot_phase_diagram(
        diagram, p, [(d["mu_eta"], d["eps"], d["label"]) for d in dots]))
    if table:
        table.write_with(lambda p: oscillon.write_csv(diagram.table(), p))
    stage.finish()
    for d in dots:
        print(f"stable oscillon ({d['label']}): gamma = {d['gamma']:.5f}, mu eta = "
              f"{d['mu_eta']:.4f}, eps = {d['eps']:.5f}, lambda = {d['lambda']:.2e}")
    print(output.path)
    return 0


def _cmd_oscillon(args: argparse.Namespace) -> int:
    from . import oscillon

    p = model_params(args.gamma, args.mu, args.b, args.omega, args.alpha, args.eta)
    output = _figure(args.output, "fig2.png")
    try:
        sol = oscillon.solve(p, R=args.R, h=args.h, order=args.order, mode=args.mode)
    except oscillon.ConvergenceError as err:
        print(f"fem-granular: no oscillon found: {err}", file=sys.stderr)
        return 1
    tail = oscillon.tail_fit(sol)
    lam = oscillon.stability(sol).largest
    output.write_with(lambda path: oscillon.plot_profile(sol, path, tail))
    if args.json:
        _print_json({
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
    from . import oscillon
    from .oscillon.figures import plot_mode_branch
    from .oscillon.modes import mode_branch, summary

    modes = None if args.modes is None else parse_modes(args.modes)
    if modes is not None and args.convergence:
        raise InputError("--modes and --convergence exclude each other: the convergence "
                         "table has no spectra; run them separately.")
    table = _table(args.table)
    if args.convergence:
        _Stages(args, 1)("the convergence table: 9 branches, R = 40, 60, 80 by h = 0.2, "
                         "0.1, 0.05")
        rows = oscillon.convergence_study(mode=args.mode)
        for row in rows:
            print("  ".join(f"{k} = {v:.10g}" for k, v in row.items()))
        if table:
            table.write_with(lambda p: oscillon.write_csv(rows, p))
        return 0
    output = _figure(args.output, "fig3.png" if modes is None else "fig3_modes.png")
    stage = _Stages(args, 4 if modes is None else 5)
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
    from . import oscillon
    from .oscillon.figures import plot_interaction
    from .oscillon.interaction import PHASES, interaction_law

    p = model_params(args.gamma, args.mu, args.b, args.omega, args.alpha, args.eta)
    output = _figure(args.output, "pairs.png")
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
        from . import pairs

        tracks = [tr for path in data for tr in pairs.read_pairs(path)[1]]
        for tr in tracks:
            d, ddot = pairs.velocity(tr, which="fit")
            measured.append((tr.phase, "2D runs (fitted centres)", d, ddot))
    output.write_with(lambda path: plot_interaction(law, path, measured, (8.0, args.d_max)))
    rest = {ph: [{"d": d, "bound": b, "peak_distance": law.peak_distance(d, ph)}
                 for d, b in law.rest_distances(ph, 8.0, args.d_max)] for ph in PHASES}
    if args.json:
        _print_json({"model": {k: getattr(args, k) for k in ("gamma", "mu", "b", "omega",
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


def parse_pair_runs(items: list[str]) -> list[tuple[str, float]]:
    """``--run`` values ``PHASE:D0[,D0...]`` as (phase, d0) pairs.

    Raises
    ------
    InputError
        A phase other than like or opposite, or a distance that is not a positive number.
    """
    from .oscillon.interaction import PHASES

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


def _pair_runs(items: list[str], write: str | None,
               t_end: float) -> tuple[list[tuple[str, float]], Destination]:
    """The checked ``--run`` pairs and their ``--write`` file, before anything runs: it must
    be a new file in an existing, writable folder."""
    from .destination import destination

    runs = parse_pair_runs(items)
    if write is None:
        raise InputError("--run needs --write FILE.json: the runs' data are kept there.")
    dest = destination("--write", write, replace=False)
    from .pairs import SKIP, WINDOW

    if not (SKIP + WINDOW < t_end < 1e6):
        raise InputError(f"--t-end {t_end:g}: give a simulated time above the transient and "
                         f"one fit window, {SKIP + WINDOW:g} (the velocities are measured "
                         "after them), and below 1e6.")
    return runs, dest


def _run_pairs(runs: list[tuple[str, float]], write: Destination, t_end: float,
               items: list[str]) -> Path:
    """Run ``runs`` (:func:`fem_granular.pairs.measure_pair`) and write them to
    ``write`` (never over a file: one made there meanwhile is kept); return its path."""
    from . import pairs

    tracks = []
    for phase, d0 in runs:
        tracks.append(tr := pairs.measure_pair(d0, phase, t_end=t_end))
        print(f"{phase} pair from d0 = {d0:g}: fitted centres {tr.d_fit[0]:.3f} -> "
              f"{tr.d_fit[-1]:.3f} by t = {tr.t[-1]:g} ({tr.wall_time:.0f} s)"
              + (f", flags {', '.join(tr.flags)}" if tr.flags else ""), flush=True)
    return pairs.write_pairs(write, tracks, command="fem-granular oscillon-pairs --run "
                             + " --run ".join(items))


def _cmd_steady(args: argparse.Namespace) -> int:
    from .steady import steady

    frame = int(args.frame) if re.fullmatch(r"-?\d+", args.frame.strip()) else args.frame
    s = steady(args.source, frame=frame, eigs=args.eigs, tol=args.tol)
    lam = [[float(z.real), float(z.imag)] for z in s.eigenvalues]
    if args.json:
        _print_json({"residual": s.residual, "iterations": s.iterations,
                     "psi_abs_max": s.psi_abs_max, "psi_abs_center": s.psi_abs_center,
                     "mass": s.mass, "eigenvalues": lam})
        return 0
    print(f"steady state: residual {s.residual:.2e} after {s.iterations} Newton steps, "
          f"max|psi| = {s.psi_abs_max:.10f}, |psi| at the centre = {s.psi_abs_center:.10f}, "
          f"mass = {s.mass:.10g}")
    for re_, im in lam:
        print(f"  lambda = {re_:+.6e} {im:+.6e}i")
    return 0


def _cmd_continue(args: argparse.Namespace) -> int:
    from .branch import run_cli

    return run_cli(args.source, args.param, args.to, ds=args.ds, eigs=args.eigs,
                   output=args.output, as_json=args.json)


def _cmd_study(args: argparse.Namespace) -> int:
    from .extras import require

    require("study", "fem-granular study")  # refuse before the meshes and runs
    if not args.no_report:
        require("render", "Drawing a study's montages (fem-granular study without --no-report)")
    from .parallel import run_study
    from .study import load_study

    study = load_study(args.study)
    received: list[int] = []

    def stop(signum: int, _frame: object) -> None:
        received.append(signum)
        raise KeyboardInterrupt

    # SIGTERM (a batch system) stops a study like Ctrl-C; set explicitly, because a
    # background job starts with SIGINT ignored
    before = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        result = run_study(study, scheduler=args.scheduler, n_workers=args.workers,
                           memory_limit=args.memory_limit, worker_folder=args.worker_folder,
                           resume=args.resume, progress=not args.quiet,
                           report=not args.no_report)
    except KeyboardInterrupt:
        terminated = received and received[-1] == signal.SIGTERM
        return EXIT_STOPPED["terminated" if terminated else "interrupted"]
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
    rows = result.rows
    print(f"{len(rows) - len(result.failed)} of {_count(len(rows), 'run')} completed "
          f"({len(result.skipped)} kept from before); table {result.table}")
    for r in result.failed:
        print(f"  {r['run']}: {r.get('status')}: {r.get('error', '')}", file=sys.stderr)
    if result.summary is not None:
        print(f"summary {result.summary}; {_count(len(result.montages), 'montage')} in "
              f"{result.montages[0].parent}")
    return 1 if result.failed else 0


def _verbosity(p: argparse.ArgumentParser) -> None:
    p.add_argument("-v", "--verbose", action="count", default=0,
                   help="log more on stderr: -v for INFO (what run.log gets), -vv for DEBUG")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bar, and only errors on stderr")


#: The logger of a run's progress lines (fem_granular.controller.progress_log).
PROGRESS_LOGGER = "fem_granular.progress"


def _log_handler(args: argparse.Namespace) -> logging.Handler:
    """Log records of ``fem_granular`` on stderr: warnings by default, more with -v, errors
    only with -q. A progress bar shows only on a terminal; where stderr is not one (a
    file, a batch job's log), a run's progress lines show instead, unless -q."""
    verbose = getattr(args, "verbose", 0)
    quiet = getattr(args, "quiet", False)
    level = (logging.ERROR if quiet else
             logging.WARNING if not verbose else logging.INFO if verbose == 1 else logging.DEBUG)
    lines = not quiet and not sys.stderr.isatty()
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("fem-granular: %(levelname)s: %(message)s"))
    handler.setLevel(min(level, logging.INFO) if lines else level)
    if lines:
        handler.addFilter(lambda r: r.levelno >= level or r.name == PROGRESS_LOGGER)
    elif level <= logging.INFO:                     # -v on a terminal: the bar shows it
        handler.addFilter(lambda r: r.name != PROGRESS_LOGGER)
    return handler


def _quiet_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress lines on stderr (one as each step starts)")


def _set_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override one key of the case, e.g. --set model.gamma=1.81 or --set "
                   "initial.psi=noise (VALUE is a TOML value, or a bare word as a string; "
                   "repeatable, the last of a key wins); checked like the case file")


def parser() -> argparse.ArgumentParser:
    """The argument parser of ``fem-granular``."""
    p = argparse.ArgumentParser(prog="fem-granular", description=DESCRIPTION, epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a case file, writing VTU/PVD frames and diagnostics")
    r.add_argument("case", help="TOML case file")
    r.add_argument("-o", "--output", help="run folder (default: [output] folder)")
    r.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    _set_option(r)
    _verbosity(r)
    r.set_defaults(func=_cmd_run)
    c = sub.add_parser("resume", help="continue an interrupted run from its last checkpoint")
    c.add_argument("folder", help="run folder")
    _verbosity(c)
    c.set_defaults(func=_cmd_resume)
    t = sub.add_parser("theory", help="print the linear theory (k_c, gamma_c, epsilon) of a "
                       "case or a run")
    t.add_argument("case", help="TOML case file, or a run folder (its case.toml)")
    _set_option(t)
    t.add_argument("--json", action="store_true", help="print one JSON object instead")
    t.set_defaults(func=_cmd_theory)
    e = sub.add_parser("cases", help="list the shipped cases and studies, or copy one (with "
                       "the meshes it uses) to run or edit")
    e.add_argument("--copy", metavar="NAME", help="copy the case or study NAME (or 'all') "
                   "into DEST/cases/, its meshes into DEST/meshes/")
    e.add_argument("dest", nargs="?", help="folder to copy into (default: the current one)")
    e.set_defaults(func=_cmd_cases)
    # further commands register here, one block each
    z = sub.add_parser("analyze", help="oscillons, structure factor and pattern class of a "
                       "run's frames (analysis.json, analysis.csv)")
    z.add_argument("run", help="run folder")
    z.add_argument("--frame", default="all", help="all (default), last, first or a frame "
                   "number N; the JSON describes the last one analysed, the CSV has a row each")
    z.add_argument("-o", "--output", help="JSON file (default RUN/analysis.json) in an "
                   "existing folder; the CSV goes beside it with the suffix .csv (earlier "
                   "ones are replaced)")
    z.set_defaults(func=_cmd_analyze)
    a = sub.add_parser("phase-diagram", help="Fig. 1: rolls and squares from Eq. (A), with "
                       "stable oscillons")
    _figure_output(a, "fig1.png")
    a.add_argument("--table", help="also write the region of every grid point as CSV (in an "
                   "existing folder; an earlier table is replaced)")
    a.add_argument("--mu", type=float, default=0.527, help="fixed mu; eta varies (default 0.527)")
    a.add_argument("--no-oscillons", action="store_true", help="skip the oscillon dots")
    a.add_argument("--kappa", type=float, default=2.0, help="quintic coefficient of Eq. (A), "
                   "-d(XY + kappa Y^2): 2 as printed (default, the paper's Fig. 1; figure "
                   "fig1.png) or 0.5, the density's own (docs/model.md; fig1_kappa0.5.png)")
    a.add_argument("--eps-max", type=float, default=0.06, help="top of the epsilon axis "
                   "(default 0.06; the kappa = 0.5 bistable band lies at 0.10-0.17)")
    _quiet_option(a)
    a.set_defaults(func=_cmd_phase_diagram)
    o = sub.add_parser("oscillon", help="Fig. 2: the stationary axisymmetric oscillon")
    _model_options(o)
    _radial_options(o, order=True)
    _figure_output(o, "fig2.png")
    o.add_argument("--json", action="store_true", help="print the numbers as one JSON object "
                   "(complex numbers as {re, im})")
    o.set_defaults(func=_cmd_oscillon)
    b = sub.add_parser("oscillon-branch", help="Fig. 3: the oscillon branch for eta = 5/gamma, "
                       "its stability and folds")
    _figure_output(b, "fig3.png", "with --modes fig3_modes.png; ")
    b.add_argument("--table", help="also write the branch (or the convergence table) as CSV "
                   "(in an existing folder; an earlier table is replaced)")
    _radial_options(b)
    b.add_argument("--convergence", action="store_true",
                   help="instead: |psi(0)|, m and the folds for R = 40, 60, 80, h = 0.2, 0.1, "
                   "0.05")
    b.add_argument("--modes", help="instead of Fig. 3: the largest Re lambda of each azimuthal "
                   "mode cos(m theta) along the branch, e.g. 0-6, 2 or 0,2,3 (-o the plot, "
                   "--table one row per branch point)")
    _quiet_option(b)
    b.set_defaults(func=_cmd_oscillon_branch)
    q = sub.add_parser("oscillon-pairs", help="the interaction law of two oscillons: ddot "
                       "against d from the tail, its bound distances, and 2D data")
    _model_options(q)
    _radial_options(q, mode=False)
    _figure_output(q, "pairs.png")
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
    fields = "re_psi, im_psi, abs_psi or rho"
    g = sub.add_parser("render", help="render frames of a run folder to PNG images")
    g.add_argument("run", help="run folder")
    g.add_argument("--field", default="re_psi", help=f"{fields} (default re_psi)")
    g.add_argument("--frames", default="last", help="all, first, last (default), a frame "
                   "number N (-1 = last) or A:B[:STEP] (frames A to B-1, every STEP-th)")
    g.add_argument("-o", "--output", help="image file, or folder for several frames "
                   "(default RUN/images/FIELD_NNNNNN.png)")
    _picture_options(g, 800)
    g.set_defaults(func=_cmd_render)
    m = sub.add_parser("movie", help="make an MP4 or GIF movie of a run's frames")
    m.add_argument("run", help="run folder")
    m.add_argument("--field", default="re_psi", help=f"{fields} (default re_psi)")
    m.add_argument("-o", "--output", help="movie file, .mp4 or .gif "
                   "(default RUN/images/FIELD.mp4)")
    m.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10)")
    m.add_argument("--frames", default="all", help="all (default), A:B[:STEP] (frames A to "
                   "B-1, every STEP-th, as a Python slice: 0:20:2, ::5, 10:) or a frame number")
    _picture_options(m, 600)
    m.set_defaults(func=_cmd_movie)
    n = sub.add_parser("montage", help="several runs side by side on one colour scale")
    n.add_argument("runs", nargs="+", help="run folders")
    n.add_argument("-o", "--output", help="image file (.png; default "
                   "RUN_A/images/montage_FIELD.png, beside the first run)")
    n.add_argument("--field", default="re_psi", help=f"{fields} (default re_psi)")
    n.add_argument("--frames", "--frame", dest="frame", default="last",
                   help="the one frame of each run shown: first, last (default) or a frame "
                   "number (--frame is the same)")
    n.add_argument("--mesh", action="store_true", help="draw the mesh edges")
    n.add_argument("--size", type=int, default=500, help="largest panel's size (default 500)")
    n.set_defaults(func=_cmd_montage)
    d = sub.add_parser("plot", help="plot a run's diagnostics over time")
    d.add_argument("run", help="run folder")
    d.add_argument("-o", "--output", help="image file (default RUN/images/diagnostics.png)")
    d.set_defaults(func=_cmd_plot)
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
    y.set_defaults(func=_cmd_steady)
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
    s = sub.add_parser("study", help="run a study (containers x parameters) in parallel on "
                       "Dask, with a results table, montages and a summary plot")
    s.add_argument("study", help="TOML study file")
    s.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. "
                   "tcp://HOST:8786 (default: a LocalCluster on this machine)")
    s.add_argument("--workers", type=int, help="LocalCluster workers (default: the cores "
                   "this process may use)")
    s.add_argument("--memory-limit", help="memory of each LocalCluster worker, e.g. 4GB "
                   "(default: the machine's memory shared equally)")
    s.add_argument("--worker-folder", help="the study folder as the workers see it, if the "
                   "shared file system is mounted elsewhere there (with --scheduler)")
    s.add_argument("--resume", action="store_true", help="finish an interrupted study: keep "
                   "the completed runs, run the rest")
    s.add_argument("--no-report", action="store_true", help="skip the montages and summary")
    _verbosity(s)
    s.set_defaults(func=_cmd_study)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fem-granular`` console script."""
    args = parser().parse_args(argv)
    # past a file-size limit, a write should fail with EFBIG (an io-error we handle), not
    # kill the process with SIGXFSZ in the middle of a file
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    logger, handler = logging.getLogger("fem_granular"), _log_handler(args)
    logger.addHandler(handler)
    logger.setLevel(min(handler.level, logging.INFO))
    try:
        _current_folder()
        return args.func(args)
    except InputError as err:
        print(f"fem-granular: error: {err}", file=sys.stderr)
        return EXIT_INPUT
    except _simulation().RunBlewUp as err:
        print(f"fem-granular: {err}", file=sys.stderr)
        return EXIT_BLOWUP
    except _simulation().RunIOError as err:
        print(f"fem-granular: I/O error: {err}", file=sys.stderr)
        return EXIT_IO
    except BrokenPipeError:
        # the reader of our output went away (`fem-granular theory ... | head`): end quietly,
        # pointing stdout at /dev/null so that the interpreter's final flush cannot fail
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        logger.removeHandler(handler)


if __name__ == "__main__":
    sys.exit(main())
