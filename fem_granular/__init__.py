"""fem-granular: finite elements for the Tsimring-Aranson model of vibrated granular layers.

The notebook entry points are :func:`run` (a case to a finished :class:`Run`),
:func:`build` (the mesh, operators, stepper and initial state, to step by hand) and
:func:`load_case`.
"""

from .case import Case, load_case, with_overrides
from .errors import CaseError, InputError, MeshError
from .simulation import Run, RunBlewUp, Simulation, build, run

__all__ = ["Case", "CaseError", "InputError", "MeshError", "Run", "RunBlewUp", "Simulation",
           "build", "load_case", "run", "with_overrides"]
