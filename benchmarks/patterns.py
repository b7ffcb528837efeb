"""Rolls and squares continued over ε on the mesh, their spectra, and the figure of
``docs/steady_patterns.md``.

Each branch: Newton from the Eq. (A) seed (κ = 1/2 amplitude) at the first ε, continued in
γ (``fem_granular.patterns.continue_pattern``, no eigenvalues during the walk), then at
every point the 6 leading eigenvalues and the Neumann cosines that carry the leading
eigenvectors (``fem_granular.steady.eigenvalues`` with ``vectors``, ``mode_content``).
Results go into ``docs/data/patterns_PLAN.json`` (one entry per branch label); ``figure`` draws
``docs/img/patterns_amplitude.png`` from it.

    python benchmarks/patterns.py cell            # half-wavelength cells, h = 0.5 and 0.25
    python benchmarks/patterns.py box_rolls_2.78  # 2 x 2 wavelengths, h = 1 (also
                                                  # box_squares_2.78, box_rolls_1.5, ...)
    python benchmarks/patterns.py sample_squares_2.78 sample_rolls_2.78   # 2 x 2, sampled
    python benchmarks/patterns.py check_squares_onset check_squares_025 check_rolls_0145
    python benchmarks/patterns.py figure tables   # the figure; the page's tables (Markdown)
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from fem_granular import patterns as pt
from fem_granular.branch import at_parameter
from fem_granular.steady import eigenvalues

DATA = Path(__file__).resolve().parents[1] / "docs" / "data"
FIGURE = Path(__file__).resolve().parents[1] / "docs" / "img" / "patterns_amplitude.png"
#: (label, kind, eta, cells in half-wavelengths, h, eps from, eps to, ds)
PLANS = {
    "cell": [(f"cell_{k}_{eta}_h{h}", k, eta, (1, 1), h, 0.0005, 0.30, 0.05)
             for k in pt.KINDS for eta in (2.78, 1.5) for h in (0.5, 0.35)],
    **{f"box_{k}_{eta}": [(f"box4_{k}_{eta}_h1.0", k, eta, (4, 4), 1.0, 0.004, 0.30, 0.2)]
       for k in pt.KINDS for eta in (2.78, 1.5)},
    "sample_rolls_2.78": [("box4s_rolls_2.78_h1.0", "rolls", 2.78, (4, 4), 1.0,
                           (0.02, 0.05, 0.1, 0.145, 0.2, 0.3))],
    "sample_squares_2.78": [("box4s_squares_2.78_h1.0", "squares", 2.78, (4, 4), 1.0,
                             (0.002, 0.02, 0.05, 0.1, 0.145, 0.18, 0.2, 0.25))],
    # the box's closest calls at a second h
    "check_squares_onset": [("box4s_squares_2.78_h0.7a", "squares", 2.78, (4, 4), 0.7,
                             (0.002,))],
    "check_squares_025": [("box4s_squares_2.78_h0.7b", "squares", 2.78, (4, 4), 0.7,
                           (0.25,))],
    "check_rolls_0145": [("box4s_rolls_2.78_h0.7", "rolls", 2.78, (4, 4), 0.7, (0.145,))],
    # 3 x 3 wavelengths: the edges of the cell (rolls 0.1315, squares 0.0304 and 0.26)
    # sampled, and refined where the samples bracket one
    "sample3_rolls_2.78": [("box6s_rolls_2.78_h1.0", "rolls", 2.78, (6, 6), 1.0,
                            (0.1, 0.12, 0.13, 0.14, 0.145, 0.2, 0.3))],
    "sample3_squares_2.78": [("box6s_squares_2.78_h1.0", "squares", 2.78, (6, 6), 1.0,
                              (0.03, 0.04, 0.25, 0.27))],
}


def _spectrum(row: dict, pde, U: np.ndarray, rho: np.ndarray, cells: tuple[int, int]) -> None:
    """Add the 6 leading eigenvalues, their modes and parities and the state's content."""
    lam, V = eigenvalues(pde, U, rho, 6, vectors=True)
    row["lambda_re"] = [float(x) for x in lam.real]
    row["lambda_im"] = [float(x) for x in lam.imag]
    row["modes"] = [pt.mode_content(pde, V[:, j], cells) for j in range(3)]
    row["parity"] = [pt.swap_parity(pde, V[:, j]) for j in range(6)]
    row["leading"] = float(lam[0].real)
    row["state"] = pt.mode_content(pde, U, cells, 4)
    print(f"  {row['eps']:.4f} A = {row['A']:.4f} lambda = {lam[0].real:+.5f}", flush=True)


def sample_data(kind: str, eta: float, cells: tuple[int, int], h: float,
                eps_list: tuple[float, ...]) -> dict:
    """Newton from the seed and the spectrum at each ε of ``eps_list`` (no continuation:
    in a box of whole cells on the symmetric mesh the seed's steady state is the cell's,
    repeated by reflection, and Newton reaches it in a few steps); where two neighbouring
    samples bracket a sign change of the leading eigenvalue, the edge is refined
    (``patterns.refine_edge``, the states interpolated between the samples)."""
    from types import SimpleNamespace

    from fem_granular.amplitude import PRINTED
    from fem_granular.steady import newton, state_numbers

    t0, rows, points = time.process_time(), [], []
    for eps in eps_list:
        p = pt.params(eta, eps)
        sim = pt.build_pattern(kind, p, cells, h)
        U, rho, _, _ = newton(sim.pde, sim.state.U, sim.state.rho, pin=False)
        A, B = pt.amplitudes(sim.pde, U)
        row = {"kind": kind, "mu_eta": p.mu * p.eta, "cells": "x".join(map(str, cells)),
               "h": h, "eps": eps, "A": A, "B": B,
               "psi_max": state_numbers(sim.pde, U, rho)[0],
               "A_kappa2": pt.eq_a_amplitude(kind, p, PRINTED),
               "A_kappa05": pt.eq_a_amplitude(kind, p)}
        _spectrum(row, sim.pde, U, rho, cells)
        rows.append(row)
        points.append(SimpleNamespace(parameter=p.gamma, U=U, rho=rho,
                                      mass=float(sim.pde.mass_rho @ np.ones(U.size // 2) @ rho),
                                      eigenvalues=np.array([row["leading"]])))
    return {"kind": kind, "eta": eta, "cells": list(cells), "h": h, "nodes": sim.pde.n_nodes,
            "stopped": "samples", "rows": rows, "edges": _edges(sim.pde, points, 3),
            "cpu_s": time.process_time() - t0}


def _edges(pde, points: list, steps: int = 6) -> list[dict]:
    """The edges between neighbouring ``points`` (with ``parameter``, ``U``, ``rho``,
    ``mass`` and the leading ``eigenvalues``) whose leading real parts differ in sign,
    refined by ``patterns.refine_edge`` (at most ``steps`` trials)."""
    edges = []
    for a, c in zip(points, points[1:], strict=False):
        if np.sign(a.eigenvalues[0].real) != np.sign(c.eigenvalues[0].real):
            e = pt.refine_edge(pde, a, c, steps=steps)
            edges.append({"eps": pt.epsilon(replace(pde.params, gamma=e.gamma)),
                          "gamma": e.gamma, "lambda": e.lam, "converged": e.converged,
                          "eps_bracket": [pt.epsilon(replace(pde.params, gamma=g))
                                          for g in e.bracket],
                          "from": "stable" if a.eigenvalues[0].real < 0 else "unstable"})
    return edges


#: the plans that continue a branch (the others sample ε)
BOXES = tuple(f"box_{k}_{eta}" for k in pt.KINDS for eta in (2.78, 1.5))


def branch_data(kind: str, eta: float, cells: tuple[int, int], h: float, eps0: float,
                eps1: float, ds: float) -> dict:
    """One branch: its rows, the 6 leading eigenvalues and the leading mode's content at
    every point, the edges, and the CPU time."""
    t0 = time.process_time()
    b = pt.continue_pattern(kind, eta, eps0, eps1, cells=cells, h=h, eigs=0, ds=ds,
                            max_steps=80)
    pde = pt.build_pattern(kind, pt.params(eta, eps0), cells, h).pde
    rows = b.rows()
    for row, q in zip(rows, b.branch.points, strict=True):
        _spectrum(row, at_parameter(pde, "gamma", q.parameter), q.U, q.rho, cells)
    points = [replace(q, eigenvalues=np.array([complex(r["lambda_re"][0], r["lambda_im"][0])]))
              for q, r in zip(b.branch.points, rows, strict=True)]
    edges = _edges(pde, points)
    return {"kind": kind, "eta": eta, "cells": list(cells), "h": h, "nodes": pde.n_nodes,
            "stopped": b.branch.stopped, "rows": rows, "edges": edges,
            "cpu_s": time.process_time() - t0}


def run(plan: str) -> None:
    out = DATA / f"patterns_{plan}.json"     # one file per plan: plans can run in parallel
    data = json.loads(out.read_text()) if out.exists() else {}
    for label, *spec in PLANS[plan]:
        got = (branch_data if plan in ("cell", *BOXES) else sample_data)(*spec)
        data[label] = got
        print(label, got["nodes"], len(got["rows"]), got["stopped"], "edges",
              [round(e["eps"], 5) if e["converged"] else
               "in [{:.5f}, {:.5f}] (not converged)".format(*e["eps_bracket"])
               for e in got["edges"]],
              f"{got['cpu_s']:.0f} s", flush=True)
        out.write_text(json.dumps(data, indent=1) + "\n")


def figure() -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = _load()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), sharey=False)
    for ax, eta in zip(axes, (2.78, 1.5), strict=True):
        for kind, colour in (("rolls", "tab:blue"), ("squares", "tab:orange")):
            box = data.get(f"box4_{kind}_{eta}_h1.0") or data.get(f"box4s_{kind}_{eta}_h1.0")
            cell = data.get(f"cell_{kind}_{eta}_h0.5")
            for got, marker, name in ((cell, "o", "cell"), (box, "s", "2x2 box")):
                if got is None:
                    continue
                e = np.array([r["eps"] for r in got["rows"]])
                A = np.array([r["A"] for r in got["rows"]])
                st = np.array([r["leading"] for r in got["rows"]]) < 0
                ax.plot(e[st], A[st], marker, color=colour, ms=5 if name == "cell" else 4,
                        label=f"{kind}, {name}, stable")
                ax.plot(e[~st], A[~st], marker, mfc="none", color=colour,
                        ms=5 if name == "cell" else 4, label=f"{kind}, {name}, unstable")
            rows = (cell or box)["rows"]
            e = np.array([r["eps"] for r in rows])
            ax.plot(e, [r["A_kappa2"] for r in rows], "--", color=colour, lw=1,
                    label=f"{kind}, Eq. (A) κ = 2")
            ax.plot(e, [r["A_kappa05"] for r in rows], ":", color=colour, lw=1.5,
                    label=f"{kind}, Eq. (A) κ = 1/2")
        p = pt.params(eta, 0.0)
        ax.axvline(pt.uniform_onset(p), color="0.5", lw=0.8, ls="-.")
        ax.set_title(f"μη = {p.mu * p.eta:.4g} (η = {eta}): A against ε", fontsize=10)
        ax.set_xlabel("ε")
        ax.set_ylabel("A (projection on cos k_c x')")
    axes[1].legend(fontsize=6.5, loc="upper left", ncol=2)
    fig.suptitle("filled: all leading eigenvalues < 0; open: unstable; dash-dot: k = 0 "
                 "band edge of the flat state", fontsize=9)
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=90)


def _load() -> dict:
    return {k: v for f in sorted(DATA.glob("patterns_*.json"))
            for k, v in json.loads(f.read_text()).items()}


def _uniform(row: dict) -> str:
    """The leading eigenvalue whose eigenvector is mostly the uniform mode, or '< 3rd'."""
    for lam, modes in zip(row["lambda_re"], row["modes"], strict=False):
        if modes[0][:2] == [0.0, 0.0]:
            return f"{lam:+.5f}"
    return "below the 3rd"


def _odd(row: dict) -> str:
    """The largest of the 6 leading eigenvalues odd under x' <-> y' (A - B), or '-'."""
    odd = [lam for lam, par in zip(row["lambda_re"], row["parity"], strict=True) if par < -0.5]
    return f"{max(odd):+.5f}" if odd else "–"


def _edge(e: dict) -> str:
    """An edge for the table; one whose refinement stopped before |Re λ| < 1e-6 (the
    tolerance of ``refine_edge``) is printed as the last trial with its eigenvalue."""
    side = "below" if e["from"] == "stable" else "above"
    if abs(e["lambda"]) < 1e-6:
        return f"{e['eps']:.5f} (stable {side})"
    return f"≈ {e['eps']:.5f}, not converged (λ = {e['lambda']:+.1e} there; stable {side})"


def tables(targets=(0.002, 0.02, 0.05, 0.1, 0.145, 0.2, 0.3)) -> None:
    """Print the Markdown tables of docs/steady_patterns.md from the data files (the
    points nearest ``targets``; the h = 0.35 and 0.7 runs, which only check the mesh, in the
    second table only)."""
    data = _load()
    print("| branch | nodes | ε | A | B | Eq. (A) κ = 2 | κ = 1/2 | max\\|ψ\\| | leading λ "
          "| its mode | uniform-mode λ | largest odd λ (x′ ↔ y′) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, got in data.items():
        if got["h"] in (0.35, 0.7):
            continue
        rows = got["rows"]
        eps = np.array([r["eps"] for r in rows])
        for t in targets:
            r = rows[int(np.argmin(np.abs(eps - t)))]
            if abs(r["eps"] - t) > 0.3 * t:
                continue
            mode = "({:g}, {:g})".format(*r["modes"][0][0][:2])
            print(f"| {label} | {got['nodes']} | {r['eps']:.4f} | {r['A']:.4f} | {r['B']:.4f} "
                  f"| {r['A_kappa2']:.4f} | {r['A_kappa05']:.4f} | {r['psi_max']:.3f} "
                  f"| {r['leading']:+.5f} | {mode} | {_uniform(r)} | {_odd(r)} |")
    print()
    print("| branch | h | nodes | edges: ε (stable below / above) | CPU s |")
    print("| --- | --- | --- | --- | --- |")
    for label, got in data.items():
        edges = "; ".join(_edge(e) for e in got["edges"]) or (
            "sampled at fixed ε: not located" if got["stopped"] == "samples" else "none")
        print(f"| {label} | {got['h']} | {got['nodes']} | {edges} | {got['cpu_s']:.0f} |")


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        {"figure": figure, "tables": tables}.get(arg, lambda a=arg: run(a))()
