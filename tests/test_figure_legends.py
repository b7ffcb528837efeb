"""Legends stay off the curves: in Fig. 1 (the phase diagram, kappa = 1/2 in particular) and
in the azimuthal-modes figure, the legend sits beside the axes, not on them; the saddle-node
entries say what their numbers are (they read "(96)" and "(48)" with nothing to explain them).

Each figure is drawn for real into a file; its Figure is caught at ``savefig`` to measure the
legend's and the axes' boxes in pixels."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.figure import Figure

from fem_granular import amplitude
from fem_granular.oscillon.figures import plot_mode_branch


@pytest.fixture
def drawn(monkeypatch) -> list[Figure]:
    """The figures saved during the test."""
    caught: list[Figure] = []
    real = Figure.savefig

    def save(self, *args, **kw):
        caught.append(self)
        return real(self, *args, **kw)

    monkeypatch.setattr(Figure, "savefig", save)
    return caught


def _beside(fig: Figure) -> None:
    """Every legend of ``fig`` lies outside every axes of it (a pixel of slack)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legends = [a.get_legend() for a in fig.axes if a.get_legend() is not None]
    assert legends
    for legend in legends:
        box = legend.get_window_extent(renderer)
        for ax in fig.axes:
            inner = ax.get_window_extent(renderer)
            overlap_x = min(box.x1, inner.x1) - max(box.x0, inner.x0)
            overlap_y = min(box.y1, inner.y1) - max(box.y0, inner.y0)
            assert overlap_x <= 1 or overlap_y <= 1, (box, inner)
        # and inside the picture
        assert box.x1 <= fig.bbox.x1 + 1 and box.y0 >= -1


@pytest.mark.parametrize("kappa, denominator", [(2.0, "96"), (0.5, "48")])
def test_the_phase_diagrams_legend_is_beside_it(tmp_path, drawn, kappa, denominator):
    diagram = amplitude.phase_diagram(kappa=kappa, eps_range=(-0.05, 0.2), n=30)
    amplitude.plot_phase_diagram(diagram, str(tmp_path / "fig1.png"),
                                 [(1.47, -0.012, "Fig. 2")])
    (fig,) = drawn
    _beside(fig)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    (derived,) = [t for t in labels if t.startswith("squares saddle-node")]
    assert f"{denominator}\\mu\\eta^2" in derived and "32(1 + \\kappa)" in derived
    (printed,) = [t for t in labels if t.startswith("saddle-node as printed")]
    assert "48\\mu\\eta^2" in printed
    assert not any(t.rstrip().endswith(("(96)", "(48)")) for t in labels)


def test_the_mode_figures_legend_is_beside_it(tmp_path, drawn):
    """A made-up branch of 20 points with its folds at points 3 and 15: only the layout is
    checked here (tests/test_oscillon_modes.py checks the numbers)."""
    n, modes = 20, tuple(range(7))
    gammas = np.linspace(1.797, 1.813, n)
    points = [SimpleNamespace(gamma=g, mass_deficit=-10.0 - i) for i, g in enumerate(gammas)]
    folds = [SimpleNamespace(gamma=gammas[3], index=3), SimpleNamespace(gamma=gammas[15],
                                                                         index=15)]
    branch = SimpleNamespace(points=points, bounding_folds=lambda: folds)
    lam = np.array([[1e-3 * np.sin(i + m) for m in modes] for i in range(n)])
    mb = SimpleNamespace(branch=branch, modes=modes, lam=lam,
                         stable_segment=lambda: slice(4, 16))
    plot_mode_branch(mb, str(tmp_path / "modes.png"))
    (fig,) = drawn
    _beside(fig)
