"""The time label of a rendered frame keeps clear of the walls: in a square, which fills its
panel, the label in the 3 % margin alone touched the top wall (render) or the bottom wall
(montage); it has a band of its own now.

The check is on pixels: the walls are the black outline of the container, the label is the
black text in the corner; between the lowest (highest) row of the label and the wall's row
there must be at least 3 rows of background (the outline is 2 px, snapped to pixels)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import fem_granular as fg

R = pytest.importorskip("fem_granular.render")
GAP = 3


@pytest.fixture(scope="module")
def square(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("label") / "square"
    fg.run({"model": {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78,
                      "mu": 0.527},
            "container": {"shape": "rectangle", "lx": 16.0, "ly": 16.0}, "mesh": {"h": 2.0},
            "initial": {"psi": "flat"}, "time": {"dt": 0.5, "t_end": 0.5},
            "output": {"folder": "unused", "save_every": 0.5}}, folder=folder)
    return folder


def _dark_rows(image: np.ndarray, cols: slice) -> np.ndarray:
    """Rows with a dark pixel (the outline, the text) in the columns ``cols``."""
    return np.flatnonzero((image[:, cols].max(axis=2) < 128).any(axis=1))


def _wall_rows(image: np.ndarray, panel: R.Panel) -> tuple[int, int]:
    """The top and bottom rows of the outline: rows dark over most of the panel's width
    (the flat field is white, so only the walls and the text are dark)."""
    dark = (image[:, panel.col0:panel.col1].max(axis=2) < 128).mean(axis=1)
    rows = np.flatnonzero(dark > 0.5)
    return int(rows[0]), int(rows[-1])


@pytest.mark.parametrize("size", [300, 800])
def test_the_time_label_of_a_render_is_above_the_top_wall(square, size):
    pic = R.render_frame(square, "abs_psi", frame=-1, size=size, colorbar=False)
    top, _ = _wall_rows(pic.image, pic.panels[0])
    corner = slice(pic.panels[0].col0, pic.panels[0].col0 + size // 6)
    label = [r for r in _dark_rows(pic.image, corner) if r < top - 1]
    assert label, "no time label above the wall"
    assert max(label) <= top - GAP


def test_the_time_label_of_a_montage_is_below_the_bottom_wall(square):
    pic = R.montage([square, square], None, "abs_psi", "last", size=300, colorbar=False)
    for panel in pic.panels:
        _, bottom = _wall_rows(pic.image, panel)
        label = [r for r in _dark_rows(pic.image, slice(panel.col0, panel.col0 + 50))
                 if r > bottom + 1]
        assert label, "no time label below the wall"
        assert min(label) >= bottom + GAP
