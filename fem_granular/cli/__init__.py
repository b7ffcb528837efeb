"""Command line: ``fem-granular run|resume|theory|...``; each command is a thin layer
over a documented function. This module assembles the parser and runs a command; the
commands live by group: :mod:`.runs` (run, resume, cases), :mod:`.theory` (theory,
phase-diagram), :mod:`.oscillons` (oscillon, oscillon-branch, oscillon-pairs),
:mod:`.analyze`, :mod:`.pictures` (render, movie, montage, plot), :mod:`.steady` (steady,
continue) and :mod:`.studies` (study), what they share in :mod:`.common`. Each imports the
solver only inside its command, so that ``--help`` starts without it.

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
import logging
import os
import signal
import sys
from typing import TYPE_CHECKING

from .. import __version__
from ..errors import InputError
from . import analyze, oscillons, pictures, runs, steady, studies, theory
from .common import EXIT_STOPPED, FIGURES
from .oscillons import MAX_MODE, model_params, parse_modes, parse_pair_runs

if TYPE_CHECKING:
    from types import ModuleType

__all__ = ["DESCRIPTION", "EPILOG", "EXIT_BLOWUP", "EXIT_INPUT", "EXIT_IO", "EXIT_STOPPED",
           "FIGURES", "MAX_MODE", "PROGRESS_LOGGER", "main", "model_params", "parse_modes",
           "parse_pair_runs", "parser"]

EXIT_INPUT, EXIT_BLOWUP, EXIT_IO = 2, 3, 4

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


#: Each command's parser, in the order --help lists them.
COMMANDS = (
    runs.add_run,
    runs.add_resume,
    theory.add_theory,
    runs.add_cases,
    analyze.add_analyze,
    theory.add_phase_diagram,
    oscillons.add_oscillon,
    oscillons.add_oscillon_branch,
    oscillons.add_oscillon_pairs,
    pictures.add_render,
    pictures.add_movie,
    pictures.add_montage,
    pictures.add_plot,
    steady.add_steady,
    steady.add_continue,
    studies.add_study,
)


def _current_folder() -> None:
    """Refuse to start in a current folder that was deleted: every relative path, and the
    absolute form of one, would fail somewhere in the middle of the command."""
    try:
        os.getcwd()
    except FileNotFoundError:
        raise InputError("the current folder no longer exists (it was deleted or moved "
                         "away); change to an existing folder and run the command "
                         "again.") from None


def _simulation() -> ModuleType:
    """fem_granular.simulation, imported only when a command raised an error that could be
    one of its run errors: ``--help`` starts without loading gmsh, scipy and scikit-fem."""
    from .. import simulation

    return simulation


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


def parser() -> argparse.ArgumentParser:
    """The argument parser of ``fem-granular``."""
    p = argparse.ArgumentParser(prog="fem-granular", description=DESCRIPTION, epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for add in COMMANDS:
        add(sub)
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
