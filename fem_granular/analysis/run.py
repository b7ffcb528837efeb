"""The analysis of a run folder: its frames' results, ``analysis.json`` and ``analysis.csv``."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from ..destination import Destination, destination
from ..errors import InputError
from ..runfolder import RunFolder, RunFolderError, open_run, select_frames
from ..theory import supercriticality, threshold
from .frame import analyze_frame
from .mesh import GridSampler
from .registry import FrameResult, analysis_columns


class AnalysisError(InputError):
    """An output path that the analysis cannot write to."""


def row_keys() -> tuple[str, ...]:
    """Columns of ``analysis.csv``: ``frame``, ``t``, every measure's, ``mass_drift``."""
    return ("frame", "t", *analysis_columns(), "mass_drift")


def analysed_frames(folder: str | Path | RunFolder, frames: str | int | Sequence[int] = "all"
                    ) -> Iterator[tuple[float, FrameResult, np.ndarray, np.ndarray,
                                   GridSampler]]:
    """The selected frames of a run folder with their :func:`analyze_frame` results.

    Parameters
    ----------
    folder
        A run folder, or one opened with :func:`fem_granular.runfolder.open_run`.
    frames
        ``"all"`` (in time order), ``"last"``, ``"first"``, a frame number or a list of them
        (:func:`fem_granular.runfolder.select_frames`).

    Yields
    ------
    (t, result, psi, rho, sampler)
        The frame's time, its analysis, its nodal fields, and the grid sampler (built once
        for the run; ``sampler.mass`` is the lumped mass).
    """
    run = folder if isinstance(folder, RunFolder) else open_run(folder)
    case = run.case()
    sampler = None
    for k in select_frames(len(run), frames):
        fr = run.frame(k)
        if sampler is None:
            sampler = _sampler(fr, case.mesh.order, run.files[k])
        elif len(fr.points) != len(sampler.points):
            raise RunFolderError(f"{run.files[k]}: has {len(fr.points)} nodes, the first "
                                 f"frame analysed has {len(sampler.points)}; inconsistent run.")
        yield fr.t, analyze_frame(fr.points, fr.triangles, fr.psi, fr.rho, case.container,
                                  case.model, sampler=sampler), fr.psi, fr.rho, sampler


def _sampler(frame, order: int, name) -> GridSampler:
    """The sampler of a frame of a run of element ``order``."""
    try:
        return GridSampler.from_mesh(frame.points, frame.triangles, order)
    except ValueError as err:
        raise RunFolderError(f"{name}: {err}, which the case's [mesh] order = {order} "
                             "needs; the frame is not this run's.") from None


def analyze_run(folder: str | Path, frames: str | int | Sequence[int] = "all"
                ) -> tuple[dict, list[dict]]:
    """Analyse the frames of a run folder.

    Parameters
    ----------
    folder
        A run folder (``run.pvd``, ``frames/``, ``case.toml``, ``diagnostics.csv``).
    frames
        ``"all"``, ``"last"``, ``"first"``, a frame number or a list of them
        (:func:`fem_granular.runfolder.select_frames`).

    Returns
    -------
    (summary, rows)
        ``summary``: the :func:`analyze_frame` result of the last selected frame, with
        ``folder``, ``frame``, ``t``, ``frames_analysed``, ``gamma_c``,
        ``epsilon``, ``mass_drift`` (that frame's, from ``diagnostics.csv``) and
        ``max_abs_mass_drift`` (over the whole run). ``rows``: one dict per selected frame
        with the keys :func:`row_keys`.

    Raises
    ------
    fem_granular.errors.InputError
        Not a run folder, a bad frame selection, or an unreadable frame or case.
    """
    folder = Path(folder)
    run = open_run(folder)
    case = run.case()
    ks = select_frames(len(run), frames)
    diag = run.diagnostics()
    times = diag.get("t", np.array([]))
    drift = diag.get("mass_drift", np.array([]))
    rows: list[dict] = []
    for k, (t, result, _, _, _) in zip(ks, analysed_frames(run, ks), strict=True):
        match = np.flatnonzero(np.abs(times - t) <= 1e-9 * max(1.0, abs(t)))
        rows.append({"frame": k, "t": t, **result.row(),
                     "mass_drift": float(drift[match[0]]) if match.size else None})
    summary = {"folder": str(folder), "frame": ks[-1], "t": rows[-1]["t"],
               "frames_analysed": len(ks), "gamma_c": threshold(case.model).gamma_c,
               "epsilon": supercriticality(case.model), **result.to_json(),
               "mass_drift": rows[-1]["mass_drift"],
               "max_abs_mass_drift": float(np.abs(drift).max()) if drift.size else None}
    return summary, rows


def analysis_destinations(folder: str | Path,
                          out: str | Path | None = None) -> tuple[Destination, Destination]:
    """Where :func:`write_analysis` writes, checked (before the analysis, by the CLI): the
    JSON file (``RUN/analysis.json`` by default, or ``out``, which must end in ``.json``)
    and the CSV beside it. Their folder must exist and be writable; earlier files of
    these names are replaced, links and folders there refused.

    Raises
    ------
    AnalysisError, OutputError
        A name that does not end in .json, or an unusable destination.
    """
    path = Path(out) if out is not None else Path(folder) / "analysis.json"
    if path.suffix.lower() != ".json":
        raise AnalysisError(f"{path}: the output must be a .json file (the CSV goes beside "
                            "it with the suffix .csv).")
    what = "-o" if out is not None else "analysis file"
    return (destination(what, path, replace=True),
            destination(what, path.with_suffix(".csv"), replace=True))


def write_analysis(folder: str | Path, summary: dict, rows: list[dict],
                   out: str | Path | None = None) -> tuple[Path, Path]:
    """Write ``analysis.json`` (the summary) and ``analysis.csv`` (the rows), atomically.

    Parameters
    ----------
    folder
        The run folder: the default place of both files.
    summary, rows
        As :func:`analyze_run` returns them.
    out
        A ``.json`` path instead; the CSV goes beside it with the suffix ``.csv``
        (:func:`analysis_destinations`).

    Returns
    -------
    (json_path, csv_path)
    """
    json_dest, csv_dest = analysis_destinations(folder, out)
    buf = io.StringIO()
    keys = row_keys()
    writer = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: "" if r[k] is None else r[k] for k in keys} for r in rows)
    return (json_dest.write(json.dumps(summary, indent=1) + "\n"),
            csv_dest.write(buf.getvalue()))
