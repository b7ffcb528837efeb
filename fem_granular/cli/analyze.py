"""``analyze``: the patterns of a run's frames (:mod:`fem_granular.analysis`)."""

from __future__ import annotations

import argparse

from .common import count


def _cmd_analyze(args: argparse.Namespace) -> int:
    from ..analysis import analysis_destinations, analyze_run, describe, write_analysis
    from ..runfolder import open_run

    open_run(args.run)                                  # a bad run folder is named first,
    analysis_destinations(args.run, args.output)       # then a bad output, before the work
    summary, rows = analyze_run(args.run, args.frame)
    paths = write_analysis(args.run, summary, rows, args.output)
    # the class and each registered measure's phrase
    print(f"t = {summary['t']:g}: {describe(summary)}; {count(len(rows), 'frame')}")
    print(f"{paths[0]}\n{paths[1]}")
    return 0


def add_analyze(sub: argparse._SubParsersAction) -> None:
    """``fem-granular analyze``: its options."""
    z = sub.add_parser("analyze", help="oscillons, structure factor and pattern class of a "
                       "run's frames (analysis.json, analysis.csv)")
    z.add_argument("run", help="run folder")
    z.add_argument("--frame", default="all", help="all (default), last, first or a frame "
                   "number N; the JSON describes the last one analysed, the CSV has a row each")
    z.add_argument("-o", "--output", help="JSON file (default RUN/analysis.json) in an "
                   "existing folder; the CSV goes beside it with the suffix .csv (earlier "
                   "ones are replaced)")
    z.set_defaults(func=_cmd_analyze)
