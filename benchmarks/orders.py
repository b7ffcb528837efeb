"""Element orders against each other: cost per step and memory at equal unknowns.

Run from the project root::

    python benchmarks/orders.py                          # orders 1-4 at ~2e4 and ~1e5 unknowns
    python benchmarks/orders.py --unknowns 1e4 1e5 1e6 --orders 1 3 --json orders.json

The case is the Fig. 2 oscillon on a disk of radius 20 (SBDF2, dt = 0.5, shift 1, one
Gaussian seed of amplitude 1.5 and width 4, rho in equilibrium), at ``[mesh] order`` p with
the edge length chosen so that the number of unknowns per field (the dofs: about p^2 per
mesh vertex) is the target, h = p sqrt(2 pi R^2 / (sqrt 3 N)). Each (order, size) runs in its
own subprocess, so that the peak memory (``ru_maxrss``) is its own. Printed per run: the
dofs, setup (mesh, assembly, the first factorization), the median of ``--steps`` timed SBDF2
steps after ``--warmup``, that per million unknowns, the entries of the psi and rho factors,
and the peak memory; then the ratio of each order's cost per step per unknown to P1's at the
same size. Single-threaded (``FEM_GRANULAR_THREADS`` unset). The machine, its load and the
date are printed first.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time

R = 20.0


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        return platform.processor() or "unknown CPU"


def _one(order: int, unknowns: float, steps: int, warmup: int) -> dict:
    import numpy as np

    import fem_granular as fg

    h = order * math.sqrt(2 * math.pi * R**2 / (math.sqrt(3) * unknowns))
    case = {
        "model": {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "mu": 0.527,
                  "eta": 2.78},
        "container": {"shape": "disk", "radius": R},
        "mesh": {"h": h, "order": order},
        "initial": {"psi": "gaussians",
                    "bumps": [{"x": 0.0, "y": 0.0, "amplitude": 1.5, "width": 4.0}]},
        "time": {"dt": 0.5, "t_end": 0.5 * (steps + warmup + 2)},
        "output": {"folder": "unused", "save_every": 0.5 * (steps + warmup + 2)},
    }
    t0 = time.perf_counter()
    sim = fg.build(case)
    sim.stepper.prepare()
    setup = time.perf_counter() - t0
    state = sim.state
    for _ in range(warmup + 1):       # the first is the start-up step
        state = sim.stepper.step(state)
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        state = sim.stepper.step(state)
        times.append(time.perf_counter() - t)
    lu_psi, lu_rho = sim.stepper._factors(sim.stepper.scheme.fixed.c0, sim.stepper.dt)
    step = float(np.median(times))
    return {"order": order, "h": h, "dofs": sim.ops.n_nodes, "setup_s": setup,
            "step_s": step, "step_us_per_dof": 1e6 * step / sim.ops.n_nodes,
            "nnz_psi": int(lu_psi.nnz), "nnz_rho": int(lu_rho.nnz),
            "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "max_abs_psi": float(np.abs(state.psi).max())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--orders", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--unknowns", type=float, nargs="+", default=[2e4, 1e5])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--json", help="also write the runs to this file")
    ap.add_argument("--one", nargs=2, type=float, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(_one(int(args.one[0]), args.one[1], args.steps, args.warmup)))
        return
    print(f"# {_cpu()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}, "
          f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC")
    print(f"{'order':>5} {'target':>8} {'dofs':>8} {'h':>6} {'setup s':>8} {'step ms':>8} "
          f"{'us/dof':>7} {'nnz psi':>10} {'nnz rho':>10} {'peak MiB':>9} {'vs P1':>6}")
    runs = []
    for n in args.unknowns:
        base = None
        for p in args.orders:
            out = subprocess.run([sys.executable, __file__, "--one", str(p), str(n),
                                  "--steps", str(args.steps), "--warmup", str(args.warmup)],
                                 capture_output=True, text=True, check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            base = r["step_us_per_dof"] if p == 1 else base
            ratio = f"{r['step_us_per_dof'] / base:6.2f}" if base else "     -"
            print(f"{p:>5} {n:>8.0e} {r['dofs']:>8} {r['h']:>6.3f} {r['setup_s']:>8.2f} "
                  f"{1e3 * r['step_s']:>8.2f} {r['step_us_per_dof']:>7.3f} {r['nnz_psi']:>10} "
                  f"{r['nnz_rho']:>10} {r['peak_mib']:>9.0f} {ratio}", flush=True)
            runs.append(r)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"load": os.getloadavg(), "cpu": _cpu(), "runs": runs}, f, indent=1)


if __name__ == "__main__":
    main()
