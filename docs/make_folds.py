"""The oscillon's folds gamma_c1 and gamma_c2 traced over the mean density, and over eta
at fixed mean density: tables and docs/img/folds_curves.png, docs/img/folds_eta.png for
docs/steady_folds.md.

    python docs/make_folds.py          # radial curves (about 2 min of CPU) and the figure
    python docs/make_folds.py --2d     # also the 2D spot checks (P1, h = 3 and 2: ~1.5 min)
    python docs/make_folds.py --eta    # only the curves in eta at mu = 0.527, their figure

The 2D folds are written to docs/data/folds_2d.json and read back by the plain run, so the
figure can be redrawn without them. Results are printed as Markdown tables.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")       # the machine is shared
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import fem_granular as fg  # noqa: E402
from fem_granular import oscillon as osc  # noqa: E402
from fem_granular.case import load_case, with_overrides  # noqa: E402
from fem_granular.oscillon import folds as fo  # noqa: E402
from fem_granular.oscillon.figures import _figure  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
FIGURE = ROOT / "docs" / "img" / "folds_curves.png"
ETA_FIGURE = ROOT / "docs" / "img" / "folds_eta.png"
DATA = ROOT / "docs" / "data" / "folds_2d.json"
MU0 = 0.527
#: The far-field curves: up and down from MU0 (they stop where no fold is found).
UP, DOWN = np.arange(MU0, 0.5621, 0.005), np.arange(MU0, 0.4669, -0.005)
#: The 2D spot checks (the fixed-mass disk of cases/oscillon_disk_p1.toml, R = 40, P1).
SPOT_MU, SPOT_H = (0.517, 0.537), (3.0, 2.0)
#: The curves in eta at mu = MU0 (Fig. 2's eta = 2.78 first; they stop where no fold is found).
ETA_UP, ETA_DOWN = np.arange(2.78, 4.0001, 0.05), np.arange(2.78, 1.9999, -0.05)


def fixed_eta(gamma: float) -> osc.radial.ModelParams:
    return replace(osc.FIG2, gamma=gamma)


def traced(start: osc.OscillonSolution, params_of, family, down=DOWN, up=UP,
           name: str = "mu") -> dict[str, list[dict]]:
    """gamma_c1 and gamma_c2 of the branch through ``start``, traced over the values
    ``down`` and ``up`` of the second parameter ``name``."""
    branch = osc.continue_branch(start, params_of, max_folds=0, eigen=False,
                                 gamma_range=(1.7, 1.9))
    out = {}
    for label, fold in zip(("gamma_c1", "gamma_c2"), branch.bounding_folds(), strict=True):
        if fold is None:
            continue
        rows = []
        for values in (down, up):
            curve = fo.fold_curve(fold, family, values, name=name)
            print(f"  {label} {values[0]:g} -> {values[-1]:g}: {curve.stopped}", flush=True)
            rows += curve.table()[1:] if rows else curve.table()[::-1]
        out[label] = sorted(rows, key=lambda r: r[name])
    return out


def eta_curves() -> dict[str, list[dict]]:
    """gamma_c1 and gamma_c2 of Fig. 2's oscillon (far field, R = 80, h = 0.1) over eta at
    mu = MU0."""
    start = osc.solve(osc.FIG2, space=osc.radial_space(80.0, 0.1))
    return traced(start, fixed_eta, fo.fixed_mu(MU0), ETA_DOWN, ETA_UP, name="eta")


def _axes(ax, xlabel: str, ylabel: str, title: str, legend: int = 7) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=legend)
    ax.set_title(title, fontsize=8)


def eta_figure(c: dict[str, list[dict]]) -> None:
    """(a) gamma_c1, gamma_c2 over mu eta at mu = MU0 with the threshold; (b) |psi(0)| at
    the folds."""
    fig = _figure(8, 3.6)
    ax, bx = fig.subplots(1, 2)
    for key, ls in (("gamma_c1", "-"), ("gamma_c2", "--")):
        x = [r["mu_eta"] for r in c[key]]
        ax.plot(x, [r["gamma"] for r in c[key]], ls, color="k", lw=1.2,
                label=key.replace("gamma_", "γ_"))
        bx.plot(x, [r["psi0"] for r in c[key]], ls, color="k", lw=1.2,
                label=key.replace("gamma_", "γ_"))
    ax.axhline(c["gamma_c1"][0]["gamma_c"], ls=":", color="0.4", lw=0.8,
               label=r"$\gamma_c$ (flat state, $\rho$ = μ)")
    _axes(ax, r"$\mu\eta$ ($\mu$ = 0.527, $\eta$ varied)", r"$\gamma$ at the fold",
          r"(a) the folds in the ($\gamma$, $\mu\eta$) plane")
    _axes(bx, r"$\mu\eta$", r"|$\psi$(0)| at the fold",
          "(b) the oscillon's amplitude at its folds")
    fig.tight_layout()
    fig.savefig(ETA_FIGURE, dpi=90)


def radial_curves() -> dict[str, dict]:
    far = osc.radial_space(80.0, 0.1)
    fig3 = osc.solve(osc.fig3_params(1.8), space=far)
    fig2 = osc.solve(osc.FIG2, space=far)
    disk = osc.solve(osc.FIG2, R=40.0, h=0.1, mode=osc.FIXED_MASS)
    return {"fig3 (eta = 5/gamma), far field, R = 80": traced(fig3, osc.fig3_params, fo.fig3_mu),
            "eta = 2.78, far field, R = 80": traced(fig2, fixed_eta, fo.fixed_eta_mu()),
            "eta = 2.78, fixed mass, R = 40": traced(disk, fixed_eta, fo.fixed_eta_mu())}


def spot_checks(curve: list[dict]) -> list[dict]:
    """The 2D fold (P1 disk R = 40, branch.py) at SPOT_MU and SPOT_H against the radial one."""
    rows = []
    for mu in SPOT_MU:
        radial = next(r["gamma"] for r in curve if abs(r["mu"] - mu) < 1e-9)
        for h in SPOT_H:
            case = with_overrides(load_case(ROOT / "cases" / "oscillon_disk_p1.toml"),
                                  mesh={"h": h}, model={"mu": mu, "gamma": radial + 0.003})
            t = time.process_time()
            b = fg.continue_branch(case, "gamma", radial - 0.01, ds=0.1, eigs=0)
            g2d = b.folds[0].parameter
            rows.append({"mu": mu, "h": h, "nodes": int(b.points[0].rho.size),
                         "gamma_2d": g2d, "gamma_radial": radial, "difference": radial - g2d,
                         "per_h2": (radial - g2d) / h**2, "cpu_s": time.process_time() - t})
            print(f"  2D mu = {mu}, h = {h}: {rows[-1]}", flush=True)
    return rows


def figure(curves: dict[str, dict], spots: list[dict]) -> None:
    """(a) gamma_c1, gamma_c2 in the (gamma, mu eta) plane; (b) the window's distance below
    the threshold, gamma_c - gamma, where the curves separate; (c) the 2D spot checks."""
    fig = _figure(11, 4.4)
    ax, cx, bx = fig.subplots(1, 3)
    for (label, c), color in zip(curves.items(), ("k", "tab:blue", "tab:green"), strict=True):
        for key, ls in (("gamma_c1", "-"), ("gamma_c2", "--")):
            if key in c:
                rows = c[key]
                x = [r["mu_eta"] for r in rows]
                name = f"{key.replace('gamma_', 'γ_')}: {label}"
                ax.plot(x, [r["gamma"] for r in rows], ls, color=color, lw=1.2, label=name)
                cx.plot(x, [r["gamma_c"] - r["gamma"] for r in rows], ls, color=color, lw=1.2)
        rows = c["gamma_c1"]
        ax.plot([r["mu_eta"] for r in rows], [r["gamma_c"] for r in rows], ":", color=color,
                lw=0.8)
    _axes(ax, r"$\mu\eta$", r"$\gamma$ at the fold (dotted: $\gamma_c$ of the far field)",
          r"(a) the folds in the ($\gamma$, $\mu\eta$) plane", legend=6)
    cx.set_xlabel(r"$\mu\eta$")
    cx.set_ylabel(r"$\gamma_c - \gamma$ at the fold")
    cx.set_ylim(bottom=0.0)
    cx.set_title(r"(b) below threshold: the oscillon lives between the curves", fontsize=8)
    for h, marker in zip(SPOT_H, ("s", "o"), strict=True):
        pts = [s for s in spots if s["h"] == h]
        bx.plot([s["mu"] for s in pts], [s["per_h2"] for s in pts], marker, ms=5,
                label=f"2D P1, h = {h:g}")
    bx.axhline(2.7e-4, color="0.5", lw=0.8, label=r"2.7e-4 (at $\mu$ = 0.527, h $\to$ 0)")
    bx.set_xlim(0.51, 0.545)
    bx.set_ylim(0.0, 4.5e-4)
    _axes(bx, r"$\mu$ ($\eta$ = 2.78, fixed-mass disk R = 40)",
          r"(radial $\gamma_{c1}$ $-$ 2D fold) / h$^2$",
          "(c) 2D spot checks of the traced lower fold")
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=90)


def table(curves: dict[str, dict], name: str = "mu") -> None:
    """Markdown tables of the curves over the second parameter ``name``, and the slopes."""
    for label, c in curves.items():
        print(f"\n{label}\n\n| {name} | mu eta (c1) | gamma_c1 | psi0 | mu eta (c2) | "
              "gamma_c2 | psi0 | m at c2 | gamma_c |\n"
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        c2 = {round(r[name], 6): r for r in c.get("gamma_c2", [])}
        for r in c["gamma_c1"]:
            q = c2.get(round(r[name], 6))
            upper = (f"{q['mu_eta']:.4f} | {q['gamma']:.8f} | {q['psi0']:.4f} | "
                     f"{q['mass_deficit']:.1f}" if q else "– | – | – | –")
            print(f"| {r[name]:.3f} | {r['mu_eta']:.4f} | {r['gamma']:.8f} | {r['psi0']:.4f} | "
                  f"{upper} | {r['gamma_c']:.5f} |")
        for key, rows in c.items():
            v, g = np.array([r[name] for r in rows]), np.array([r["gamma"] for r in rows])
            print(f"{key}: d gamma / d {name} = {np.round(np.gradient(g, v), 4).tolist()}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--2d", dest="two_d", action="store_true", help="run the 2D checks")
    parser.add_argument("--eta", action="store_true", help="only the curves in eta")
    args = parser.parse_args()
    t = time.process_time()
    if args.eta:
        c = eta_curves()
        print(f"curves in eta: {time.process_time() - t:.0f} s CPU")
        table({f"mu = {MU0}, far field, R = 80": c}, name="eta")
        eta_figure(c)
        return
    curves = radial_curves()
    print(f"radial curves: {time.process_time() - t:.0f} s CPU")
    table(curves)
    if args.two_d:
        spots = spot_checks(curves["eta = 2.78, fixed mass, R = 40"]["gamma_c1"])
        DATA.write_text(json.dumps(spots, indent=1) + "\n")
    spots = json.loads(DATA.read_text()) if DATA.exists() else []
    figure(curves, spots)


if __name__ == "__main__":
    main()
