"""The noisy-pair ensembles of docs/noise.md ("Does noise unbind like pairs?").

Run from the project root::

    python benchmarks/noise_pairs.py pairs --phase like --sigma 0 0.05 0.08 0.12 \\
        --streams 8 --write like.json
    python benchmarks/noise_pairs.py nucleation --sigma 0.05 0.1 0.15 0.2 --streams 2 \\
        --write nucleation.json

``pairs`` runs :func:`fem_granular.noise_pairs.unbinding_time` for each σ and stream
(one seed, streams 0, 1, ... as a study's runs; σ = 0 is deterministic, so it runs once)
and prints, per σ, the events, the time at risk and the censored exponential rate
(:func:`fem_granular.noise_pairs.rate`); ``nucleation`` runs
:func:`fem_granular.noise_pairs.nucleation_time`. Both write their runs, their settings
and the CPU, load and date to ``--write``, a new JSON file (an existing one is refused
before anything runs). Each run prints a line as it ends, with the load.
"""

from __future__ import annotations

import argparse
import json
import os
import time

from orders import _cpu  # benchmarks/orders.py, beside this script

from fem_granular import noise_pairs as N
from fem_granular.destination import destination
from fem_granular.provenance import utc_now

SEED = 20261224


def _pairs(args: argparse.Namespace) -> dict:
    runs = []
    for sigma in args.sigma:
        for stream in range(args.streams if sigma > 0 else 1):
            r = N.unbinding_time(args.phase, sigma, SEED, stream, t_max=args.t_max,
                                 h=args.h, dt=args.dt, margin=args.margin)
            runs.append(r)
            print(f"{args.phase} sigma={sigma:g} stream={stream}: t={r.time:g} "
                  f"{r.event or 'censored'} d={r.d_last:.3f} floor={r.outside_max:.3f} "
                  f"{r.wall_time:.1f} s load {os.getloadavg()[0]:.2f}", flush=True)
        k, err, events, at_risk = N.rate([r for r in runs if r.sigma == sigma])
        print(f"  sigma={sigma:g}: {events} events, T={at_risk:g}, rate {k:.3g} +- {err:.2g}")
    return {"phase": args.phase, "d_star": N.BOUND[args.phase], "band": N.BAND,
            "runs": [r.to_json() for r in runs]}


def _nucleation(args: argparse.Namespace) -> dict:
    runs = []
    for sigma in args.sigma:
        for stream in range(args.streams):
            t, peak, wall = N.nucleation_time(sigma, SEED + stream, t_max=args.t_max,
                                              h=args.h, dt=args.dt, size=args.size)
            runs.append({"sigma": sigma, "seed": SEED + stream, "time": t, "peak": peak,
                         "wall_time": wall})
            print(f"nucleation sigma={sigma:g} seed {SEED + stream}: t={t:g} "
                  f"peak {peak:.3f} {wall:.1f} s load {os.getloadavg()[0]:.2f}", flush=True)
    return {"size": args.size, "gamma": 1.8, "level": N.BORN_LEVEL, "persist": N.PERSIST,
            "runs": runs}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("kind", choices=("pairs", "nucleation"))
    p.add_argument("--phase", choices=tuple(N.BOUND), default="like")
    p.add_argument("--sigma", type=float, nargs="+", required=True)
    p.add_argument("--streams", type=int, default=8)
    p.add_argument("--t-max", type=float, default=400.0)
    p.add_argument("--h", type=float, default=N.COARSE["h"])
    p.add_argument("--dt", type=float, default=N.COARSE["dt"])
    p.add_argument("--margin", type=float, default=N.COARSE["margin"])
    p.add_argument("--size", type=float, default=60.0)
    p.add_argument("--write", required=True)
    args = p.parse_args()
    dest = destination("--write", args.write, replace=False)
    start = time.perf_counter()
    data = (_pairs if args.kind == "pairs" else _nucleation)(args)
    data.update(settings={k: v for k, v in vars(args).items() if k != "write"},
                seed=SEED, cpu=_cpu(), load=os.getloadavg()[0], written=utc_now(),
                wall_time=time.perf_counter() - start)
    dest.write(json.dumps(data, indent=1) + "\n")


if __name__ == "__main__":
    main()
