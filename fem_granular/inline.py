"""Pictures that show themselves in a Jupyter notebook (``_repr_png_``), with or without
pyplot.

A :class:`matplotlib.figure.Figure` made without pyplot (as the package makes its own, on
the Agg canvas, so that no window opens and no backend changes) shows in a notebook as
the text ``<Figure size ...>`` until pyplot is imported, since only pyplot's inline
backend teaches IPython to draw figures. :class:`InlineFigure` draws itself;
:class:`InlineImage` gives an object with an RGB ``image`` array (a rendered picture) the
same.
"""

from __future__ import annotations

import io

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["InlineFigure", "InlineImage", "png_of"]


def png_of(figure: Figure, dpi: float = 100.0) -> bytes:
    """The figure as PNG bytes (matplotlib draws a PNG on the Agg canvas)."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


class InlineFigure(Figure):
    """A figure on the Agg canvas that a notebook shows as a picture."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        FigureCanvasAgg(self)

    def _repr_png_(self) -> bytes:
        return png_of(self)


# matplotlib gives each Artist subclass its own ``set``, documented in its own Sphinx roles
InlineFigure.set.__doc__ = "Set several properties at once, as ``matplotlib.figure.Figure.set``."


class InlineImage:
    """Mixin: a notebook shows the object's ``image`` ((height, width, 3) uint8 RGB, row 0
    at the top) as a picture."""

    image: np.ndarray

    def _repr_png_(self) -> bytes:
        from PIL import Image

        buffer = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(self.image)).save(buffer, format="png")
        return buffer.getvalue()
