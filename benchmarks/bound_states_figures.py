"""The figures of docs/steady_pairs.md from the states kept by benchmarks/bound_states.py.

    python3 benchmarks/bound_states_figures.py DIR

DIR holds the ``--profile`` files of benchmarks/bound_states.py: ``like.npz`` (the like
pair), and any of ``opposite.npz``, ``triangle.npz``, ``four.npz``, ``lattice.npz``.
Writes docs/img/pairs_like_mode.png (|psi| along the x axis of the like seed and of the
state Newton's method finds from it) and docs/img/pairs_states.png (|psi| of each state and of
its leading eigenvector); an existing figure is replaced (they are made only here).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

IMG = Path(__file__).resolve().parent.parent / "docs" / "img"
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


def main() -> None:
    folder = Path(sys.argv[1])
    found = {name: np.load(folder / f"{name}.npz") for name in STATES
             if (folder / f"{name}.npz").exists()}
    if "like" in found:
        like_mode(found["like"]).savefig(IMG / "pairs_like_mode.png")
    states(found).savefig(IMG / "pairs_states.png")


if __name__ == "__main__":
    main()
