"""Plots of a run's diagnostics over time (matplotlib, drawn without a display).

The figure is made with :class:`matplotlib.figure.Figure` and the Agg canvas directly, not
through ``pyplot``, so it works on a machine with no display and leaves the backend of a
notebook alone.

>>> from fem_granular.plots import plot_diagnostics, diagnostics_figure  # doctest: +SKIP
>>> plot_diagnostics("runs/oscillon_disk", "diagnostics.png")            # doctest: +SKIP
>>> fig = diagnostics_figure("runs/oscillon_disk")                       # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .destination import destination
from .errors import InputError
from .inline import InlineFigure
from .runfolder import CSV, IMAGES, RunFolderError, checked_path, read_diagnostics
from .runfolder.view import as_record

__all__ = ["DiagnosticsError", "diagnostics_figure", "plot_diagnostics"]

#: The columns each panel draws (fem_granular.diagnostics.COLUMNS).
PANELS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("relative mass drift", ("mass_drift",)),
    ("largest |ψ|", ("max_abs_psi",)),
    ("density extremes", ("min_rho", "max_rho")),
    ("L2 norms", ("l2_psi", "l2_rho_dev")),
)
LABELS = {"mass_drift": "(M − M₀) / M₀", "max_abs_psi": "max |ψ|", "min_rho": "min ρ",
          "max_rho": "max ρ", "l2_psi": "‖ψ‖", "l2_rho_dev": "‖ρ − μ‖"}
IMAGE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


class DiagnosticsError(InputError):
    """The run folder has no usable diagnostics table."""


def _table(run: object) -> dict[str, np.ndarray]:
    """The diagnostics of a run folder's path, or of any run object (in memory too)."""
    if not isinstance(run, str | Path):
        try:
            table = as_record(run, "diagnostics_figure").diagnostics()
        except RunFolderError as err:
            raise DiagnosticsError(str(err)) from None
        return _complete(table, "the run")
    folder = checked_path(run, "run folder")
    hint = "give a folder written by `fem-granular run`, such as runs/oscillon_disk"
    if not folder.is_dir():
        what = "is a file, not" if folder.exists() else "no such"
        raise DiagnosticsError(f"{folder}: {what} run folder; {hint}.")
    csv = folder / CSV
    if not csv.is_file():
        raise DiagnosticsError(f"{folder}: has no diagnostics.csv; {hint}.")
    try:
        table = read_diagnostics(folder)
    except RunFolderError as err:
        raise DiagnosticsError(f"{csv}: cannot be read as a diagnostics table ({err}).") from err
    return _complete(table, str(csv))


def _complete(table: dict[str, np.ndarray], where: str) -> dict[str, np.ndarray]:
    """``table``, if it has rows and every column the panels draw."""
    needed = {"t", *(c for _, cols in PANELS for c in cols)}
    missing = sorted(needed - set(table))
    if not table or missing:
        raise DiagnosticsError(f"{where}: " + ("has no rows." if not table else
                               f"lacks the column(s) {', '.join(missing)}."))
    return table


def _folder(run: object) -> Path:
    """The run folder of a path or a run object, where its pictures go by default."""
    if isinstance(run, str | Path):
        return Path(run)
    try:
        folder = as_record(run, "plot_diagnostics").path
    except RunFolderError as err:
        raise DiagnosticsError(str(err)) from None
    if folder is None:
        raise DiagnosticsError("plot_diagnostics: the run was kept in memory, so it has no "
                               "folder to put its picture in; give out=\"diagnostics.png\".")
    return folder


def _name(run: object) -> str:
    """The default title: the run folder's name, or the case's for a run in memory."""
    if isinstance(run, str | Path):
        return Path(run).resolve().name
    record = as_record(run, "diagnostics_figure")
    return record.path.resolve().name if record.path is not None else record.case().name


def diagnostics_figure(run_folder: object, *, title: str | None = None) -> Figure:
    """A 2x2 figure of the diagnostics of a run against time.

    Panels: the relative mass drift (M - M0)/M0 (round-off sized for this scheme), the
    largest |psi|, the smallest and largest density, and the L2 norms of psi and of
    rho - mu (fem_granular.diagnostics).

    Parameters
    ----------
    run_folder : str, Path or a run
        A run folder holding ``diagnostics.csv``, or any run object: the result of
        ``fem_granular.run`` (also with ``write=False``), ``fem_granular.open_run(folder)``.
    title : str, optional
        Figure title; default the folder's name (in memory: the case's).

    Returns
    -------
    matplotlib.figure.Figure
        With an Agg canvas attached (``fig.savefig`` works with no display).

    Raises
    ------
    DiagnosticsError
        No such folder, no ``diagnostics.csv``, a table without rows or columns, or an
        object that is not a run (one paragraph, naming its type).
    """
    table = _table(run_folder)
    t = table["t"]
    fig = InlineFigure(figsize=(9.0, 6.0), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    for ax, (name, columns) in zip(axes.flat, PANELS, strict=True):
        for col in columns:
            ax.plot(t, table[col], marker="." if len(t) < 60 else None, label=LABELS[col])
        ax.set_title(name)
        ax.grid(True, alpha=0.3)
        if len(columns) > 1:
            ax.legend(loc="best", fontsize="small")
        else:
            ax.set_ylabel(LABELS[columns[0]])
    axes[0, 0].ticklabel_format(axis="y", style="sci", scilimits=(-3, 3))
    for ax in axes[1]:
        ax.set_xlabel("t")
    fig.suptitle(title if title is not None else _name(run_folder))
    return fig


def plot_diagnostics(run_folder: object, out: str | Path | None = None, *,
                     dpi: int = 100) -> Path:
    """Write the diagnostics figure of a run (:func:`diagnostics_figure`) to a file.

    Parameters
    ----------
    run_folder : str, Path or a run
        A run folder holding ``diagnostics.csv``, or any run object (as
        :func:`diagnostics_figure`).
    out : str or Path, optional
        The image to write (``.png``, ``.pdf``, ``.svg``, ...); its folder is created.
        Default: ``RUN/images/diagnostics.png`` (a run in memory needs ``out``).
    dpi : int
        Resolution of raster images (the figure is 9 x 6 inches).

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    DiagnosticsError
        A bad run folder or diagnostics table, or an unknown image type.
    """
    path = Path(out) if out is not None else _folder(run_folder) / IMAGES / "diagnostics.png"
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        raise DiagnosticsError(f"{path}: unknown image type {path.suffix or '(none)'!r}; "
                               f"give a file name ending in {', '.join(IMAGE_SUFFIXES)}.")
    dest = destination("image file", path, replace=True, make_folders=True)
    fig = diagnostics_figure(run_folder)
    return dest.write_with(lambda file: fig.savefig(file, dpi=dpi))
