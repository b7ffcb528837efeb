"""The figures of docs/steady_pairs.md from the states kept by benchmarks/bound_states.py.

    python3 benchmarks/bound_states_figures.py DIR
    python3 benchmarks/bound_states_figures.py --far DIR

DIR holds the ``--profile`` files of benchmarks/bound_states.py: ``like.npz`` (the like
pair), and any of ``opposite.npz``, ``triangle.npz``, ``four.npz``, ``lattice.npz``.
Writes docs/img/pairs_like_mode.png (|psi| along the x axis of the like seed and of the
state Newton's method finds from it) and docs/img/pairs_states.png (|psi| of each state and of
its leading eigenvector); from ``like327.npz`` (the like pair seeded at 32.72) and
``lattice_full.npz`` (the lattice in the full Fig. 4d box) docs/img/pairs_like327.png and
pairs_lattice_full.png (Re psi of the state found, |psi| of its leading eigenvector).
With ``--far``, DIR holds the ``-o`` files of opposite pairs run with ``--scan``
(``scan_*.json``) or ``--far`` (``far_*.json``): their numbers go to
docs/data/pairs_far_field.json and docs/img/pairs_far_field.png draws the far field
against the mass, and d against the far field. An existing figure is replaced (they are
made only here).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

IMG = Path(__file__).resolve().parent.parent / "docs" / "img"
DATA = IMG.parent / "data" / "pairs_far_field.json"
#: the states drawn alone (field_and_mode): file stem, title
SINGLE = {"like327": "from the like pair at 32.72",
          "lattice_full": "the 9 x 9 lattice in the Fig. 4d box"}
#: the numbers of a run kept in DATA
KEPT = ("cell", "margin", "lx", "ly", "nodes", "residual", "iterations", "cpu_newton",
        "cpu_eigs", "far_target", "first", "mass_relaxed", "mass", "far_field", "d",
        "max_abs_psi", "eigenvalues", "overlaps", "parity", "scan")
STATES = {"opposite": "opposite pair", "like": "from the like pair", "triangle": "1 + 3",
          "four": "1 + 4", "lattice": "lattice"}


def _abs_psi(U: np.ndarray) -> np.ndarray:
    return np.hypot(U[0::2].real, U[1::2].real) if np.isrealobj(U) else np.sqrt(
        np.abs(U[0::2]) ** 2 + np.abs(U[1::2]) ** 2)


def like_mode(data) -> Figure:
    """|psi| of the seed and of the state Newton's method finds from it, on the nodes of
    the x axis."""
    pts = data["points"]
    axis = np.abs(pts[:, 1]) < 1e-9
    order = np.argsort(pts[axis, 0])
    x = pts[axis, 0][order]
    fig = Figure(figsize=(6.4, 3.0), dpi=100)
    ax = fig.add_subplot()
    ax.plot(x, _abs_psi(data["U0"])[axis][order], "C0--", label="the seed: a like pair 23.4 apart")
    ax.plot(x, _abs_psi(data["U"])[axis][order], "k-", label="the steady state found")
    ax.set_xlabel("x (y = 0)")
    ax.set_ylabel("|ψ|")
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return fig


def states(found: dict) -> Figure:
    """|psi| of each state (top) and of its leading eigenvector (bottom)."""
    fig = Figure(figsize=(2.0 * len(found), 4.0), dpi=55)
    for k, (name, data) in enumerate(found.items()):
        pts, U, V, lam = data["points"], data["U"], data["V"], data["lam"]
        n = pts.shape[0]
        for row, (field, title) in enumerate(((_abs_psi(U), STATES[name]),
                                              (_abs_psi(V[:2 * n, 0]),
                                               f"λ₁ = {lam[0].real:.1e}"))):
            ax = fig.add_subplot(2, len(found), row * len(found) + k + 1)
            ax.tripcolor(pts[:, 0], pts[:, 1], field, shading="gouraud", cmap="viridis")
            ax.set_aspect("equal")
            ax.set_title(title, fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    return fig


def field_and_mode(data, title: str) -> Figure:
    """Re psi of a state (left) and |psi| of its leading eigenvector (right)."""
    pts, U, V, lam = data["points"], data["U"], data["V"], data["lam"]
    n = pts.shape[0]
    fig = Figure(figsize=(9.0, 2.8), dpi=80)
    for k, (field, name, cmap) in enumerate(((U[0::2], f"Re ψ: {title}", "RdBu_r"),
                                             (_abs_psi(V[:2 * n, 0]),
                                              f"|ψ| of the leading mode, λ = {lam[0].real:.1e}",
                                              "viridis"))):
        ax = fig.add_subplot(1, 2, k + 1)
        art = ax.tripcolor(pts[:, 0], pts[:, 1], field, shading="gouraud", cmap=cmap)
        fig.colorbar(art, ax=ax, shrink=0.8)
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=8)
    fig.tight_layout()
    return fig


def far_data(folder: Path) -> dict:
    """The kept numbers of the ``scan_*.json`` and ``far_*.json`` runs in ``folder``."""
    return {f.stem: {k: v for k, v in json.loads(f.read_text()).items() if k in KEPT}
            for pattern in ("scan_*.json", "far_*.json") for f in sorted(folder.glob(pattern))}


def far_figure(data: dict) -> Figure:
    """Left: the far field of the fixed-mass family against its mass (relative to the
    relaxed seed's); right: d against the far field, the fixed-far-field states marked."""
    fig = Figure(figsize=(9.0, 3.4), dpi=90)
    left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for k, run in enumerate(data.values()):
        box = f"{run['lx']:g} × {run['ly']:g}, cell {run['cell']:g}"
        if run.get("scan"):
            rows = sorted((r for r in run["scan"] if "d" in r), key=lambda r: r["scale"])
            far = [r["far_field"] for r in rows]
            left.plot([r["scale"] for r in rows], far, "o-", ms=3, color=f"C{k}", label=box)
            right.plot(far, [r["d"] for r in rows], "o-", ms=3, color=f"C{k}", label=box)
        if run.get("far_target") is not None:
            right.plot(run["far_field"], run["d"], "k*" if run["first"] > 0 else "kx", ms=7)
    right.axvline(0.527, color="0.5", lw=0.8, ls=":")
    left.set_xlabel("mass / the relaxed seed's")
    left.set_ylabel("far field")
    right.set_xlabel("far field (dotted: μ = 0.527)")
    right.set_ylabel("d (|ψ| maxima)")
    right.set_title("stars: far field held at 0.530 (x: the other branch)", fontsize=8)
    left.legend(fontsize=7)
    fig.tight_layout()
    return fig


def main() -> None:
    if sys.argv[1] == "--far":
        data = far_data(Path(sys.argv[2]))
        DATA.write_text(json.dumps(data, indent=1) + "\n")
        far_figure(data).savefig(IMG / "pairs_far_field.png")
        return
    folder = Path(sys.argv[1])
    found = {name: np.load(folder / f"{name}.npz") for name in STATES
             if (folder / f"{name}.npz").exists()}
    if "like" in found:
        like_mode(found["like"]).savefig(IMG / "pairs_like_mode.png")
    if found:
        states(found).savefig(IMG / "pairs_states.png")
    for name, title in SINGLE.items():
        if (folder / f"{name}.npz").exists():
            field_and_mode(np.load(folder / f"{name}.npz"), title).savefig(
                IMG / f"pairs_{name}.png")


if __name__ == "__main__":
    main()
