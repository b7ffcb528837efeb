"""From a case to a finished run: :func:`build` the pieces, :func:`run` the loop with output.

>>> import fem_granular as fg                                  # doctest: +SKIP
>>> r = fg.run("cases/oscillon_disk.toml", write=False)        # doctest: +SKIP
>>> r.diagnostics["max_abs_psi"][-1], r.psi, r.rho             # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import meshio
import numpy as np

from . import provenance
from .case import Case, as_case, case_to_toml, load_case, with_overrides
from .checkpoint import (
    Checkpointer,
    case_fingerprint,
    load_newest_good,
    mesh_fingerprint,
)
from .controller import BlowUp, Ladder, TimeTracker, integrate, integrate_adaptive
from .diagnostics import diagnostics
from .errors import CaseError
from .initial import density_note, initial_fields
from .lagrange import CurvedMesh, straight
from .meshing import build_mesh
from .noise import PsiNoise, seeded
from .operators import LagrangeOperators, Operators, assemble, assemble_lagrange
from .pde import TsimringAranson
from .runfolder import (
    CASE,
    MAX_FRAMES,
    MESH,
    Frame,
    MemoryRun,
    RunFolder,
    RunFolderError,
    check_disk_space,
    open_log,
    open_run,
    read_provenance,
    read_run_file,
    write_file,
    write_mesh,
    write_provenance,
    write_status,
    write_with,
)
from .runfolder.view import RunReading
from .schemes import SCHEMES
from .state import State
from .stepper import IMEXStepper
from .theory import max_growth_rate
from .triangulation import (
    Mesh2D,
    check_triangulation,
    corner_mesh,
    curved_meshio,
    load_curved_mesh,
    load_mesh,
)

log = logging.getLogger("fem_granular")

def _where(case: Case) -> str:
    return f"{case.source}: " if case.source else ""


#: More steps than this is a typo, not a run (a billion steps take days).
MAX_STEPS = 10**9


def whole_steps(case: Case, duration: float, field_name: str) -> int:
    """``duration / dt`` as a whole number of steps, or a CaseError naming ``field_name``."""
    dt = case.time.dt
    if duration / dt > MAX_STEPS:
        raise CaseError(f"{_where(case)}{field_name}: {duration:g} is {duration / dt:.3g} "
                        f"steps of dt = {dt:g}, more than the {MAX_STEPS:.0e} allowed")
    n = round(duration / dt)
    if n < 1 or abs(n * dt - duration) > 1e-9 * max(duration, dt):
        raise CaseError(
            f"{_where(case)}{field_name}: must be a whole number of time steps; "
            f"{duration:g} / dt = {duration:g} / {dt:g} = {duration / dt:.6g}. Choose a "
            f"value that is a multiple of [time] dt, or a dt that divides it."
        )
    return n


def check_step_size(case: Case) -> None:
    r"""Refuse a dt at which the implicit part would turn a growing mode into a decaying one.

    The implicit operator holds the drive and the shift, so its fastest mode grows at
    :math:`\lambda_I = \max_k \lambda_+(k; \rho_0 = 0) - s`. BDF steps with
    :math:`\Delta t\,\lambda_I` near 1 (SBDF1) or 3/2 (SBDF2) are singular, and beyond that
    they damp what should grow; the scheme's
    :attr:`~fem_granular.schemes.Scheme.max_implicit_growth` keeps well clear of both.
    """
    limit = SCHEMES[case.time.scheme].max_implicit_growth
    rate = max_growth_rate(case.model, rho0=0.0) - case.time.shift
    if case.time.dt * rate > limit:
        raise CaseError(
            f"{_where(case)}[time] dt: {case.time.dt:g} is too large for this drive: the "
            f"implicit part grows at rate {rate:.3g}, and dt * rate must stay below "
            f"{limit:g}, or the scheme damps modes that should grow. Use "
            f"dt <= {limit / rate:.3g}, or a larger [time] shift."
        )


@dataclass
class Simulation:
    """Everything a run needs before its loop: mesh, operators, PDE, stepper, initial state."""

    case: Case
    mesh: Mesh2D
    ops: Operators | LagrangeOperators
    pde: TsimringAranson
    stepper: IMEXStepper
    state: State
    mass0: float
    n_steps: int
    ladder: Ladder | None = None
    #: The curved mesh of the elements of order 2-4 (None for P1): what ``mesh.msh`` holds.
    geometry: CurvedMesh | None = None


def build(case: Case | dict | str | Path, mesh: Mesh2D | CurvedMesh | None = None
          ) -> Simulation:
    """Mesh the container, assemble the operators, and set the initial state.

    Parameters
    ----------
    case
        A :class:`~fem_granular.case.Case`, a case dictionary, or the path of a TOML case.
    mesh
        Use this mesh instead of meshing ``[container]`` with ``[mesh]`` (for example a
        :func:`~fem_granular.triangulation.refined` one, in a convergence study). It must
        cover the container: the initial state is evaluated at its nodes. At ``[mesh]
        order`` 2-4 a :class:`~fem_granular.lagrange.CurvedMesh` of that order (a linear
        mesh is given straight-sided elements of the order).
    """
    case = as_case(case)
    case = dataclasses.replace(case, noise=seeded(case.noise))   # the case.toml records it
    n_steps = whole_steps(case, case.time.t_end, "[time] t_end")
    whole_steps(case, case.output.save_every, "[output] save_every")   # validation only
    check_step_size(case)
    mesh = mesh if mesh is not None else build_mesh(case.container, case.mesh)
    order, geometry = case.mesh.order, None
    if order == 1:
        if isinstance(mesh, CurvedMesh):
            raise CaseError(f"{_where(case)}[mesh] order = 1, but the mesh given has curved "
                            f"elements of order {mesh.geo_order}; set [mesh] order to it.")
        ops = assemble(mesh.points, mesh.triangles)
    else:
        geometry = (mesh if isinstance(mesh, CurvedMesh) and mesh.geo_order == order
                    else straight(mesh.points, mesh.triangles, order))
        ops = assemble_lagrange(geometry, order)
        # the output mesh: the dofs, each element drawn as order^2 triangles
        mesh = check_triangulation(ops.points, ops.triangles, "the element lattice",
                                   renumber=False)
    pde = TsimringAranson(case.model, ops, shift=case.time.shift)
    noise = PsiNoise(case.noise.psi, pde.mass_rho, ops) if case.noise.on else None
    stepper = IMEXStepper(pde, case.time.scheme, case.time.dt, noise)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # the guard reports
        psi, rho = initial_fields(case, ops)
        state = State.initial(psi, rho)
        if noise is not None:
            state = dataclasses.replace(state, rng=noise.start(case.noise))
        reason = pde.check(state.U, state.rho)
    if reason is not None:   # the same guard as every step: never keep a bad state as "good"
        raise CaseError(f"{_where(case)}[initial]: the initial state is not acceptable: "
                        f"{reason}. Choose a smaller [initial] amplitude, or check the "
                        "[initial] file.")
    return Simulation(case, mesh, ops, pde, stepper, state, ops.integral(rho), n_steps,
                      ladder(case), geometry)


def ladder(case: Case) -> Ladder | None:
    """The adaptive step ladder of a case (``None`` for a fixed step).

    From ``dt_min`` (default dt/64) to ``dt_max`` (default 16 dt), capped where the
    implicit part would grow a mode by more than the scheme's
    :attr:`~fem_granular.schemes.Scheme.max_implicit_growth` per step.
    """
    t = case.time
    if t.tol is None:
        return None
    k_min = -round(math.log2(t.dt / (t.dt_min or t.dt / 64)))
    k_max = round(math.log2((t.dt_max or 16 * t.dt) / t.dt))
    rate = max_growth_rate(case.model, rho0=0.0) - t.shift
    while k_max > 0 and t.dt * 2.0**k_max * rate > SCHEMES[t.scheme].max_implicit_growth:
        k_max -= 1
    return Ladder(t.dt, k_min, k_max)


@dataclass(repr=False)
class Run(RunReading):
    """A finished (or stopped) run: its case, mesh, final state and diagnostics; and the
    read API of every run object (:class:`~fem_granular.runfolder.view.RunReading`:
    ``times``, ``frames``, ``frame(k)``, ``field(name)``, from the frames in memory or
    else the run folder's).

    Attributes
    ----------
    status
        ``"completed"``, ``"interrupted"`` (SIGINT), ``"terminated"`` (SIGTERM),
        ``"stopped"`` (a tracker raised StopIteration; ``message`` says why),
        ``"blew-up"`` or ``"io-error"``.
    diagnostics
        Column name -> array over the saved frames (``fem_granular.runfolder.CSV_COLUMNS``).
    folder
        The run folder, or ``None`` when nothing was written.
    files
        ``(t, name)`` of each frame written, ``name`` relative to ``folder``.
    kept
        The saved frames kept in memory (:class:`~fem_granular.runfolder.Frame`: ``t``,
        ``points``, ``triangles``, ``fields``, ``psi``, ``rho``): by default when nothing is
        written. ``frames`` reads the same frames from these or else from the folder.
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
    files: list[tuple[float, str]] = field(default_factory=list)
    kept: list[Frame] = field(default_factory=list)

    def series(self) -> MemoryRun | RunFolder:
        """The frames as the readers take them (render, analysis): those in memory, or
        else the run folder's."""
        if self.kept or self.folder is None:
            rows = [dict(zip(self.diagnostics, values, strict=True))
                    for values in zip(*self.diagnostics.values(), strict=True)]
            return MemoryRun(self.case, self.mesh.points, self.mesh.triangles, rows=rows,
                             frames=self.kept)
        return open_run(self.folder)

    def __repr__(self) -> str:
        # one line: the fields' repr (a notebook shows it) would be megabytes
        return (f"<run {self.folder or 'in memory'}: {self.status} at t = {self.state.t:g}, "
                f"{len(self.diagnostics.get('t', ()))} frames>")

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


class RunStopped(Exception):
    """A run that stopped before its end on a fault; ``run`` holds what was kept."""

    def __init__(self, message: str, run: Run) -> None:
        super().__init__(message)
        self.run = run


class RunBlewUp(RunStopped):
    """A run stopped on a blow-up; ``run`` holds what was kept (the last good state)."""


class RunIOError(RunStopped):
    """A write failed mid-run (full disk, file-size limit, read-only file system);
    ``status.json`` says ``io-error`` and the newest checkpoint is whole."""


def run(
    case: Case | dict | str | Path,
    *,
    folder: str | Path | None = None,
    overwrite: bool = False,
    write: bool = True,
    keep_frames: bool | None = None,
    trackers: Sequence[Callable[[float, State], None] | tuple[float, Callable]] = (),
    progress: bool = False,
    catch_signals: bool = False,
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
        Write the run folder (VTU frames, PVD, CSV, case, mesh, checkpoints). With
        ``False`` only the returned object holds the results.
    keep_frames
        Keep every saved frame in memory as ``Run.kept`` (default: when not writing);
        ``Run.frames`` reads them from the folder otherwise.
    trackers
        Callables ``f(t, state)`` called on each saved frame (every ``[output]
        save_every``), or pairs ``(every, f)`` called whenever the simulated time reaches a
        multiple of ``every`` (which must be a whole number of steps), and on the last
        state. ``state`` is the :class:`~fem_granular.state.State` (``state.psi``,
        ``state.rho``); for a live plot, for instance.
    progress
        Show a progress bar with simulated time, steps per second and the time left.
    catch_signals
        Stop cleanly on SIGINT/SIGTERM (status ``"interrupted"``/``"terminated"``), with
        a final frame and checkpoint; the CLI turns this on.

    Raises
    ------
    fem_granular.errors.InputError
        A bad case, mesh or output folder, before anything is written.
    RunBlewUp
        The solution blew up; the last good state was kept (and written, with a
        checkpoint).
    RunIOError
        A write failed mid-run (a full disk, ...); ``status.json`` says ``io-error``.
    KeyboardInterrupt
        Ctrl-C when ``catch_signals`` is off (in a notebook): raised after the final frame
        and checkpoint are written, so :func:`resume` continues.
    """
    sim = build(case)
    case = sim.case
    watch = _user_trackers(case, trackers)
    keep = not write if keep_frames is None else keep_frames
    if not write:
        return _execute(sim, sim.state, None, [], progress, catch_signals, watch, keep)
    out = RunFolder.create(folder if folder is not None else case.output.folder, overwrite)
    try:
        try:
            n_frames = math.ceil(case.time.t_end / case.output.save_every) + 1
            if n_frames > MAX_FRAMES:
                raise CaseError(f"[output] save_every = {case.output.save_every:g}: the run "
                                f"would save {n_frames} frames, more than the {MAX_FRAMES} "
                                "a run folder holds; save less often.")
            check_disk_space(out.path, n_frames, sim.ops.n_nodes, len(sim.mesh.triangles),
                             sim.stepper.scheme.levels)
        except (RunFolderError, CaseError):
            out.unmake()
            raise
        # the case as run names the folder it was run into
        as_run = with_overrides(case, output={"folder": str(out.path)}) if folder else case
        write_file(out.path, CASE, case_to_toml(as_run))
        _write_run_mesh(out.path, sim)
        out.start(case.output.format, sim.mesh.points, sim.mesh.triangles)
        with _recorded(out.path, "run", sim, sim.state) as record:
            record["status"] = (result := _execute(sim, sim.state, out, [], progress,
                                                   catch_signals, watch, keep)).status
            return result
    except OSError as err:
        raise _unwritable(out.path, err) from err
    finally:
        out.release()


def _user_trackers(case: Case, trackers: Sequence) -> list[TimeTracker]:
    """The :class:`TimeTracker` of each user tracker of :func:`run`."""
    out = []
    for item in trackers:
        every, fn = item if isinstance(item, tuple) else (case.output.save_every, item)
        if not callable(fn):
            raise CaseError(f"trackers: {fn!r} is not callable; give f(t, state) or "
                            "(every, f)")
        if every != case.output.save_every:
            whole_steps(case, every, "trackers: the interval")
        out.append(TimeTracker(every, lambda s, fn=fn: fn(s.t, s)))
    return out


def _run_mesh(sim: Simulation) -> Mesh2D | CurvedMesh:
    """What ``mesh.msh`` holds, and the run's fingerprint is of: the P1 mesh, or the curved
    mesh of the elements of order 2-4."""
    return sim.mesh if sim.geometry is None else sim.geometry


def _write_run_mesh(folder: Path, sim: Simulation) -> None:
    """``mesh.msh``: the P1 mesh in the solver's node order, or at order 2-4 the curved
    mesh of the elements (its nodes are the dofs, in their order), binary, so that a
    resume rebuilds the same operators to the last bit."""
    if sim.geometry is None:
        write_mesh(folder, sim.mesh)
        return
    out = curved_meshio(sim.geometry, corner_mesh(sim.geometry).boundary_edges)
    write_with(folder, MESH, lambda p: meshio.write(p, out, file_format="gmsh22", binary=True))


def resume(folder: str | Path, *, progress: bool = False, catch_signals: bool = False) -> Run:
    """Continue an interrupted run from its newest checkpoint, appending to its frames.

    The case and mesh are read back from the run folder and must be the ones the
    checkpoint was made with (their fingerprints are compared). ``run.pvd`` and
    ``diagnostics.csv`` are rebuilt from what is on disk: frames and rows written after the
    checkpoint are dropped and written again, so none is duplicated; a missing or cut frame
    or row of the checkpoint's own state is written again from it; a missing earlier frame
    is refused. The result is the same, to the last bit, as a run that was never
    interrupted. The folder is locked while the run goes on.

    Raises
    ------
    fem_granular.errors.InputError
        Not a run folder, no checkpoint, a case or mesh that changed since, a run that
        blew up, missing frames, or another process writing the folder.
    RunBlewUp, RunIOError
        As :func:`run`.
    """
    out = RunFolder.locked(folder)
    folder = out.path
    try:
        for left in out.removed:      # of a writer killed mid-file
            log.info("removed %s, left by a writer that was stopped mid-write", left)
        before = out.status()
        if before.get("status") == "blew-up":
            raise RunFolderError(
                f"{folder}: this run blew up at t = {before.get('t', '?')}; resuming would "
                "repeat the same arithmetic and blow up again. Its last good state is kept "
                "as the last frame and checkpoint. Start a new run from that frame "
                "([initial] psi = \"file\", rho = \"file\") with a smaller [time] dt.")
        case = load_case(folder / CASE)
        mesh = (load_mesh(folder / MESH, renumber=False) if case.mesh.order == 1
                else load_curved_mesh(folder / MESH, case.mesh.order))
        state, meta, used, skipped = load_newest_good(folder, len(mesh.points),
                                                      _not_of(case, mesh))
        sim = build(case, mesh=mesh)
        sim.mass0 = meta["mass0"]
        out.start(case.output.format, sim.mesh.points, sim.mesh.triangles)
        rows = out.reopen(state, meta["n_frames"], case.output.save_every,
                          lambda wall: _row(sim, state, wall))
        with _recorded(folder, "resume", sim, state) as record:
            for _, reason in skipped:   # a newer checkpoint was bad: say so, use the older
                log.warning("%s. Resuming from the older checkpoint %s instead.", reason,
                            used.name)
            log.info("resuming after frame %d of %d on disk, from %s", len(rows) - 1,
                     meta["n_frames"], used.name)
            record["status"] = (result := _execute(sim, state, out, rows, progress,
                                                   catch_signals)).status
            return result
    except OSError as err:
        raise _unwritable(folder, err) from err
    finally:
        out.release()


def _unwritable(folder: Path, err: OSError) -> RunFolderError:
    """The error of a write that failed while a run or a resume was being set up (the
    loop records its own as io-error): a read-only folder, a full disk."""
    return RunFolderError(f"{folder}: cannot write the run folder ({err.filename or folder}: "
                          f"{err.strerror or err}); make it writable, or free space, and try "
                          "again.")


def _not_of(case: Case, mesh: Mesh2D | CurvedMesh) -> Callable[[dict], str | None]:
    """For :func:`load_newest_good`: why a checkpoint's metadata are not of a run of
    ``case`` on ``mesh`` (the files of the run folder), or None if they are."""
    case_hash, mesh_hash = case_fingerprint(case), mesh_fingerprint(mesh)

    def why(meta: dict) -> str | None:
        reasons = []
        if meta["case_hash"] != case_hash:
            reasons.append("case.toml differs from the case the checkpoint was made with "
                           f"({_changed_keys(meta['case_toml'], case)})")
        if meta["mesh_hash"] != mesh_hash:
            reasons.append("mesh.msh differs from the mesh the checkpoint was made with")
        if meta["noisy"] != case.noise.on:
            reasons.append("it has no noise generator state for [noise] psi > 0" if
                           case.noise.on else "it holds a noise generator state, and the "
                           "case has no [noise]")
        return "; ".join(reasons) or None

    return why


@contextlib.contextmanager
def _recorded(folder: Path, kind: str, sim: Simulation, start: State) -> Iterator[dict]:
    """One session (a run or a resume) of a run folder: ``run.log`` gets its log, and
    ``provenance.json`` its code, machine and times, and at the end its status (the body
    sets ``record["status"]``; a stop on a fault sets it from the exception)."""
    sessions = read_provenance(folder)
    now = provenance.session(kind, sim.stepper.solver, folder, sim.case)
    handler = open_log(folder)
    level = log.level
    log.addHandler(handler)
    log.setLevel(min(level or logging.INFO, logging.INFO))
    record = {"status": "failed"}
    try:
        if kind == "resume" and sessions:
            changed = provenance.differences(sessions[-1], now)
            if changed:
                log.warning("resuming with other code than the run's last session (%s): "
                            "a resume is bit-identical to an uninterrupted run only with "
                            "the same versions", "; ".join(changed))
        sessions.append(now)
        write_provenance(folder, sessions)
        log.info("%s %s: %s, %d nodes, %d triangles, t = %g to %g, [time] dt = %g (%s)",
                 kind, folder, sim.case.container.describe(), sim.ops.n_nodes,
                 len(sim.mesh.triangles), start.t, sim.case.time.t_end, sim.case.time.dt,
                 sim.case.time.scheme)
        if (note := density_note(sim.case, sim.ops, sim.mass0)) is not None:
            log.info("%s", note)
        yield record
    except KeyboardInterrupt:
        record["status"] = "interrupted"
        raise
    except RunStopped as err:
        record["status"] = err.run.status
        log.info("%s: %s", err.run.status, err)   # main() prints it for the CLI
        raise
    finally:
        now["ended"], now["status"] = provenance.utc_now(), record["status"]
        with contextlib.suppress(OSError):
            write_provenance(folder, sessions)
        log.removeHandler(handler)
        log.setLevel(level)
        handler.close()


def _row(sim: Simulation, s: State, wall_time: float) -> dict:
    """The diagnostics row of a saved state."""
    row = diagnostics(s, sim.ops, sim.case.model.mu, sim.mass0)
    row["dt"] = s.history[0].dt if s.history else sim.case.time.dt
    row["rejected"] = s.control.rejected if s.control is not None else 0
    row["wall_time"] = wall_time
    return row


def _changed_keys(before_toml: str, after: Case) -> str:
    before, now = tomllib.loads(before_toml), tomllib.loads(case_to_toml(after))
    changed = [f"[{sec}] {key}" for sec in sorted(set(before) | set(now)) if sec != "output"
               for key in sorted(set(before.get(sec, {})) | set(now.get(sec, {})))
               if before.get(sec, {}).get(key) != now.get(sec, {}).get(key)]
    out_b, out_n = before.get("output", {}), now.get("output", {})
    changed += [f"[output] {k}" for k in sorted(set(out_b) | set(out_n))
                if k != "folder" and out_b.get(k) != out_n.get(k)]
    return "changed: " + ", ".join(changed) if changed else "formatting only"


class _Latest:
    """Tracker that keeps the newest state it was given: where a run stopped when a write
    failed (the loop itself returns no state then)."""

    def __init__(self, state: State) -> None:
        self.state = state

    def __call__(self, state: State, final: bool = False) -> None:
        self.state = state


def _execute(sim: Simulation, state: State, store: RunFolder | None, rows: list[dict],
             progress: bool, catch_signals: bool, watch: Sequence = (),
             keep: bool = False) -> Run:
    """The loop of :func:`run` and :func:`resume`: frames, diagnostics, checkpoints, status.

    An ``OSError`` from a write (a full disk, a file-size limit, a read-only file system)
    stops the run with status ``io-error``; the newest checkpoint on disk is whole (every
    write is atomic), so :func:`resume` continues once the fault is gone.
    """
    case = sim.case
    start = time.perf_counter() - (rows[-1]["wall_time"] if rows else 0.0)

    record = MemoryRun(case, sim.mesh.points, sim.mesh.triangles, rows=rows, keep=keep,
                       folder=store)

    def row_of(s: State) -> dict:
        return _row(sim, s, time.perf_counter() - start)

    latest = _Latest(state)
    trackers: list = [latest, record.tracker(case.output.save_every, row_of,
                                             last_step=state.step)]
    for tr in watch:
        tr.last_step = state.step
    message = ""
    try:
        if not rows:
            record.append(state, row_of(state))
            for tr in watch:
                tr.handle(state)
        if store is not None:
            case_hash, mesh_hash = case_fingerprint(case), mesh_fingerprint(_run_mesh(sim))
            case_toml = read_run_file(store.path, CASE, "case file")
            trackers.append(Checkpointer(
                store.path, case.output.checkpoint_every or case.output.save_every,
                case.output.checkpoint_wall, lambda: {
                    "dt": case.time.dt, "scheme": case.time.scheme, "mass0": sim.mass0,
                    "n_frames": len(store.entries), "case_hash": case_hash,
                    "mesh_hash": mesh_hash, "case_toml": case_toml}))
            write_status(store.path, status="running", t=state.t, step=state.step)
        trackers += watch
        loop = dict(progress=progress, catch_signals=catch_signals)
        if sim.ladder is None:
            state, status = integrate(sim.stepper, state, sim.n_steps - state.step, trackers,
                                      **loop)
        else:
            state, status = integrate_adaptive(sim.stepper, state, case.time.t_end, sim.ladder,
                                               case.time.tol, trackers,
                                               align=case.output.save_every, **loop)
    except BlowUp as err:
        state, status, message = err.state, "blew-up", str(err)
    except StopIteration as err:   # a user tracker ends the run: save where it stopped
        state, status = latest.state, "stopped"
        message = f"stopped by a tracker at t = {state.t:g}" + (f": {err}" if str(err) else "")
        users = {id(tr) for tr in watch}
        for tr in trackers:
            if id(tr) not in users:      # the frame, the checkpoint: as at any stop
                tr(state, final=True)
    except OSError as err:
        state, status = latest.state, "io-error"      # where the run stopped
        message = (f"writing {err.filename or 'the run folder'} failed: "
                   f"{err.strerror or err}. The newest checkpoint is intact; free space or "
                   f"fix the file system, then continue with: fem-granular resume "
                   f"{store.path if store else ''}")
    if store is not None:
        try:
            write_status(store.path, status=status, t=state.t, step=state.step,
                         message=message)
        except OSError as err:
            message += (f" (status.json could not be updated either: {err.strerror or err}; "
                        "it may still say 'running')")
    result = Run(case, sim.mesh, sim.ops, state, status, record.diagnostics(),
                 store.path if store else None, message, time.perf_counter() - start,
                 store.entries if store else [], record.kept)
    log.info("%s at t = %g after %d steps, %.1f s", status, state.t, state.step,
             result.wall_time)
    if status == "blew-up":
        raise RunBlewUp(message, result)
    if status == "io-error":
        raise RunIOError(message, result)
    if status == "interrupted" and not catch_signals:
        # Ctrl-C in a notebook: stop the cell, after the state was saved
        raise KeyboardInterrupt(
            f"run interrupted at t = {state.t:g}" + (
                f"; its last state is saved: fem_granular.resume({str(store.path)!r})"
                if store is not None else " (nothing was written: write=False)"))
    return result
