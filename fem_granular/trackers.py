"""Built-in trackers for :func:`fem_granular.run`: callables ``f(t, state)``, given as
``(every, f)``: :class:`StopWhenSteady` ends a run that has settled, :class:`Collect`
keeps a value of each state it sees (py-pde's DataTracker), :class:`LivePlot` redraws a
figure as the run goes (in a notebook, in place).

>>> import fem_granular as fg                                        # doctest: +SKIP
>>> r = fg.run(case, trackers=[(5.0, fg.StopWhenSteady(1e-6))])      # doctest: +SKIP
>>> r.status, r.message                                              # doctest: +SKIP
('stopped', 'stopped by a tracker at t = 85: steady: ...')
>>> peak = fg.Collect(lambda state: abs(state.psi).max())           # doctest: +SKIP
>>> r = fg.run(case, trackers=[(1.0, peak), (5.0, fg.LivePlot(mesh=r.mesh))])  # doctest: +SKIP
>>> peak.times, peak.values                                          # doctest: +SKIP

A tracker ends a run cleanly by raising ``StopIteration(why)``: the run's status is
``"stopped"``, its message says why, and the stop frame and a checkpoint are written, so
that :func:`fem_granular.resume` can continue it.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from .runfolder.formats import point_fields
from .runfolder.names import FIELDS
from .state import State

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["Collect", "LivePlot", "StopWhenSteady"]


class StopWhenSteady:
    """Stop the run once its fields change by less than ``rate`` per unit of time.

    The change between two calls is the largest change of any nodal value (Re ψ, Im ψ,
    ρ) relative to the largest value, divided by the time between the calls.

    Parameters
    ----------
    rate : float
        The relative change per unit of time below which the state counts as steady.
    """

    def __init__(self, rate: float) -> None:
        if not rate > 0:
            raise ValueError(f"StopWhenSteady: rate must be positive, not {rate!r}")
        self.rate = rate
        self._last: tuple[float, np.ndarray] | None = None

    def __call__(self, t: float, state: State) -> None:
        now = np.concatenate([state.U, state.rho])
        if self._last is not None and t > self._last[0]:
            t0, before = self._last
            scale = max(float(np.max(np.abs(now))), np.finfo(float).tiny)
            change = float(np.max(np.abs(now - before))) / scale / (t - t0)
            if change < self.rate:
                raise StopIteration(f"steady: the fields change by {change:.2g} per unit "
                                    f"time, below {self.rate:g}")
        self._last = (t, now.copy())


class Collect:
    """Keep ``fn(state)`` of every state the tracker is called on, with its time.

    Parameters
    ----------
    fn : callable
        ``fn(state) -> value``; ``state`` is a :class:`~fem_granular.state.State`
        (``state.psi``, ``state.rho``, ``state.U``). The default keeps the nodal fields
        ``{"re_psi", "im_psi", "abs_psi", "rho"}``, copied, as a saved frame has them.

    Attributes
    ----------
    times : list of float
        The time of each call.
    values : list
        ``fn(state)`` of each call.
    """

    def __init__(self, fn: Callable[[State], Any] | None = None) -> None:
        if fn is not None and not callable(fn):
            raise TypeError(f"Collect: fn must be callable, f(state), not a {type(fn).__name__}")
        self.fn = fn or (lambda state: point_fields(state.U, state.rho))
        self.times: list[float] = []
        self.values: list = []

    def __call__(self, t: float, state: State) -> None:
        self.values.append(self.fn(state))
        self.times.append(t)

    def array(self) -> np.ndarray:
        """The values (numbers or arrays of one shape) as one array, time first."""
        return np.asarray(self.values)


class LivePlot(Collect):
    """A figure redrawn on every call: a value of the state against time (left) and, given
    the mesh, a field of the state on it (right).

    The figure is a :class:`matplotlib.figure.Figure` on the Agg canvas (never pyplot, so
    no window opens and no backend is changed; an
    :class:`~fem_granular.inline.InlineFigure`, which a notebook shows as a picture): in a
    Jupyter kernel it is shown below the cell and updated in place (``IPython.display``);
    elsewhere ``plot.figure`` holds the latest picture (``plot.figure.savefig("a.png")``).

    Parameters
    ----------
    fn : callable
        ``fn(state) -> float`` drawn against time; default: ``max |ψ|``.
    label : str
        Its axis label.
    mesh : optional
        Anything with ``points`` and ``triangles`` in the order of the fields (``r.mesh``,
        ``fg.build(case).mesh``): with it, ``field`` is drawn on the mesh too.
    field : str
        ``re_psi``, ``im_psi``, ``abs_psi`` or ``rho``.
    show : bool, optional
        Display the figure (default: in a Jupyter kernel).
    """

    def __init__(self, fn: Callable[[State], float] | None = None, label: str = "max |ψ|", *,
                 mesh: Any = None, field: str = "abs_psi", show: bool | None = None) -> None:
        from .inline import InlineFigure

        super().__init__(fn or (lambda state: float(np.max(np.abs(state.psi)))))
        if field not in FIELDS:
            raise ValueError(f"LivePlot: field {field!r}: give one of {', '.join(FIELDS)}")
        self.mesh, self.field = mesh, field
        self.figure: Figure = InlineFigure(figsize=(9.0 if mesh is not None else 5.0, 3.5),
                                           layout="constrained")
        axes = self.figure.subplots(1, 2 if mesh is not None else 1, squeeze=False)[0]
        self.axes: tuple[Axes, ...] = tuple(axes)
        (self.line,) = axes[0].plot([], [], "o-", ms=3)
        axes[0].set(xlabel="t", ylabel=label)
        self._show = _in_kernel() if show is None else show
        self._handle = None

    def __call__(self, t: float, state: State) -> None:
        super().__call__(t, state)
        self.line.set_data(self.times, self.values)
        self.axes[0].relim()
        self.axes[0].autoscale_view()
        if self.mesh is not None:
            self._draw_field(t, state)
        self.figure.canvas.draw()
        if self._show:
            self._display()

    def _draw_field(self, t: float, state: State) -> None:
        ax, points = self.axes[1], np.asarray(self.mesh.points)
        values = point_fields(state.U, state.rho)[self.field]
        if not ax.collections:
            shade = ax.tripcolor(points[:, 0], points[:, 1], np.asarray(self.mesh.triangles),
                                 values, shading="gouraud", cmap="viridis")
            self.figure.colorbar(shade, ax=ax)
            ax.set(aspect="equal", xticks=[], yticks=[])
        shade = ax.collections[0]
        shade.set_array(values)
        shade.set_clim(float(values.min()), float(values.max()))
        ax.set_title(f"{self.field} at t = {t:g}")

    def _display(self) -> None:
        from IPython.display import display

        if self._handle is None:
            self._handle = display(self.figure, display_id=True)
        else:
            self._handle.update(self.figure)


def _in_kernel() -> bool:
    """Whether this runs in a Jupyter kernel (IPython with a kernel attached)."""
    ipython = sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None else None
    return getattr(shell, "kernel", None) is not None
