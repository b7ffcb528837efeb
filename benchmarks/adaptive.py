"""Adaptive steps (``[time] tol``) against fixed dt at matched accuracy (issue 12, part 5).

Run from the project root::

    python benchmarks/adaptive.py                      # all three tasks (3.3 min idle)
    python benchmarks/adaptive.py --tasks oscillon     # one of mode, oscillon, worm

For each task it runs SBDF2 at a few fixed dt and adaptively at a few tol, and prints, per
run, the wall and CPU time of the time loop (factorizations included; mesh and assembly
excluded), the steps (adaptive: accepted + rejected, the probe's discarded steps among the
rejected), the LU factorizations and the (c0, dt) levels they were made for, and the error
at the final time against a reference on the same mesh: SBDF4 at a small dt, whose own
error is printed too (from the same run at twice its dt: SBDF4's error falls 16x per
halving, so the reference is about 1/15 of that difference off).

The error is the max-norm of psi at t_end relative to max |psi_ref|. "Matched accuracy"
compares an adaptive run with fixed dt at the SAME error: the fixed runs' wall time,
and CPU time interpolated log-log in error between the two fixed runs that bracket the
adaptive run's error (SBDF2's error is a power of dt, its cost 1/dt: both straight lines
in log-log). On a loaded machine wall time follows the load of the moment; CPU time does
not, so read both.

Tasks
-----
``mode``, ``oscillon``
    The two tasks of ``benchmarks/vs_pypde.py`` (its case builders and structured mesh),
    at 129^2 nodes, shift 1: the seeded eigenmode's growth to t = 100, and the Fig. 2
    oscillon to t = 200 (dt_max 1.6, its fixed-step stability limit).
``worm``
    ``cases/fig4c_worm_long.toml`` (the worm whose dynamics change over the run), coarser
    and shorter by default (h = 1, t = 200; ``--worm-h``, ``--worm-t``: the full h = 0.7,
    t = 3000 takes hours on a loaded 2-core machine; at h = 1.4 the seed's density dip
    drives rho below zero in the first step at any dt). SBDF2 at a fixed dt = 0.25 blows
    up in its first step (the density dip: the case's own comment), so the fixed dts are
    smaller there.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
import vs_pypde  # noqa: E402  (sets one thread for BLAS and the solver, like that benchmark)

import fem_granular as fg  # noqa: E402
from fem_granular.controller import BlowUp, integrate, integrate_adaptive  # noqa: E402

#: Per task: fixed dts (SBDF2), adaptive (dt0, dt_max, tols), reference SBDF4 dt.
SETTINGS = {
    "mode": dict(fixed=[0.25, 0.2, 0.125, 0.1, 0.0625], dt0=0.25, dt_max=4.0,
                 tols=[1e-6, 1e-7, 1e-8], ref_dt=0.1),
    "oscillon": dict(fixed=[1.6, 1.25, 1.0, 0.8, 0.5], dt0=0.4, dt_max=1.6,
                     tols=[1e-1, 1e-2, 1e-3], ref_dt=0.1),
    "worm": dict(fixed=[0.25, 0.125, 0.0625, 0.03125], dt0=0.25, dt_max=2.0,
                 tols=[1e-2, 1e-3, 1e-4], ref_dt=0.03125),
}


def case_of(task: str, dt: float, scheme: str, tol: float | None, args) -> tuple[dict, object]:
    """The case dictionary of a run and the mesh to use (None: mesh the container)."""
    s = SETTINGS[task]
    if task == "worm":
        case = tomllib.loads((HERE.parent / "cases" / "fig4c_worm_long.toml").read_text())
        case["mesh"]["h"] = args.worm_h
        case["time"] = dict(scheme=scheme, dt=dt, t_end=args.worm_t,
                            shift=case["time"]["shift"])
        case["output"]["save_every"] = args.worm_t
        mesh = None
    else:
        n = vs_pypde.N1
        case = vs_pypde.our_case(task, n, dt, vs_pypde.T_END[task], 1.0, None, scheme)
        mesh = vs_pypde.structured_mesh(n)
    if tol is not None:
        case["time"].update(tol=tol, dt_min=dt / 64, dt_max=s["dt_max"])
    return case, mesh


def run(task: str, dt: float, args, scheme: str = "sbdf2", tol: float | None = None) -> dict:
    """One run: its time-loop cost, steps, factorizations and final psi."""
    case, mesh = case_of(task, dt, scheme, tol, args)
    sim = fg.build(case, mesh=mesh)
    t_end = case["time"]["t_end"]
    w0, c0 = time.perf_counter(), time.process_time()
    try:
        if tol is None:
            state, _ = integrate(sim.stepper, sim.state, sim.n_steps)
        else:
            state, _ = integrate_adaptive(sim.stepper, sim.state, t_end, sim.ladder, tol,
                                          align=case["output"]["save_every"])
        psi = state.psi
    except BlowUp as err:
        state, psi = err.state, None
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    ctrl, lad = state.control, sim.ladder
    # what was factorized: (c0, ladder level) of each LU, in order
    factored = [(round(c, 4), lad.level(h)) for c, h in sim.stepper.factored] if lad else []
    return dict(setting=(f"tol={tol:g}" if tol else f"{scheme} dt={dt:g}"), psi=psi, wall=wall,
                cpu=cpu, steps=(ctrl.accepted + ctrl.rejected) if ctrl else state.step,
                rejected=ctrl.rejected if ctrl else 0, lu=sim.stepper.factorizations,
                levels=sorted({k for _, k in factored}), factored=factored,
                nodes=sim.ops.n_nodes, tol=tol, dt=dt)


def error(r: dict, ref: np.ndarray) -> float:
    if r["psi"] is None:
        return math.inf
    return float(np.abs(r["psi"] - ref).max() / np.abs(ref).max())


def matched(err: float, fixed: list[dict], key: str = "wall") -> float | None:
    """Fixed-dt cost ``key`` at error ``err``, log-log between the bracketing fixed runs."""
    pts = sorted((r["err"], r[key]) for r in fixed if math.isfinite(r["err"]))
    for (e1, w1), (e2, w2) in zip(pts, pts[1:], strict=False):
        if e1 <= err <= e2:
            if e1 == e2:
                return min(w1, w2)
            f = math.log(err / e1) / math.log(e2 / e1)
            return math.exp(math.log(w1) + f * math.log(w2 / w1))
    return None


def task_table(task: str, args) -> None:
    s = SETTINGS[task]
    print(f"\n## {task}", flush=True)
    ref = run(task, s["ref_dt"], args, "sbdf4")
    check = run(task, 2 * s["ref_dt"], args, "sbdf4")
    print(f"reference: SBDF4 dt={s['ref_dt']:g} ({ref['nodes']} nodes, {ref['wall']:.1f} s); "
          f"SBDF4 at 2 dt differs by {error(check, ref['psi']):.1e} (reference error about "
          f"1/15 of that)", flush=True)
    fixed = []
    for dt in s["fixed"]:
        r = run(task, dt, args)
        r["err"] = error(r, ref["psi"])
        fixed.append(r)
        print(f"  {r['setting']}: err {r['err']:.2e}, wall {r['wall']:.2f} s", flush=True)
    adaptive = []
    for tol in s["tols"]:
        r = run(task, s["dt0"], args, tol=tol)
        r["err"] = error(r, ref["psi"])
        adaptive.append(r)
        print(f"  {r['setting']}: err {r['err']:.2e}, wall {r['wall']:.2f} s; factorized "
              f"(c0, level of dt0 * 2^level): {r['factored']}", flush=True)
    print(f"\n| {task} | error | wall s | CPU s | steps (rejected) | LU | levels factorized "
          "| fixed dt at this error: wall / CPU s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in fixed + adaptive:
        m = [matched(r["err"], fixed, key) for key in ("wall", "cpu")] if r["tol"] else None
        lv = (f"{min(r['levels'])}..{max(r['levels'])}" if r["levels"] else "-")
        same = ("" if m is None else f"{m[0]:.2f} / {m[1]:.2f}" if m[0] else
                "outside the fixed range")
        print(f"| {r['setting']} | {r['err']:.2e} | {r['wall']:.2f} | {r['cpu']:.2f} | "
              f"{r['steps']} ({r['rejected']}) | {r['lu']} | {lv} | {same} |", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    ap.add_argument("--worm-h", type=float, default=1.0, help="worm mesh size (case: 0.7)")
    ap.add_argument("--worm-t", type=float, default=200.0, help="worm t_end (case: 3000)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    print(f"# adaptive vs fixed dt; load average at start {os.getloadavg()[0]:.1f} "
          f"({os.cpu_count()} cores), one thread", flush=True)
    for task in args.tasks:
        task_table(task, args)
    print(f"\nload average at end {os.getloadavg()[0]:.1f}; total wall "
          f"{(time.perf_counter() - t0) / 60:.1f} min", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
