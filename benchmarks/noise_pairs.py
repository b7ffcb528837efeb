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
before anything runs). Each run prints a line as it ends, with the load. Then::

    python benchmarks/noise_pairs.py merge --data like.json opposite.json nucleation.json \
        --write docs/data/noise_pairs.json
    python benchmarks/noise_pairs.py figure --data docs/data/noise_pairs.json \
        -o docs/img/noise_pairs.png

``merge`` gathers the files into one (:func:`_merge`);
``figure`` draws the fraction of pairs still bound against t for each phase and σ, and
the rate against 1/σ² (an Arrhenius law is a line there).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np
from orders import _cpu  # benchmarks/orders.py, beside this script

from fem_granular import noise_pairs as N
from fem_granular.destination import destination
from fem_granular.provenance import utc_now

SEED = 20261224


def _pairs(args: argparse.Namespace) -> dict:
    runs = []
    for sigma in args.sigma:
        for stream in range(args.first, args.first + (args.streams if sigma > 0 else 1)):
            r = N.unbinding_time(args.phase, sigma, SEED, stream, t_max=args.t_max,
                                 h=args.h, dt=args.dt, margin=args.margin,
                                 band=args.band)
            runs.append(r)
            print(f"{args.phase} sigma={sigma:g} stream={stream}: t={r.time:g} "
                  f"{r.event or 'censored'} d={r.d_last:.3f} floor={r.outside_max:.3f} "
                  f"{r.wall_time:.1f} s load {os.getloadavg()[0]:.2f}", flush=True)
        k, err, events, at_risk = N.rate([r for r in runs if r.sigma == sigma])
        print(f"  sigma={sigma:g}: {events} events, T={at_risk:g}, rate {k:.3g} +- {err:.2g}")
    return {"phase": args.phase, "d_star": N.BOUND[args.phase], "band": args.band,
            "runs": [r.to_json() for r in runs]}


def _nucleation(args: argparse.Namespace) -> dict:
    runs = []
    for sigma in args.sigma:
        for stream in range(args.streams):
            t, peak, wall, status = N.nucleation_time(sigma, SEED + stream, t_max=args.t_max,
                                              h=args.h, dt=args.dt, size=args.size,
                                              level=args.level)
            runs.append({"sigma": sigma, "seed": SEED + stream,
                         "time": None if math.isnan(t) else t, "peak": peak,
                         "status": status,
                         "wall_time": wall})
            print(f"nucleation sigma={sigma:g} seed {SEED + stream}: t={t:g} {status} "
                  f"peak {peak:.3f} {wall:.1f} s load {os.getloadavg()[0]:.2f}", flush=True)
    return {"size": args.size, "gamma": 1.8, "level": args.level, "persist": N.PERSIST,
            "runs": runs}


def _key(block: dict) -> tuple:
    """What makes two files' runs one block: the pair and band, or the nucleation level
    and step."""
    if "phase" in block:
        return block["phase"], block["band"]
    return block["level"], block["settings"]["dt"]


def _merge(files: list[str]) -> dict:
    """The runs of ``files``: ``pairs``, one block per (phase, band), and ``nucleation``,
    one block per (level, dt); the runs of later files with the same key join the first's,
    their settings, CPU, load and date under ``more``."""
    out: dict = {"pairs": [], "nucleation": []}
    for name in files:
        with open(name) as fh:
            data = json.load(fh)
        kind = "pairs" if "phase" in data else "nucleation"
        same = [b for b in out[kind] if _key(b) == _key(data)]
        if same:
            same[0]["runs"] += data["runs"]
            same[0].setdefault("more", []).append(
                {k: data[k] for k in ("settings", "cpu", "load", "written", "wall_time")})
        else:
            out[kind].append(data)
    return out


def _survival(runs: list[dict], t_max: float) -> tuple[np.ndarray, np.ndarray]:
    """The fraction of ``runs`` not yet unbound, as the points of a step function from 0
    to ``t_max`` (a run is either an event or censored at ``t_max``)."""
    times = np.sort([r["time"] for r in runs if not r["censored"]])
    t = np.concatenate([[0.0], times, [t_max]])
    return t, 1.0 - np.concatenate([[0], np.arange(1, len(times) + 1), [len(times)]]) / len(runs)


def _figure(data: dict, out: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    main = sorted((b for b in data["pairs"] if b["band"] == N.BAND), key=lambda b: b["phase"])
    for ax, block in zip(axes[:2], main, strict=False):
        t_max = block["settings"]["t_max"]
        for sigma in sorted({r["sigma"] for r in block["runs"]}):
            runs = [r for r in block["runs"] if r["sigma"] == sigma]
            t, frac = _survival(runs, t_max)
            ax.step(t, frac, where="post", label=f"σ = {sigma:g} ({len(runs)} runs)")
        ax.set(xlabel="t", ylabel="fraction still bound", ylim=(-0.03, 1.05),
               title=f"{block['phase']} pair from d* = {block['d_star']:g}, "
                     f"band ±{block['band']:.0%}")
        ax.legend(fontsize=8)
    ax = axes[2]
    for block in data["pairs"]:
        pts, bounds = [], []
        for sigma in sorted({r["sigma"] for r in block["runs"]} - {0.0}):
            k, err, events, _ = N.rate([N.Unbinding(**r) for r in block["runs"]
                                        if r["sigma"] == sigma])
            (pts if events else bounds).append((1 / sigma**2, k, err))
        label = f"{block['phase']}, band ±{block['band']:.0%}"
        if pts:
            x, k, err = np.array(pts).T
            line = ax.errorbar(x, k, yerr=np.minimum(err, 0.95 * k), marker="o",
                               capsize=3, label=label)[0]
        for x, _, bound in bounds:      # no event: the 95 % upper bound
            ax.plot(x, bound, marker="v", ls="none", color=line.get_color() if pts else None,
                    label=None if pts else f"{label} (no event: 95 % bound)")
    for block in data["nucleation"]:
        born = sorted(r["sigma"] for r in block["runs"] if r["time"] is not None)
        if born:        # the weakest noise at which the flat state passed the test
            ax.axvline(1 / born[0]**2, color="grey", ls=":")
            ax.text(1 / born[0]**2, ax.get_ylim()[0],
                    f" flat state: |ψ̄| > {block['level']:g} for {block['persist']:g}",
                    rotation=90, va="bottom", fontsize=7, color="grey")
    ax.set(yscale="log", xlabel="1/σ²", ylabel="unbinding rate (events / time at risk)",
           title="rate against 1/σ² (±rate/√events)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("kind", choices=("pairs", "nucleation", "merge", "figure"))
    p.add_argument("--data", nargs="+", default=[])
    p.add_argument("-o", "--output", default="noise_pairs.png")
    p.add_argument("--phase", choices=tuple(N.BOUND), default="like")
    p.add_argument("--sigma", type=float, nargs="+", default=[])
    p.add_argument("--streams", type=int, default=8)
    p.add_argument("--first", type=int, default=0, help="the first stream")
    p.add_argument("--band", type=float, default=N.BAND)
    p.add_argument("--t-max", type=float, default=400.0)
    p.add_argument("--h", type=float, default=N.COARSE["h"])
    p.add_argument("--dt", type=float, default=N.COARSE["dt"])
    p.add_argument("--margin", type=float, default=N.COARSE["margin"])
    p.add_argument("--size", type=float, default=60.0)
    p.add_argument("--level", type=float, default=N.BORN_LEVEL,
                   help="nucleation: the smoothed |psi| that must persist")
    p.add_argument("--write")
    args = p.parse_args()
    if args.kind == "figure":
        with open(args.data[0]) as fh:
            _figure(json.load(fh), args.output)
        return
    if args.kind == "merge":
        destination("--write", args.write, replace=False).write(
            json.dumps(_merge(args.data), indent=1) + "\n")
        return
    dest = destination("--write", args.write, replace=False)
    start = time.perf_counter()
    data = (_pairs if args.kind == "pairs" else _nucleation)(args)
    data.update(settings={k: v for k, v in vars(args).items()
                          if k not in ("write", "data", "output")},
                seed=SEED, cpu=_cpu(), load=os.getloadavg()[0], written=utc_now(),
                wall_time=time.perf_counter() - start)
    dest.write(json.dumps(data, indent=1) + "\n")


if __name__ == "__main__":
    main()
