"""Bound states of oscillons as steady states: the numbers and figures of docs/steady_pairs.md.

    python3 benchmarks/bound_states.py KIND [--cell 0.7] [--margin 20] [--d 12] [-o OUT.json]

KIND is ``opposite`` or ``like`` (a pair at distance ``--d``, centred on the box's axes),
``triangle`` (1 + 3), ``four`` (1 + 4) or ``lattice`` (a checkerboard of ``--n`` by
``--n`` cells of side ``--d`` at the Fig. 4d parameters, walls through the outer
oscillons, the mean density mu: it fills the box). Seeds the radial oscillons (far field
at mu) on the symmetric crossed mesh
(``fem_granular.bound_states``), solves by Newton's method (pseudo-transient start) at the
seed's mass (``--scale S``: the seed's density times S), and writes the state's
numbers, its leading eigenvalues with each eigenvector's overlaps and parities, and the
CPU seconds to OUT.json (refused if it exists); ``--far RHO`` then moves the mass until
the far field is RHO (``bs.at_far_field``, its first step ``--first`` of the mass);
``--scan S1,S2,...`` first follows the fixed-mass family from the relaxed state
through the masses S1, S2, ... times its own (each Newton from the previous one) and
records the far field, d and max|psi| of each; ``--profile NPZ`` also keeps the state
and the eigenvectors for the figures (benchmarks/bound_states_figures.py).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from fem_granular import bound_states as bs
from fem_granular.steady import SteadyStateError, newton

FIG2 = {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527}
FIG4D = {"gamma": 1.84, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.72, "mu": 0.52}


def layout(kind: str, d: float, margin: float, n: int):
    """(model, lx, ly, oscillons, psi signs of the x and y reflections)."""
    if kind in ("opposite", "like"):
        sign = -1 if kind == "opposite" else 1
        osc = [(-d / 2, 0.0, 1), (d / 2, 0.0, sign)]
        return FIG2, d + 2 * margin, 2 * margin, osc, (sign, 1)
    if kind == "triangle":
        osc = [(0.0, 0.0, 1)] + [(d * np.cos(a), d * np.sin(a), -1)
                                 for a in np.pi / 2 + 2 * np.pi / 3 * np.arange(3)]
        return FIG2, 2 * (d + margin), 2 * (d + margin), osc, (1, None)
    if kind == "four":
        osc = [(0.0, 0.0, 1)] + [(d * np.cos(a), d * np.sin(a), -1)
                                 for a in np.pi / 2 * np.arange(4)]
        return FIG2, 2 * (d + margin), 2 * (d + margin), osc, (1, 1)
    if kind == "lattice":
        c = (np.arange(n + 1) - n / 2) * d
        osc = [(x, y, (-1) ** (i + j)) for i, x in enumerate(c) for j, y in enumerate(c)]
        sign = (-1) ** n   # the reflection maps (i, j) to (n - i, j)
        return FIG4D, n * d, n * d, osc, (sign, sign)
    raise SystemExit(f"unknown kind {kind!r}")


def mass_scan(pde, U: np.ndarray, rho: np.ndarray, scales: list[float], near: list) -> list:
    """The fixed-mass family through the masses ``scales`` times that of ``rho``, each by
    Newton's method from the previous state: rows (scale, far field, d, max|psi|, steps)
    for a pair (``near``, its two seeds); it stops at the first failure."""
    mass, rows = float(pde.ops.m @ rho), []
    for s in scales:
        try:
            U, rho, _, its = newton(pde, U, rho, mass0=mass * s, pin=False, max_iter=30)
        except SteadyStateError as err:
            rows.append({"scale": s, "failed": str(err)})
            break
        pk = bs.peaks(pde, U, near)
        rows.append({"scale": s, "far_field": bs.far_field(pde, U, rho),
                     "d": float(pk[1, 0] - pk[0, 0]),
                     "max_abs_psi": float(np.hypot(U[0::2], U[1::2]).max()), "steps": its})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("kind")
    ap.add_argument("--d", type=float, default=12.0)
    ap.add_argument("--cell", type=float, default=0.7)
    ap.add_argument("--margin", type=float, default=20.0)
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--eigs", type=int, default=8)
    ap.add_argument("-o", "--out", type=Path, required=True)
    ap.add_argument("--profile", type=Path)
    ap.add_argument("--tau0", type=float, default=10.0,
                    help="the first pseudo-transient step (large: nearer plain Newton; 0: "
                    "plain damped Newton)")
    ap.add_argument("--seed-gamma", type=float,
                    help="seed the oscillons of this drive (none exist at the lattice's)")
    ap.add_argument("--settle", type=float, default=0.0,
                    help="run the seed for this time before Newton's method")
    ap.add_argument("--scale", type=float, default=1.0,
                    help="the seed's density times this (its mass, which Newton keeps)")
    ap.add_argument("--far", type=float,
                    help="then adjust the mass until the far field is this (bs.at_far_field)")
    ap.add_argument("--first", type=float,
                    help="with --far: the first change of the mass, a fraction of it (its "
                    "sign picks the side of a fold)")
    ap.add_argument("--scan", help="comma-separated mass factors (the fixed-mass family)")
    a = ap.parse_args()
    if a.out.exists():
        raise SystemExit(f"{a.out} exists; give a new file")
    model, lx, ly, osc, signs = layout(a.kind, a.d, a.margin, a.n)
    t0 = time.process_time()
    pde, U0, rho0 = bs.seed(model, lx, ly, [{"x": x, "y": y, "polarity": p} for x, y, p in osc],
                            a.cell, rho_far="mean" if a.kind == "lattice" else None,
                            seed_gamma=a.seed_gamma, settle=a.settle)
    U, rho, res, its = bs.relax(pde, U0, rho0 * a.scale, tau0=a.tau0 or None)
    mass_relaxed = float(pde.ops.m @ rho)
    scan = mass_scan(pde, U, rho, [float(x) for x in a.scan.split(",")],
                     [(x, y) for x, y, _ in osc]) if a.scan else None
    if a.far is not None:
        U, rho, _, more = bs.at_far_field(pde, U, rho, a.far, first=a.first)
        its += more
    t1 = time.process_time()
    lam, V = bs.spectrum(pde, U, rho, a.eigs)
    t2 = time.process_time()
    ov = bs.overlaps(pde, U, rho, V)
    pts = pde.ops.points
    pk = bs.peaks(pde, U, [(x, y) for x, y, _ in osc])
    absu = np.hypot(U[0::2], U[1::2])
    out = {
        "kind": a.kind, "d0": a.d, "cell": a.cell, "margin": a.margin, "n": a.n, "lx": lx,
        "ly": ly, "model": model, "nodes": int(pde.n_nodes), "residual": res,
        "iterations": its, "cpu_newton": t1 - t0, "cpu_eigs": t2 - t1,
        "seed_scale": a.scale, "tau0": a.tau0, "far_target": a.far, "first": a.first,
        "mass_relaxed": mass_relaxed, "scan": scan,
        "seed_gamma": a.seed_gamma, "settle": a.settle,
        "far_field": bs.far_field(pde, U, rho) if (absu < bs.FAR_LEVEL).any() else None,
        "mass": float(pde.ops.m @ rho), "max_abs_psi": float(absu.max()),
        "seeds": [list(o) for o in osc], "peaks": pk.tolist(),
        "peak_amplitudes": [float(absu[np.argmin(np.sum((pts - p) ** 2, axis=1))]) for p in pk],
        "eigenvalues": [[float(v.real), float(v.imag)] for v in lam],
        "overlaps": {k: v.tolist() for k, v in ov.items()},
        "parity": [[bs.parity(pts, V[:, j], ax, s) if s else None
                    for ax, s in enumerate(signs)] for j in range(V.shape[1])],
    }
    if a.kind in ("opposite", "like"):
        out["d"] = float(pk[1, 0] - pk[0, 0])
        out["abs_psi_midpoint"] = float(absu[np.argmin(np.sum(pts ** 2, axis=1))])
    out["symmetry_error"] = [float(np.max(np.abs(
        (s * U[0::2])[bs.mirror(pts, ax)] - U[0::2]))) if s else None
        for ax, s in enumerate(signs)]
    a.out.write_text(json.dumps(out, indent=1))
    print(json.dumps({k: out[k] for k in ("nodes", "residual", "iterations", "cpu_newton",
                                          "cpu_eigs", "far_field", "max_abs_psi")}))
    print("peaks", np.round(pk, 4).tolist(), "d", out.get("d"))
    for j, v in enumerate(lam):
        print(f"{v.real:+.4e} {v.imag:+.2e} " + " ".join(f"{k}={ov[k][j]:.3f}" for k in ov)
              + f" parity={out['parity'][j]}")
    if a.profile:
        np.savez(a.profile.with_suffix(".npz"), points=pts, U=U, rho=rho, V=V, lam=lam, U0=U0)


if __name__ == "__main__":
    main()
