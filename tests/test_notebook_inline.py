"""Pictures show in a Jupyter notebook, with or without pyplot: a real kernel (nbclient and
ipykernel, the ``test`` extra) gets a PNG from an :class:`~fem_granular.inline.InlineFigure`
and from a :class:`fem_granular.LivePlot` (shown once, updated in place), where a plain
pyplot-free Figure, as the package made them, gives only the text ``<Figure size ...>``."""

from __future__ import annotations

import base64
import dataclasses
import io
import json

import numpy as np
import pytest
from PIL import Image
from test_notebook_run import CASE

from fem_granular.inline import InlineFigure, InlineImage

CELLS = ["""
import sys
from matplotlib.figure import Figure
from fem_granular.inline import InlineFigure
plain, inline = Figure(), InlineFigure()
for fig in (plain, inline):
    fig.add_subplot().plot([0, 1], [1, 0])
plain""", "inline", """
import json
import fem_granular as fg
live = fg.LivePlot()
r = fg.run(json.loads(CASE), write=False, trackers=[(2.0, live)])
print(len(live.times), "matplotlib.pyplot" in sys.modules)"""]


def _png(output: dict) -> np.ndarray | None:
    data = output.get("data", {}).get("image/png")
    return None if data is None else np.asarray(Image.open(io.BytesIO(base64.b64decode(data))))


def test_a_kernel_shows_inline_figures_and_the_live_plot(tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(f"CASE = {json.dumps(json.dumps(CASE))}")] + [
        nbformat.v4.new_code_cell(c) for c in CELLS]
    nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    plain, inline, live = (c.outputs for c in nb.cells[1:])
    assert [_png(o) for o in plain] == [None]                # before: text only
    assert "<Figure size" in plain[0]["data"]["text/plain"]
    picture = _png(inline[0])
    assert picture is not None and picture.shape[:2] == (480, 640)
    shown = [o for o in live if o["output_type"] == "display_data"]
    assert len(shown) == 1 and _png(shown[0]) is not None    # one picture, updated in place
    assert [o["text"] for o in live if o["output_type"] == "stream"] == ["4 False\n"]


def test_an_image_object_shows_as_its_own_pixels():
    @dataclasses.dataclass(frozen=True)
    class Picture(InlineImage):
        image: np.ndarray

    rgb = np.random.default_rng(1).integers(0, 256, size=(7, 11, 3), dtype=np.uint8)
    decoded = np.asarray(Image.open(io.BytesIO(Picture(rgb)._repr_png_())).convert("RGB"))
    np.testing.assert_array_equal(decoded, rgb)                  # PNG is lossless
    fig = InlineFigure(figsize=(2, 1))
    assert Image.open(io.BytesIO(fig._repr_png_())).size == (200, 100)


def test_the_figures_returned_to_a_notebook_show_as_pictures(tmp_path):
    # the plot functions return InlineFigure, which a notebook shows without pyplot
    import fem_granular as fg
    from fem_granular.plots import diagnostics_figure

    r = fg.run(CASE, folder=tmp_path / "run")
    fig = diagnostics_figure(r)
    assert isinstance(fig, InlineFigure)
    assert Image.open(io.BytesIO(fig._repr_png_())).size == (900, 600)
