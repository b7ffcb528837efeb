"""fem-granular: finite elements for the Tsimring-Aranson model of vibrated granular layers.

The notebook entry points are :func:`run` (a case to a finished :class:`Run`),
:func:`build` (the mesh, operators, stepper and initial state, to step by hand),
:func:`steady` (Newton's method on the mesh from a run's frame, and the spectrum),
:func:`continue_branch` (its continuation in a model parameter) and :func:`load_case`.

The names are imported on first use (PEP 562), so that ``import fem_granular`` and the
command line start without loading gmsh, scipy and scikit-fem until a command needs them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .lazy import lazy_names
from .version import __version__

if TYPE_CHECKING:
    from . import steady
    from .branch import SteadyBranch, continue_branch
    from .case import Case, load_case, with_overrides
    from .errors import CaseError, InputError, MeshError
    from .runfolder.view import RunView, open_run
    from .simulation import Run, RunBlewUp, RunIOError, Simulation, build, resume, run
    from .steady import SteadyState, SteadyStateError
    from .trackers import Collect, LivePlot, StopWhenSteady

#: Where each public name is defined; ``__getattr__`` imports it from there on first use.
#: A name that is its home's own name is that module, callable (``steady``).
_HOMES = {
    "Case": "case", "load_case": "case", "with_overrides": "case",
    "CaseError": "errors", "InputError": "errors", "MeshError": "errors",
    "Run": "simulation", "RunBlewUp": "simulation", "RunIOError": "simulation",
    "Simulation": "simulation", "build": "simulation", "resume": "simulation",
    "run": "simulation", "open_run": "runfolder.view", "RunView": "runfolder.view",
    "StopWhenSteady": "trackers", "Collect": "trackers", "LivePlot": "trackers",
    "SteadyState": "steady", "SteadyStateError": "steady", "steady": "steady",
    "SteadyBranch": "branch", "continue_branch": "branch",
}

__all__ = ["Case", "CaseError", "Collect", "InputError", "LivePlot", "MeshError", "Run",
           "RunBlewUp", "RunIOError", "RunView", "Simulation", "SteadyBranch", "SteadyState",
           "SteadyStateError", "StopWhenSteady", "__version__", "build", "continue_branch",
           "load_case", "open_run", "resume", "run", "steady", "with_overrides"]


__getattr__, __dir__ = lazy_names(__name__, _HOMES, __all__)
