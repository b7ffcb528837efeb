"""Running a study on Dask distributed: one task per run, results in one table.

:func:`run_study` sends each :class:`~fem_granular.study.PlannedRun` of a study to a Dask
cluster as one task, :func:`run_one`, which builds the mesh and operators on the worker,
runs the case into its own folder, analyses the last frame and writes ``result.json``
there. The client rewrites ``results.csv`` as each run finishes, so an interrupted study
keeps every finished run, and writes ``results.parquet`` once at the end.

Failure handling
----------------
- A run that raises (bad mesh, blow-up, ...) is a row with ``status = "failed"`` or
  ``"blew-up"`` and its error; the other runs go on.
- A worker that dies (killed, out of memory) is replaced by its nanny and the scheduler
  gives its task to another worker; a task that kills
  ``distributed.scheduler.allowed-failures`` + 1 workers (3 + 1 by default) is recorded as
  failed.
- ``resume=True`` keeps every run whose ``result.json`` says completed and runs the rest.
  A run that was stopped half way continues from its checkpoint if it has one
  (:func:`fem_granular.simulation.resume`), otherwise it starts again from t = 0, also
  one that failed before its folder became a run folder. A failed attempt's traceback is
  kept: its ``error.txt`` moves to ``runs/RUN.error-N.txt`` before the retry, and the
  retry's ``result.json`` records ``attempt`` and ``earlier_errors`` (those files).

Runs are deterministic and single-threaded (Dask's nannies set ``OMP_NUM_THREADS=1``, and
the LocalCluster ``FEM_GRANULAR_THREADS=1``), so a run's fields do not depend on which
worker ran it or how many workers there were.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import socket
import sys
import time
import tomllib
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import provenance
from .analysis import analysis_columns, analyze_run, lumped_mass, write_analysis
from .case import load_case, parse_case
from .checkpoint import list_checkpoints
from .controller import progress_bar
from .errors import InputError
from .extras import needs
from .runfolder import (
    CASE,
    LOCK,
    MESH,
    STUDY_FILES,
    RunLock,
    clear_run_folder,
    is_run_folder,
    read_status,
    write_file,
    write_with,
)
from .safe_read import read_regular
from .simulation import Run, RunBlewUp, resume, run
from .stepper import THREADS_ENV
from .study import PlannedRun, Study, ensemble, parameters, plan
from .triangulation import load_mesh
from .validation import TOML_LIMIT

__all__ = ["StudyError", "StudyResult", "read_results", "result_columns", "run_one",
           "run_study"]

#: The feature that needs the 'study' extra, for its message.
_DASK_USER = "A study on Dask (fem-granular study; fem_granular.parallel)"

#: Columns of ``results.csv`` before the study's parameter columns.
HEAD_COLUMNS = ("run", "container", "shape", "point")
#: After them: of the run, then every analysis column (:func:`result_columns`), then these.
RUN_COLUMNS = ("area", "n_nodes", "status")
TAIL_COLUMNS = ("mass_drift", "t", "steps", "wall_time", "worker", "error", "folder")
RESULT_FILE, ERROR_FILE = STUDY_FILES
PLAN_FILE = "plan.json"


class StudyError(InputError):
    """A study that cannot start or resume (folder exists, plan changed, no cluster)."""


# ------------------------------------------------------------------------ one run (worker)


def result_columns() -> tuple[str, ...]:
    """The columns of ``results.csv`` after the study's parameters: the run's, the analysis
    row of its last frame (every registered measure's, :mod:`fem_granular.analysis`), and
    the run's time, steps, worker and error."""
    return (*RUN_COLUMNS, *analysis_columns(), *TAIL_COLUMNS)


def __getattr__(name: str) -> Any:
    # RESULT_COLUMNS follows the analysis registry: a measure registered later adds columns
    if name == "RESULT_COLUMNS":
        return result_columns()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _analysis_row(folder: Path) -> dict[str, Any]:
    """Analyse the last frame into ``analysis.json``/``.csv`` and return its row, with the
    frame's mass drift, the node count and the area."""
    summary, (row,) = analyze_run(folder, "last")
    write_analysis(folder, summary, [row])
    return {**{k: row[k] for k in analysis_columns()}, "mass_drift": row["mass_drift"],
            "n_nodes": summary["n_nodes"], "area": _area(folder)}


def _area(folder: Path) -> float:
    mesh = load_mesh(folder / MESH, renumber=False)
    return float(lumped_mass(mesh.points, mesh.triangles).sum())


def _start_or_continue(case_toml: str, run_id: str, folder: Path) -> Run | None:
    """Run the case into ``folder``, continuing a stopped attempt where it can."""
    if is_run_folder(folder) and list_checkpoints(folder):
        if read_status(folder).get("status") == "completed":
            return None                    # finished; only the analysis was missing
        return resume(folder)
    if any(p.name != LOCK for p in folder.iterdir()):
        clear_run_folder(folder, STUDY_FILES)   # the study's own unfinished attempt
    case = parse_case(tomllib.loads(case_toml), name=run_id)
    return run(case, folder=folder)


def run_one(case_toml: str, run_id: str, folder: str | Path,
            study: tuple[str, str] | None = None,
            versions: dict[str, str] | None = None) -> dict[str, Any]:
    """Run one case of a study into ``folder`` and return its results row (a Dask task).

    Parameters
    ----------
    case_toml
        The case as TOML (:attr:`~fem_granular.study.PlannedRun.case_toml`).
    run_id
        The run's name (:attr:`~fem_granular.study.PlannedRun.run_id`).
    folder
        Its run folder, on a file system the client can read too.
    study
        The study's name and id (:func:`fem_granular.provenance.study_id`), recorded with
        ``run_id`` in the run's ``provenance.json``.
    versions
        The client's :func:`package_versions`: a worker that runs others (one that joined
        after the check at the start, such as a batch job started later) records the run
        as failed, naming them, instead of running it.

    Returns
    -------
    dict
        The :func:`result_columns` that the run knows (not the study's parameters), also
        written to ``folder/result.json``. Errors do not propagate: they are the row's
        ``status`` (``"failed"``, ``"blew-up"``) and ``error``.

    The task holds the run folder's lock throughout, so that a cancelled task still
    running on a remote worker and its resubmission never write one folder at once: the
    second is recorded as failed, naming the holder.
    """
    folder = Path(folder)
    worker = socket.gethostname() + f":{os.getpid()}"
    if versions is not None and (differ := _version_differences(versions)):
        return {"status": "failed", "folder": str(folder), "worker": worker,
                "error": f"StudyError: this worker runs other versions than the client: "
                         f"{differ}; install the same versions on every worker."}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        lock = RunLock(folder)
    except (OSError, InputError) as err:
        return {"status": "failed", "error": f"{type(err).__name__}: {err}",
                "folder": str(folder), "worker": worker}
    task = (provenance.study_task(*study, run_id) if study is not None
            else contextlib.nullcontext())
    try:
        with task:
            return _run_locked(case_toml, run_id, folder)
    finally:
        lock.release()


def _keep_earlier_errors(folder: Path) -> list[Path]:
    """Before a retry, which clears the run folder: move a failed attempt's ``error.txt`` out
    of it, to ``RUN.error-N.txt`` beside the folder (N = 1, 2, ...: never over an earlier
    one); return every such file of this run, oldest first."""
    def kept(n: int) -> Path:
        return folder.with_name(f"{folder.name}.error-{n}.txt")

    n = 1
    while os.path.lexists(kept(n)):
        n += 1
    if os.path.lexists(folder / ERROR_FILE):
        os.rename(folder / ERROR_FILE, kept(n))      # the lock is held: no one else renames
        n += 1
    return [kept(i) for i in range(1, n)]


def _run_locked(case_toml: str, run_id: str, folder: Path) -> dict[str, Any]:
    existing = folder / RESULT_FILE
    if existing.is_file():
        row = read_result(existing)
        if row.get("status") == "completed":
            return row
        existing.unlink()
    t0 = time.perf_counter()
    row: dict[str, Any] = {"worker": socket.gethostname() + f":{os.getpid()}",
                           "folder": str(folder)}
    earlier = _keep_earlier_errors(folder)
    if earlier:         # result.json records the attempts; their tracebacks stay beside
        row.update(attempt=len(earlier) + 1,
                   earlier_errors=", ".join(p.name for p in earlier))
    try:
        result = _start_or_continue(case_toml, run_id, folder)
        if result is not None:
            row.update(status=result.status, t=result.state.t, steps=result.state.step)
        else:
            row.update(status="completed", t=load_case(folder / CASE).time.t_end)
        row.update(_analysis_row(folder))
    except RunBlewUp as err:
        row.update(status="blew-up", error=str(err), t=err.run.state.t,
                   steps=err.run.state.step)
    except Exception as err:  # a study records every failure and goes on
        row.update(status="failed", error=f"{type(err).__name__}: {err}")
        if folder.is_dir():
            write_file(folder, ERROR_FILE, traceback.format_exc())
    row["wall_time"] = time.perf_counter() - t0
    if folder.is_dir():
        write_file(folder, RESULT_FILE, json.dumps(row, indent=1) + "\n")
    return row


# ------------------------------------------------------------------------ the study (client)


@dataclass
class StudyResult:
    """What :func:`run_study` did.

    Attributes
    ----------
    study
        The study.
    rows
        One dict per run, in plan order, with the columns of :func:`columns`.
    skipped
        Runs already completed before this call (``resume=True``), not run again.
    table
        ``results.csv``; ``parquet`` the Parquet copy (None without pyarrow).
    ensemble
        ``ensemble.csv`` of a ``seeds`` study (:func:`fem_granular.study.ensemble`), else
        None.
    montages, summary
        Images written by :mod:`fem_granular.study_report` (empty/None when ``report``
        was off or nothing completed).
    """

    study: Study
    rows: list[dict[str, Any]]
    skipped: list[str] = field(default_factory=list)
    table: Path | None = None
    parquet: Path | None = None
    ensemble: Path | None = None
    montages: list[Path] = field(default_factory=list)
    summary: Path | None = None
    dashboard: str | None = None

    @property
    def failed(self) -> list[dict[str, Any]]:
        """The rows of runs that did not complete."""
        return [r for r in self.rows if r.get("status") != "completed"]


def columns(study: Study) -> list[str]:
    """The header of ``results.csv``: the run, the study's parameters, the results."""
    return [*HEAD_COLUMNS, *parameters(study), *result_columns()]


def _row(planned: PlannedRun, shape: str, result: dict[str, Any]) -> dict[str, Any]:
    # the folder as the client sees it (a worker may see the shared folder elsewhere)
    return {"run": planned.run_id, "container": planned.container, "shape": shape,
            "point": planned.point, **planned.params, **result,
            "folder": str(planned.folder)}


def _write_csv(study: Study, rows: list[dict[str, Any]], name: str = "results.csv",
               header: list[str] | None = None) -> Path:
    header = columns(study) if header is None else header
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=header, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: "" if r.get(k) is None else r.get(k) for k in header} for r in rows)
    table = study.folder / name
    write_file(table.parent, table.name, buf.getvalue())
    return table


def _write_ensemble(study: Study, rows: list[dict[str, Any]]) -> Path | None:
    """``ensemble.csv``: the mean and spread over the streams of a ``seeds`` study."""
    if not study.seeds or not rows:
        return None
    table = ensemble(study, rows)
    return _write_csv(study, table, "ensemble.csv", list(table[0]))


def _write_parquet(study: Study, rows: list[dict[str, Any]]) -> Path | None:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    data = {k: [None if r.get(k) in (None, "") else r.get(k) for r in rows]
            for k in columns(study)}
    # a column of mixed numbers and text (an odd parameter) is stored as text
    arrays = {}
    for k, values in data.items():
        try:
            arrays[k] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            arrays[k] = pa.array([None if v is None else str(v) for v in values])
    return write_with(study.folder, "results.parquet",
                      lambda path: pq.write_table(pa.table(arrays), path))


def read_results(folder: str | Path) -> list[dict[str, str]]:
    """The rows of a study folder's ``results.csv`` (values as text)."""
    path = Path(folder) / "results.csv"
    if not path.is_file():
        raise StudyError(f"{folder}: no results.csv; not a study folder, or no run finished.")
    try:
        with path.open(newline="") as fh:
            return list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise StudyError(f"{path}: unreadable results table ({err}).") from err


def _read_json(path: Path, what: str, remedy: str) -> dict[str, Any]:
    """A JSON object that a study wrote (``what`` says which), or a StudyError naming the
    file and the ``remedy``: these are written atomically, so a bad one was damaged later."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:       # UnicodeDecodeError is a ValueError
        data, reason = None, f"{type(err).__name__}: {err}"
    else:
        reason = f"a JSON {type(data).__name__}, not an object"
    if not isinstance(data, dict):
        raise StudyError(f"{path}: not a readable {what} ({reason}); it was damaged after "
                         f"it was written. Restore it from a copy, or {remedy}.")
    return data


def read_result(path: Path) -> dict[str, Any]:
    """A run's ``result.json``: a JSON object of numbers, text, booleans and nulls, which
    go into the results table as they are (:class:`StudyError` naming the file if not)."""
    remedy = "remove it to run that run again"
    row = _read_json(path, "study result", remedy)
    for key, value in row.items():
        if value is not None and not isinstance(value, bool | int | float | str):
            raise StudyError(f"{path}: not a study result: {key} holds a JSON "
                             f"{type(value).__name__}, where a number or a text belongs. "
                             f"Restore it from a copy, or {remedy}.")
    return row


def _prepare(study: Study, runs: list[PlannedRun], resume_study: bool) -> None:
    plan_path = study.folder / PLAN_FILE
    wanted = {r.run_id: r.fingerprint for r in runs}
    if plan_path.is_file():
        if not resume_study:
            raise StudyError(f"{study.folder}: a study was already run here; pass --resume "
                             "(resume=True) to finish it, or set [study] folder to a new path.")
        before = _read_json(plan_path, "study plan", "run the study in a new folder")
        for table in (study.folder / "results.csv", study.folder / "results.parquet"):
            if table.exists() and not table.is_file():      # rewritten below: must be a file
                raise StudyError(f"{table}: is not a file, and the study writes its results "
                                 "table there; remove or rename it, then resume.")
        changed = sorted(k for k in wanted.keys() | before.keys()
                         if wanted.get(k) != before.get(k))
        if changed:
            raise StudyError(f"{study.folder}: refusing to resume: the study file changed "
                             f"since it started ({len(changed)} runs differ, e.g. "
                             f"{', '.join(changed[:3])}). Restore it, or use a new folder.")
        return
    if study.folder.exists() and any(study.folder.iterdir()):
        raise StudyError(f"{study.folder}: the folder exists and is not empty; set [study] "
                         "folder to a new path.")
    (study.folder / "runs").mkdir(parents=True, exist_ok=True)
    write_file(plan_path.parent, plan_path.name, json.dumps(wanted, indent=1) + "\n")
    if study.source:
        # read again (its validated copy is in memory): bounded, a regular file only
        write_file(study.folder, "study.toml",
                   read_regular(study.source, "study file", TOML_LIMIT, follow=True))


def _completed(planned: PlannedRun) -> dict[str, Any] | None:
    path = planned.folder / RESULT_FILE
    if not path.exists():
        return None
    row = read_result(path)             # a folder there is refused, not run again
    return row if row.get("status") == "completed" else None


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


#: Packages whose versions the workers must share with the client: different ones give
#: different arithmetic (or fail to unpickle the tasks).
SAME_VERSIONS = ("fem-granular", "numpy", "scipy", "scikit-fem", "meshio", "gmsh")


def package_versions() -> dict[str, str]:
    """This process's versions of :data:`SAME_VERSIONS` (run on every worker, too)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in SAME_VERSIONS:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "missing"
    return out


def _version_differences(client: dict[str, str]) -> str:
    """The packages of :data:`SAME_VERSIONS` whose versions here differ from ``client``'s,
    as ``"numpy 1.26.4 (client 2.1.0); ..."`` (empty if none)."""
    here = package_versions()
    return "; ".join(f"{name} {here[name]} (client {client.get(name)})"
                     for name in SAME_VERSIONS if here[name] != client.get(name))


def check_versions(client: Any) -> None:
    """Refuse a cluster whose workers run other versions than the client.

    Dask's own check (``get_versions(check=True)``: Python, dask, distributed, msgpack,
    cloudpickle, ...) and the same for :data:`SAME_VERSIONS` on every worker.

    Raises
    ------
    StudyError
        Naming each worker and package that differs.
    """
    try:
        client.get_versions(check=True)
    except ValueError as err:
        raise StudyError(f"the Dask workers do not match this client: {err}") from None
    here = package_versions()
    differ = [f"{worker}: {name} {v.get(name)} (here {here[name]})"
              for worker, v in client.run(package_versions).items()
              for name in SAME_VERSIONS if v.get(name) != here[name]]
    if differ:
        raise StudyError("the Dask workers run other versions than this client, so their "
                         "runs would not repeat here: " + "; ".join(differ[:6]) +
                         ". Install the same versions on the workers.")


def _connect(scheduler: str | None, n_workers: int | None, memory_limit: str | None,
             log: Callable[[str], None]):
    """A Dask client: on ``scheduler``'s cluster, or on a new LocalCluster."""
    with needs("study", _DASK_USER):
        from dask.system import CPU_COUNT
        from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as err:
            raise StudyError(f"cannot reach the Dask scheduler at {scheduler} ({err}); start "
                             "it with `dask scheduler` and its workers with `dask worker "
                             f"{scheduler}`.") from None
        check_versions(client)
        return client, None
    # dask's count respects cgroup limits and CPU affinity, unlike os.cpu_count()
    n = n_workers if n_workers is not None else CPU_COUNT
    log(f"starting a LocalCluster with {n} single-threaded workers"
        + (f" of {memory_limit} each" if memory_limit else ""))
    # one solver thread per run: the workers already fill the cores
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           dashboard_address=":0", env={THREADS_ENV: "1"},
                           memory_limit=memory_limit or "auto")
    return Client(cluster), cluster


def run_study(study: Study, *, scheduler: str | None = None, client: Any = None,
              n_workers: int | None = None, memory_limit: str | None = None,
              worker_folder: str | Path | None = None, resume: bool = False,
              progress: bool = False, report: bool = True,
              log: Callable[[str], None] = _stderr) -> StudyResult:
    """Run every run of a study on Dask, one task per run, and tabulate the results.

    Parameters
    ----------
    study
        A :class:`~fem_granular.study.Study` (:func:`~fem_granular.study.load_study`).
    scheduler
        Address of a running Dask scheduler (``tcp://host:8786``); its workers need
        fem-granular installed and the study folder on a shared file system. Default: a
        new LocalCluster of ``n_workers`` single-threaded worker processes.
    client
        An existing ``distributed.Client`` to use instead (a notebook's).
    n_workers
        Workers of the LocalCluster; default the cores this process may use
        (``dask.system.CPU_COUNT``, which respects cgroups and CPU affinity).
    memory_limit
        Memory of each LocalCluster worker, e.g. ``"4GB"`` (default: Dask's ``"auto"``,
        the machine's memory shared equally); a worker past it is restarted and its run
        recorded as failed.
    worker_folder
        The study folder as the workers see it, when the shared file system is mounted
        at another path there than on the client (a cluster): each run's folder is passed
        to its task below this path instead of ``study.folder``.
    resume
        Continue the study in ``study.folder``: completed runs are kept, the others run.
        Without it an existing study folder is an error.
    progress
        A progress bar counting runs.
    report
        Draw the montages and the summary plot at the end
        (:func:`fem_granular.study_report.report`).
    log
        Where the dashboard link and notes go (default standard error).

    Returns
    -------
    StudyResult

    Raises
    ------
    StudyError
        The study folder is taken, the plan changed since, or no cluster is reachable.
    KeyboardInterrupt
        After cancelling the runs in flight; ``results.csv`` holds the finished ones and
        ``resume=True`` continues.
    """
    runs = plan(study)
    _prepare(study, runs, resume)
    shapes = {c.label: c.spec.shape for c in study.containers}
    results: dict[str, dict[str, Any]] = {}
    skipped = []
    for planned in runs:
        done = _completed(planned) if resume else None
        if done is not None:
            results[planned.run_id] = _row(planned, shapes[planned.container], done)
            skipped.append(planned.run_id)
    todo = [r for r in runs if r.run_id not in results]
    if skipped:
        log(f"resuming: {len(skipped)} of {len(runs)} runs already completed, "
            f"{len(todo)} to run")

    def ordered() -> list[dict[str, Any]]:
        return [results[r.run_id] for r in runs if r.run_id in results]

    dashboard = None
    if todo:
        study_id = provenance.study_id({r.run_id: r.fingerprint for r in runs})
        dashboard = _run_tasks(study, study_id, todo, shapes, results, ordered, scheduler,
                               client, n_workers, memory_limit, worker_folder, progress, log)
    rows = ordered()
    out = StudyResult(study, rows, skipped, _write_csv(study, rows), _write_parquet(study, rows),
                      _write_ensemble(study, rows), dashboard=dashboard)
    if report:
        from .study_report import report as draw

        out.montages, out.summary = draw(study, out.rows)
    return out


def _run_tasks(study: Study, study_id: str, todo: list[PlannedRun], shapes: dict[str, str],
               results: dict[str, dict[str, Any]], ordered: Callable[[], list[dict]],
               scheduler: str | None, client: Any, n_workers: int | None,
               memory_limit: str | None, worker_folder: str | Path | None, progress: bool,
               log: Callable[[str], None]) -> str | None:
    with needs("study", _DASK_USER):
        from distributed import as_completed

    if client is not None:
        check_versions(client)        # a client of the caller's cluster: checked as --scheduler
    own_client, cluster = (client, None) if client is not None else \
        _connect(scheduler, n_workers, memory_limit, log)

    def on_worker(folder: Path) -> str:
        if worker_folder is None:
            return str(folder)
        return str(Path(worker_folder) / folder.relative_to(study.folder))

    dashboard = getattr(own_client, "dashboard_link", None)
    if dashboard:
        log(f"Dask dashboard: {dashboard}")
    by_key = {}
    futures = []
    versions = package_versions()
    for planned in todo:
        fut = own_client.submit(run_one, planned.case_toml, planned.run_id,
                                on_worker(planned.folder), (study.name, study_id), versions,
                                key=f"fem-granular-{planned.run_id}-"
                                f"{planned.fingerprint[:12]}-{time.time_ns()}", pure=False)
        by_key[fut.key] = planned
        futures.append(fut)
    bar = progress_bar(progress, total=len(todo), unit="run", desc=study.name, file=sys.stderr)
    try:
        for fut in as_completed(futures):
            planned = by_key[fut.key]
            try:
                result = fut.result()
            except Exception as err:   # the task killed its workers (KilledWorker), ...
                result = {"status": "failed", "error": f"{type(err).__name__}: {err}",
                          "folder": str(planned.folder)}
            results[planned.run_id] = _row(planned, shapes[planned.container], result)
            _write_csv(study, ordered())      # as each run ends; Parquet once, at the end
            bar.update()
            bar.set_postfix_str(f"{planned.run_id}: {result.get('status')}")
    except KeyboardInterrupt:
        own_client.cancel(futures)
        log(f"interrupted: {len(results)} runs recorded in {study.folder / 'results.csv'}; "
            "continue with --resume")
        raise
    finally:
        bar.close()
        if client is None:
            own_client.close()
        if cluster is not None:
            cluster.close()
    return dashboard
