"""From a case to a finished run: :func:`build` the pieces, :func:`run` the loop with output.

>>> import fem_granular as fg                                  # doctest: +SKIP
>>> r = fg.run("cases/oscillon_disk.toml", write=False)        # doctest: +SKIP
>>> r.diagnostics["max_abs_psi"][-1], r.psi, r.rho             # doctest: +SKIP
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .case import Case, as_case, case_to_toml
from .containers import Mesh2D, build_mesh
from .controller import BlowUp, Tracker, integrate
from .diagnostics import diagnostics
from .errors import CaseError
from .initial import initial_fields
from .operators import Operators, assemble
from .pde import TsimringAranson
from .state import State
from .stepper import IMEXStepper
from .storage import FrameStore, prepare_folder, write_atomic, write_mesh


def whole_steps(duration: float, dt: float, field_name: str) -> int:
    """``duration / dt`` as a whole number of steps, or a CaseError naming ``field_name``."""
    n = round(duration / dt)
    if n < 1 or abs(n * dt - duration) > 1e-9 * max(duration, dt):
        raise CaseError(
            f"{field_name}: must be a whole number of steps [time] dt = {dt:g}; "
            f"{duration:g} / {dt:g} = {duration / dt:.6g}"
        )
    return n


@dataclass
class Simulation:
    """Everything a run needs before its loop: mesh, operators, PDE, stepper, initial state."""

    case: Case
    mesh: Mesh2D
    ops: Operators
    pde: TsimringAranson
    stepper: IMEXStepper
    state: State
    mass0: float
    n_steps: int
    save_stride: int


def build(case: Case | dict | str | Path) -> Simulation:
    """Mesh the container, assemble the operators, factorize, and set the initial state.

    Parameters
    ----------
    case
        A :class:`~fem_granular.case.Case`, a case dictionary, or the path of a TOML case.
    """
    case = as_case(case)
    n_steps = whole_steps(case.time.t_end, case.time.dt, "[time] t_end")
    save_stride = whole_steps(case.output.save_every, case.time.dt, "[output] save_every")
    mesh = build_mesh(case.container, case.mesh)
    ops = assemble(mesh.points, mesh.triangles)
    pde = TsimringAranson(case.model, ops, shift=case.time.shift)
    stepper = IMEXStepper(pde, case.time.scheme, case.time.dt)
    psi, rho = initial_fields(case, ops)
    state = State.initial(psi, rho)
    return Simulation(case, mesh, ops, pde, stepper, state, ops.integrate(rho), n_steps,
                      save_stride)


@dataclass
class Run:
    """A finished (or stopped) run: its case, mesh, final state and diagnostics.

    Attributes
    ----------
    status
        ``"completed"``, ``"interrupted"`` (Ctrl-C) or ``"blew-up"``.
    diagnostics
        Column name -> array over the saved frames (``fem_granular.diagnostics.COLUMNS``
        and ``wall_time``).
    folder
        The run folder, or ``None`` when nothing was written.
    """

    case: Case
    mesh: Mesh2D
    ops: Operators
    state: State
    status: str
    diagnostics: dict[str, np.ndarray]
    folder: Path | None = None
    message: str = ""
    wall_time: float = 0.0
    frames: list[tuple[float, str]] = field(default_factory=list)

    @property
    def psi(self) -> np.ndarray:
        """Final nodal complex psi."""
        return self.state.psi

    @property
    def rho(self) -> np.ndarray:
        """Final nodal density."""
        return self.state.rho

    @property
    def points(self) -> np.ndarray:
        """Node coordinates (N, 2), in the order of the fields."""
        return self.mesh.points


class RunBlewUp(Exception):
    """A run stopped on a blow-up; ``run`` holds what was kept (the last good state)."""

    def __init__(self, message: str, run: Run) -> None:
        super().__init__(message)
        self.run = run


def run(
    case: Case | dict | str | Path,
    *,
    folder: str | Path | None = None,
    overwrite: bool = False,
    write: bool = True,
    progress: bool = False,
) -> Run:
    """Run a case from t = 0 to ``[time] t_end`` and return the :class:`Run`.

    Parameters
    ----------
    case
        A case, a case dictionary, or the path of a TOML case file.
    folder
        Run folder; defaults to ``[output] folder``.
    overwrite
        Replace an existing run folder (never done silently).
    write
        Write the run folder (VTU frames, PVD, CSV, case, mesh). With ``False`` only the
        returned object holds the results.
    progress
        Show a progress bar with simulated time, steps per second and the time left.

    Raises
    ------
    fem_granular.errors.InputError
        A bad case, mesh or output folder, before anything is written.
    RunBlewUp
        The solution blew up; the last good state was kept (and written).
    """
    sim = build(case)
    case = sim.case
    out = None
    if write:
        out = prepare_folder(Path(folder if folder is not None else case.output.folder),
                             overwrite)
        write_atomic(out / "case.toml", case_to_toml(case))
        write_mesh(out / "mesh.msh", sim.mesh)
    store = FrameStore(out, sim.mesh) if out is not None else None
    rows: list[dict[str, float]] = []
    start = time.perf_counter()

    def save(state: State) -> None:
        row = diagnostics(state, sim.ops, case.model.mu, sim.mass0)
        row["wall_time"] = time.perf_counter() - start
        rows.append(row)
        if store is not None:
            store.write_frame(state, row)

    save(sim.state)
    message = ""
    try:
        state, status = integrate(sim.stepper, sim.state, sim.n_steps,
                                  [Tracker(sim.save_stride, save, last_step=0)], mu=case.model.mu,
                                  progress=progress)
    except BlowUp as err:
        state, status, message = err.state, "blew-up", str(err)
    result = Run(case, sim.mesh, sim.ops, state, status,
                 {k: np.array([r[k] for r in rows]) for k in rows[0]}, out, message,
                 time.perf_counter() - start, store.frames if store else [])
    if status == "blew-up":
        raise RunBlewUp(message, result)
    return result
