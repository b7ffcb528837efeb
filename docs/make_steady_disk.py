"""The disk oscillon by Newton on the mesh against the exact finite-disk solution: the
figure of docs/steady.md, section 7 (docs/img/steady_disk.png) and its numbers
(docs/data/steady_disk.json).

    python docs/make_steady_disk.py            # the Newton solves (about 2 min of CPU), figure
    python docs/make_steady_disk.py --plot     # the figure again from the data file

Newton (pinned, tol 1e-10) from the initial state of ``cases/oscillon_disk.toml`` (R = 40,
Fig. 2 parameters, fixed mass) at P1 (h = 2, 1.5, 1), P2 and P3 (h = 3, 2), with the 10
leading eigenvalues. Left: the error of the finite-element peak of |psi_h| (at P1 the
nodal maximum, which is the peak of a linear field) against the exact fixed-mass value,
against h. Middle: the 2D eigenvalues after the translation pair
against the radial ``mode_spectrum`` for m = 0..3 (m > 0 twice: cos and sin). Right: Re psi'
of the P3 h = 2 state's leading m = 2 eigenvector (the mode that ends the oscillon at the
upper fold's side, docs/oscillons.md section 6).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")       # the machine is shared
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from fem_granular import oscillon as osc  # noqa: E402
from fem_granular import steady as st  # noqa: E402
from fem_granular.case import load_case, with_overrides  # noqa: E402
from fem_granular.oscillon.modes import mode_spectrum  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
import settled  # noqa: E402

FIGURE = ROOT / "docs" / "img" / "steady_disk.png"
DATA = ROOT / "docs" / "data" / "steady_disk.json"
MESHES = ((1, 2.0), (1, 1.5), (1, 1.0), (2, 3.0), (2, 2.0), (3, 3.0), (3, 2.0))


def solve_all() -> dict:
    """Newton and 10 eigenvalues on each mesh of :data:`MESHES`; the radial m = 0..3."""
    radial = osc.solve(osc.FIG2, R=40.0, h=0.05, mode=osc.FIXED_MASS)
    out = {"exact": settled.EXACT,
           "radial": [float(mode_spectrum(radial, m, k=4).eigenvalues[0].real)
                      for m in range(4)], "runs": []}
    for order, h in MESHES:
        t0 = time.process_time()
        case = with_overrides(load_case("cases/oscillon_disk.toml"),
                              mesh={"h": h, "order": order})
        sim = st.start_simulation(case)[0]
        s = st.solve(sim.pde, sim.state.U, sim.state.rho, eigs=10, vectors=(order, h) == (3, 2.0))
        run = {"order": order, "h": h, "dofs": sim.pde.n_nodes, "residual": s.residual,
               "peak": settled.fe_peak(sim)(s.psi), "eigenvalues": s.eigenvalues.real.tolist(),
               "cpu_s": time.process_time() - t0}
        if s.eigenvectors is not None:
            v = s.eigenvectors[:, 5]                              # the first m = 2 eigenvector
            n = sim.pde.n_nodes
            phase = np.exp(-1j * np.angle(v[:2 * n:2][np.argmax(np.abs(v[:2 * n:2]))]))
            # rounded for the data file's size: the map needs no more digits
            run["points"] = np.round(sim.ops.points, 2).tolist()
            mode = (v[:2 * n:2] * phase).real
            run["mode_m2"] = np.round(mode / np.abs(mode).max(), 3).tolist()
        print(f"P{order} h = {h}: {run['dofs']} dofs, peak - exact "
              f"{run['peak'] - settled.EXACT:+.3e}, {run['cpu_s']:.0f} CPU-s", flush=True)
        out["runs"].append(run)
    DATA.write_text(json.dumps(out) + "\n")
    return out


def plot(data: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
    for order, marker in ((1, "o"), (2, "s"), (3, "^")):
        runs = [r for r in data["runs"] if r["order"] == order]
        h = np.array([r["h"] for r in runs])
        err = np.array([abs(r["peak"] - data["exact"]) for r in runs])
        ax[0].loglog(h, err, marker + "-", label=f"P{order}")
        ax[0].loglog(h, err[-1] * (h / h[-1]) ** (order + 1), "k:", lw=0.8)
    ax[0].set(xlabel="h", ylabel="|peak of |ψ_h| − exact|",
              title="Newton vs the exact disk oscillon\n(dotted: h^(p+1))")
    ax[0].legend()
    m = np.array([0, 1, 1, 2, 2, 3, 3])
    expected = np.array(data["radial"])[m]
    for r in data["runs"]:
        if r["order"] == 3:
            err = np.abs(np.array(r["eigenvalues"][2:9]) - expected)
            ax[1].semilogy(np.arange(7), err, "o-", label=f"P3, h = {r['h']:g}")
    ax[1].set_xticks(range(7), [f"m={k}" for k in m])
    ax[1].set(ylabel="|λ_2D − λ_radial|", title="leading eigenvalues (after translations)")
    ax[1].legend()
    best = next(r for r in data["runs"] if "mode_m2" in r)
    pts = np.array(best["points"])
    im = ax[2].tripcolor(pts[:, 0], pts[:, 1], np.array(best["mode_m2"]), shading="gouraud",
                         cmap="RdBu_r")
    ax[2].set_aspect("equal")
    ax[2].set(title="Re ψ′ of the m = 2 eigenvector (P3, h = 2; max 1)", xticks=[],
              yticks=[])
    fig.colorbar(im, ax=ax[2], shrink=0.8)
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=110)
    print("wrote", FIGURE.relative_to(ROOT))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", action="store_true", help="redraw from the data file")
    args = parser.parse_args()
    plot(json.loads(DATA.read_text()) if args.plot else solve_all())


if __name__ == "__main__":
    main()
