"""``study``: a study (containers x parameters) on Dask
(:func:`fem_granular.parallel.run_study`), stopped cleanly by Ctrl-C or SIGTERM."""

from __future__ import annotations

import argparse
import signal
import sys

from .common import EXIT_STOPPED, count, verbosity


def _cmd_study(args: argparse.Namespace) -> int:
    from ..extras import require

    require("study", "fem-granular study")  # refuse before the meshes and runs
    if not args.no_report:
        require("render", "Drawing a study's montages (fem-granular study without --no-report)")
    from ..parallel import run_study
    from ..study import load_study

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
    print(f"{len(rows) - len(result.failed)} of {count(len(rows), 'run')} completed "
          f"({len(result.skipped)} kept from before); table {result.table}")
    for r in result.failed:
        print(f"  {r['run']}: {r.get('status')}: {r.get('error', '')}", file=sys.stderr)
    if result.summary is not None:
        print(f"summary {result.summary}; {count(len(result.montages), 'montage')} in "
              f"{result.montages[0].parent}")
    return 1 if result.failed else 0


def add_study(sub: argparse._SubParsersAction) -> None:
    """``fem-granular study``: its options."""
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
    verbosity(s)
    s.set_defaults(func=_cmd_study)
