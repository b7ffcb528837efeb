"""The analysis live: a tracker that runs the registered measures on a run's states.

>>> import fem_granular as fg                                             # doctest: +SKIP
>>> live = AnalysisTracker("cases/oscillon_disk.toml")                     # doctest: +SKIP
>>> fg.run("cases/oscillon_disk.toml", trackers=[live])                    # doctest: +SKIP
>>> live.rows()[-1]["classification"], live.results[-1][1]["oscillons"]    # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..state import State
from .frame import analyze_frame
from .mesh import GridSampler
from .registry import FrameResult

if TYPE_CHECKING:
    from ..case import Case


class AnalysisTracker:
    """Runs :func:`~fem_granular.analysis.analyze_frame` on the states a run reaches.

    A tracker of :func:`fem_granular.run` (``trackers=[tracker]``, or ``[(every,
    tracker)]``): called as ``tracker(t, state)`` on each saved frame (or every ``every``)
    and on the last state, so with the default interval its results are those of the saved
    frames, without reading them back.

    Parameters
    ----------
    case
        The case that is run (a :class:`~fem_granular.case.Case`, a dict or a TOML path).
    mesh
        The run's output mesh (anything with ``points`` and ``triangles``, such as
        ``fem_granular.build(case).mesh``). Default: the case's own, made on the first call
        (at ``[mesh] order`` 1 the cached mesh; at orders 2-4 the element lattice, which
        assembles the case's operators once more).

    Attributes
    ----------
    results
        ``(t, FrameResult)`` per call, in time order.
    """

    def __init__(self, case: Case | dict | str | Path, mesh: Any = None) -> None:
        from ..case import as_case  # the parser loads the shapes' meshing: only if used

        self.case = as_case(case)
        self.results: list[tuple[float, FrameResult]] = []
        self._mesh = mesh
        self._sampler: GridSampler | None = None

    def _grid(self) -> GridSampler:
        if self._sampler is None:
            mesh = self._mesh if self._mesh is not None else _output_mesh(self.case)
            self._sampler = GridSampler.from_mesh(mesh.points, mesh.triangles,
                                                  self.case.mesh.order)
        return self._sampler

    def __call__(self, t: float, state: State) -> None:
        s = self._grid()
        self.results.append((t, analyze_frame(s.points, s.triangles, state.psi, state.rho,
                                              self.case.container, self.case.model,
                                              sampler=s)))

    def rows(self) -> list[dict[str, Any]]:
        """One row per call: ``t`` and :meth:`FrameResult.row`."""
        return [{"t": t, **r.row()} for t, r in self.results]


def _output_mesh(case: Case) -> Any:
    """The mesh whose nodes a run's states live on (:func:`fem_granular.simulation.build`)."""
    from ..meshing import build_mesh

    if case.mesh.order == 1:
        return build_mesh(case.container, case.mesh)
    # the element lattice, made with the case's operators
    from ..simulation import build

    return build(case).mesh
