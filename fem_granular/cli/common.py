"""What the commands share: the exit status of a stopped run, the ``--set`` overrides and
the case they make, ``--json`` output, the checked figure and table files, the progress
lines of a long command, and the options several commands take."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import InputError

if TYPE_CHECKING:
    from ..case import Case
    from ..destination import Destination


#: The exit status of a run or study stopped by SIGINT (Ctrl-C) or SIGTERM.
EXIT_STOPPED = {"interrupted": 130, "terminated": 143}
#: Where ``phase-diagram``, ``oscillon`` and ``oscillon-branch`` put their figures by default.
FIGURES = Path("figures")
_SET_KEY = re.compile(r"([A-Za-z0-9_-]+)\.([A-Za-z0-9_-]+)")
#: A --set VALUE that is not TOML but is taken as a string (a word, a scheme, a path): it
#: starts with a letter, '_', '/' or '~' (not like a number) and has no spaces, quotes,
#: brackets, braces, commas, '=' or '#'.
_BARE_WORD = re.compile(r"[A-Za-z_/~][^\s\"'\[\]{},=#]*")


def count(n: int, noun: str) -> str:
    """``n`` with ``noun`` in the right number: ``"1 frame"``, ``"2 frames"``."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def overrides(items: list[str]) -> dict[str, dict[str, Any]]:
    """The ``--set SECTION.KEY=VALUE`` options as :func:`~fem_granular.case.with_overrides`
    keywords. VALUE is one TOML value (``1.81``, ``'"noise"'``, ``[1, 2]``, ``{h = 0.2}``)
    or a bare word, which is a string (``noise``: the same as ``'"noise"'``); a later
    ``--set`` of the same key wins.

    Raises
    ------
    InputError
        An option that is not SECTION.KEY=VALUE, or a VALUE that is not a TOML value.
    """
    from ..validation import parse_toml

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


def case_from(args: argparse.Namespace, run_folder: bool = False) -> Case:
    """The case named on the command line (with ``run_folder``, a run folder's
    ``case.toml`` too), with its ``--set`` overrides, validated like a case file."""
    from ..case import load_case, with_overrides
    from ..runfolder import CASE, checked_path

    path = checked_path(args.case, "case file or run folder")
    if run_folder and path.is_dir():
        if not (path / CASE).is_file():
            raise InputError(f"{path}: is a folder without a {CASE}, so not a run folder; "
                             "give a case file or a run folder.")
        path = path / CASE
    case = load_case(path)
    sets = overrides(args.set or [])
    return with_overrides(case, **sets) if sets else case


def jsonable(value: Any) -> Any:
    """``value`` with tuples as lists, complex numbers as ``{"re", "im"}``, numpy scalars as
    Python numbers and non-finite floats as None (JSON has no inf or nan)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, complex):
        return {"re": jsonable(value.real), "im": jsonable(value.imag)}
    if hasattr(value, "item"):                # a numpy scalar
        return jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def print_json(data: dict[str, Any]) -> None:
    """``data`` as strict JSON on stdout, the only thing a ``--json`` command prints there."""
    print(json.dumps(jsonable(data), indent=2, allow_nan=False))


def figure_file(output: str | None, default: str) -> Destination:
    """The image file of a figure command, checked before the work: ``output`` if it names a
    file, ``default`` inside ``output`` if that is a folder (it exists, or its name has no
    suffix), else ``figures/default``. Missing folders are made when it is written; an
    earlier figure of that name is replaced."""
    from ..destination import destination

    path = FIGURES / default if output is None else Path(output)
    if output is not None and (path.is_dir() or not path.suffix):
        path = path / default
    return destination("-o", path, replace=True, make_folders=True)


def table_file(table: str | None) -> Destination | None:
    """The ``--table`` CSV file, checked before the work (its folder must exist; an earlier
    table of that name is replaced)."""
    from ..destination import destination

    return None if table is None else destination("--table", table, replace=True)


class Stages:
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


def figure_output(parser: argparse.ArgumentParser, name: str, note: str = "") -> None:
    """``-o/--output`` of a command that draws one of the paper's figures into figures/."""
    parser.add_argument("-o", "--output", help=f"image file, or a folder for {name} "
                        f"({note}default {FIGURES / name}; missing folders are made, an "
                        "earlier figure is replaced)")


def verbosity(p: argparse.ArgumentParser) -> None:
    """``-v`` and ``-q`` of the commands that run (:func:`fem_granular.cli._log_handler`)."""
    p.add_argument("-v", "--verbose", action="count", default=0,
                   help="log more on stderr: -v for INFO (what run.log gets), -vv for DEBUG")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bar, and only errors on stderr")


def quiet_option(p: argparse.ArgumentParser) -> None:
    """``-q`` of the commands that report their stages (:class:`Stages`)."""
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress lines on stderr (one as each step starts)")


def set_option(p: argparse.ArgumentParser) -> None:
    """``--set SECTION.KEY=VALUE`` of the commands that read a case (:func:`overrides`)."""
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override one key of the case, e.g. --set model.gamma=1.81 or --set "
                   "initial.psi=noise (VALUE is a TOML value, or a bare word as a string; "
                   "repeatable, the last of a key wins); checked like the case file")
