"""Element orders against each other: cost per step and memory at equal unknowns.

Run from the project root::

    python benchmarks/orders.py                          # orders 1-4 at ~2e4 and ~1e5 unknowns
    python benchmarks/orders.py --unknowns 1e4 1e5 1e6 --orders 1 3 --json orders.json
    python benchmarks/orders.py --unknowns 1e6 --orders 1 2 3 4 --steps 10   # the 10^6 disk

The case is the Fig. 2 oscillon on a disk of radius 20 (SBDF2, dt = 0.5, shift 1, one
Gaussian seed of amplitude 1.5 and width 4, rho in equilibrium), at ``[mesh] order`` p with
the edge length chosen so that the number of unknowns per field (the dofs: about p^2 per
mesh vertex) is the target, h = p sqrt(2 pi R^2 / (sqrt 3 N)). Each (order, size) runs in its
own subprocess, so that the peak memory (``ru_maxrss``) is its own, under an address-space
cap (``--mem-limit``, as ``benchmarks/scaling.py``: a size that does not fit is reported as
a MemoryError instead of waking the kernel's OOM killer on a shared machine). Printed per
run: the dofs, setup (``build``: mesh, assembly, operators, initial state; then the first
factorization), the median of ``--steps`` timed SBDF2 steps after ``--warmup`` (wall and
CPU seconds), that per million unknowns, the entries of the psi and rho factors, and the
peak memory; then the ratio of each order's cost per step per unknown to P1's at the same
size (CPU seconds: the machine is shared). ``--memory`` adds, per run, the peak RSS after
each stage and what the run holds after its steps: each operator matrix and array and an
estimate of the factors (values and row indices), largest first, to find what sets the
peak. Single-threaded (``FEM_GRANULAR_THREADS`` unset). The machine, its load and the date
are printed first.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import time

from scaling import limit_memory, peak_rss_mb

R = 20.0


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        return platform.processor() or "unknown CPU"


def _nbytes(x) -> int:
    """Bytes of the arrays of a numpy array or a scipy sparse matrix (0 for anything else)."""
    arrays = [getattr(x, name, None) for name in ("data", "indices", "indptr", "row", "col")]
    if hasattr(x, "nnz"):
        return sum(a.nbytes for a in arrays if a is not None and hasattr(a, "nbytes"))
    return int(getattr(x, "nbytes", 0)) if hasattr(x, "dtype") else 0


def held_mib(sim) -> dict[str, float]:
    """What a built and stepped simulation holds, MiB per item (arrays shared between items,
    or views of the same memory, counted once, under the first name). The SuperLU factors
    expose no byte count: their entries times a value and a row index (complex psi where
    it applies)."""
    items = [(f"ops.{f.name}", getattr(sim.ops, f.name)) for f in dataclasses.fields(sim.ops)]
    for name in ("mass_rho", "mass_psi"):
        mass = getattr(sim.pde, name)
        mass = getattr(mass, "nodes", mass)     # a PairMass applies the nodes' mass
        items.append((f"pde.{name}", mass.M if hasattr(mass, "M") else mass.m))
    items += [("stepper L_rho", sim.stepper._L_rho),
              ("output mesh points", sim.mesh.points),
              ("output mesh triangles", sim.mesh.triangles)]
    if sim.geometry is not None:
        items += [("geometry nodes", sim.geometry.nodes)]
    seen, out = set(), {}
    for name, x in items:
        parts = [getattr(x, a, None) for a in ("data", "indices", "indptr")] if hasattr(
            x, "nnz") else [x]
        # by address: a matrix made from another may hold views of its arrays
        key = tuple((p.__array_interface__["data"][0], p.nbytes) for p in parts
                    if hasattr(p, "__array_interface__"))
        if key in seen:
            continue
        seen.add(key)
        out[name] = _nbytes(x) / 2**20
    for (c0, dt), (lu_psi, lu_rho) in sim.stepper._lu.items():
        value = 16 if getattr(lu_psi, "w", None) is not None else 8
        out[f"LU psi (c0 {c0:g}, dt {dt:g})"] = lu_psi.nnz * (value + 4) / 2**20
        out[f"LU rho (c0 {c0:g}, dt {dt:g})"] = lu_rho.nnz * 12 / 2**20
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _stage(run: dict, key: str, fn, *args):
    """Call ``fn(*args)``; record its wall and CPU seconds and the peak RSS after it."""
    t, c = time.perf_counter(), time.process_time()
    out = fn(*args)
    run["stages"][key] = {"wall_s": time.perf_counter() - t, "cpu_s": time.process_time() - c,
                          "peak_mib": peak_rss_mb()}
    print(f"    {key}: {run['stages'][key]}", file=sys.stderr, flush=True)
    return out


def _one(order: int, unknowns: float, steps: int, warmup: int, run: dict) -> None:
    """Measure one (order, size), filling ``run`` as it goes (a failure keeps what was done)."""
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
    run.update(order=order, h=h, stages={})
    sim = _stage(run, "build", fg.build, case)
    run["dofs"] = sim.ops.n_nodes
    _stage(run, "factorization", sim.stepper.prepare)
    run["setup_s"] = run["stages"]["build"]["wall_s"] + run["stages"]["factorization"]["wall_s"]
    state = _stage(run, "start-up step", sim.stepper.step, sim.state)
    for _ in range(warmup):
        state = sim.stepper.step(state)
    times, cpu = [], []
    for _ in range(steps):
        t, c = time.perf_counter(), time.process_time()
        state = sim.stepper.step(state)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    lu_psi, lu_rho = sim.stepper._factors(sim.stepper.scheme.fixed.c0, sim.stepper.dt)
    step, step_cpu = float(np.median(times)), float(np.median(cpu))
    run.update(step_s=step, step_cpu_s=step_cpu, step_us_per_dof=1e6 * step / run["dofs"],
               step_cpu_us_per_dof=1e6 * step_cpu / run["dofs"],
               nnz_psi=int(lu_psi.nnz), nnz_rho=int(lu_rho.nnz), peak_mib=peak_rss_mb(),
               max_abs_psi=float(np.abs(state.psi).max()), held_mib=held_mib(sim))


def _run_one(args: argparse.Namespace) -> None:
    """The ``--one`` subprocess: measure, print one JSON line on stdout."""
    run: dict = {"order": int(args.one[0]), "target": args.one[1],
                 "load_start": os.getloadavg()[0]}
    try:
        run["mem_limit_gib"] = limit_memory(args.mem_limit)
        _one(int(args.one[0]), args.one[1], args.steps, args.warmup, run)
    # SuperLU's "malloc fails" is a SystemError or (SUPERLU_MALLOC) a RuntimeError
    except (MemoryError, SystemError, RuntimeError) as exc:
        run["error"] = (f"{type(exc).__name__} after {list(run.get('stages', {}))}: {exc}")
    run["peak_final_mib"] = peak_rss_mb()
    run["load_end"] = os.getloadavg()[0]
    print(json.dumps(run))


def _subprocess(order: int, n: float, args: argparse.Namespace) -> dict:
    """One (order, size) in its own process; a crash is reported, not raised."""
    cmd = [sys.executable, __file__, "--one", str(order), str(n), "--steps", str(args.steps),
           "--warmup", str(args.warmup)]
    if args.mem_limit is not None:
        cmd += ["--mem-limit", repr(args.mem_limit)]
    out = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, check=False)
    lines = out.stdout.strip().splitlines()
    if out.returncode == 0 and lines:
        return json.loads(lines[-1])
    return {"order": order, "target": n, "error": f"subprocess exit status {out.returncode}"}


def _row(r: dict, base: float | None) -> str:
    if "step_s" not in r:
        return f"{r['order']:>5} {r['target']:>8.0e}  FAILED: {r.get('error')}"
    ratio = f"{r['step_cpu_us_per_dof'] / base:6.2f}" if base else "     -"
    return (f"{r['order']:>5} {r['target']:>8.0e} {r['dofs']:>8} {r['h']:>6.3f} "
            f"{r['setup_s']:>8.1f} {1e3 * r['step_s']:>8.1f} {1e3 * r['step_cpu_s']:>8.1f} "
            f"{r['step_cpu_us_per_dof']:>7.3f} {r['nnz_psi']:>10} {r['nnz_rho']:>10} "
            f"{r['peak_mib']:>9.0f} {ratio}")


def _memory(r: dict) -> None:
    """The peak RSS after each stage and the largest items held."""
    if "stages" not in r:
        return
    print("      peak MiB after " + ", ".join(f"{k} {v['peak_mib']:.0f}"
                                             for k, v in r["stages"].items()))
    held = r.get("held_mib", {})
    if held:
        print(f"      held ({sum(held.values()):.0f} MiB counted): " + ", ".join(
            f"{k} {v:.0f}" for k, v in list(held.items())[:8]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--orders", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--unknowns", type=float, nargs="+", default=[2e4, 1e5])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--mem-limit", type=float, default=None, metavar="GiB",
                    help="address-space cap of each subprocess (default: 90%% of the "
                    "available memory; 0: no cap)")
    ap.add_argument("--memory", action="store_true",
                    help="also print the peak RSS per stage and what each run holds")
    ap.add_argument("--json", help="also write the runs to this file")
    ap.add_argument("--one", nargs=2, type=float, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        _run_one(args)
        return
    print(f"# {_cpu()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}, "
          f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC")
    print(f"{'order':>5} {'target':>8} {'dofs':>8} {'h':>6} {'setup s':>8} {'step ms':>8} "
          f"{'cpu ms':>8} {'cpu us/dof':>7} {'nnz psi':>10} {'nnz rho':>10} {'peak MiB':>9} "
          f"{'vs P1':>6}", flush=True)
    runs = []
    for n in args.unknowns:
        base = None
        for p in args.orders:
            r = _subprocess(p, n, args)
            if p == 1 and "step_s" in r:
                base = r["step_cpu_us_per_dof"]
            print(_row(r, base), flush=True)
            if args.memory:
                _memory(r)
            runs.append(r)
            if args.json:      # after every run: a long study keeps what it measured
                with open(args.json, "w") as f:
                    json.dump({"load": os.getloadavg(), "cpu": _cpu(), "runs": runs}, f,
                              indent=1)


if __name__ == "__main__":
    main()
