"""Pictures of a study: a montage per parameter point and one summary plot.

- ``montages/<point>.png``: the last frame of every container at that point, side by side
  at their relative sizes, in one field and on ONE colour scale shared by every montage of
  the study (so that shades compare across points as well as across containers).
- ``summary.png``: a table of coloured cells, a row per point and a column per container;
  the colour is the pattern class of the last frame
  (:data:`fem_granular.analysis.CLASSES`), the text the class, k*/k_c and, for oscillons
  on flat (``localized``, ``chain``), their count.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Rectangle

from .analysis import CLASSES
from .inline import InlineFigure
from .render import color_limits, montage
from .runfolder import open_run
from .study import Study, point_labels, safe_label

__all__ = ["CLASS_COLORS", "report", "summary_figure"]

#: Colour of each pattern class in the summary plot (and grey for a run that failed):
#: oscillons on flat in oranges (a chain darker), the cellular classes in green to red.
CLASS_COLORS = dict(zip(CLASSES, ("#f0f0f0", "#c6dbef", "#fdae6b", "#e6550d", "#74c476",
                                  "#6baed6", "#9e9ac8", "#fb6a4a"), strict=True))
FAILED_COLOR = "#969696"
#: The classes whose cells show the oscillon count.
COUNTED = ("localized", "chain")


def _number(value: Any) -> float | None:
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def summary_figure(study: Study, rows: list[dict[str, Any]]) -> Figure:
    """The class / oscillon-count table of a study (module docstring)."""
    points = point_labels(study)
    labels = [c.label for c in study.containers]
    by_cell = {(r["container"], r["point"]): r for r in rows}
    fig = InlineFigure(figsize=(1.6 + 1.5 * len(labels), 1.3 + 0.75 * len(points)))
    ax = fig.add_subplot()
    for i, point in enumerate(points):
        for j, label in enumerate(labels):
            r = by_cell.get((label, point), {})
            done = r.get("status") == "completed"
            cls = r.get("classification") if done else None
            color = CLASS_COLORS.get(cls, FAILED_COLOR)
            ax.add_patch(Rectangle((j, i), 1, 1, facecolor=color, edgecolor="white",
                                   linewidth=2))
            if done:
                ratio = _number(r.get("k_ratio"))
                # a count describes oscillons on flat; in a cellular pattern it is just
                # the number of its brightest cells
                text = cls + (f"\nn = {r.get('n_oscillons')}" if cls in COUNTED else "")
                text += f"\nk*/kc = {ratio:.2f}" if ratio is not None else ""
            else:
                text = r.get("status", "not run")
            ax.text(j + 0.5, i + 0.5, text, ha="center", va="center", fontsize=7)
    ax.set_xlim(0, len(labels))
    ax.set_ylim(len(points), 0)
    ax.set_xticks(np.arange(len(labels)) + 0.5, labels, rotation=20, fontsize=8)
    ax.set_yticks(np.arange(len(points)) + 0.5, points, fontsize=7)
    ax.tick_params(length=0)
    for side in ax.spines.values():
        side.set_visible(False)
    ax.set_title(f"study {study.name}: pattern class and oscillon count of the last frame",
                 fontsize=9)
    used = sorted({r.get("classification") for r in rows if r.get("status") == "completed"}
                  - {None}, key=CLASSES.index)
    handles = [Patch(facecolor=CLASS_COLORS[c], label=c) for c in used]
    if any(r.get("status") != "completed" for r in rows):
        handles.append(Patch(facecolor=FAILED_COLOR, label="not completed"))
    if handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7,
                  frameon=False)
    fig.tight_layout()
    return fig


def _shared_limits(study: Study, folders: list[Path]) -> tuple[float, float]:
    arrays = []
    for folder in folders:
        run = open_run(folder)
        arrays.append(run.frame(len(run) - 1).fields[study.field])
    return color_limits(study.field, arrays)


def report(study: Study, rows: list[dict[str, Any]], *, size: int = 360
           ) -> tuple[list[Path], Path | None]:
    """Write the montages and ``summary.png`` of a study into its folder.

    Parameters
    ----------
    study
        The study.
    rows
        Its results (:attr:`fem_granular.parallel.StudyResult.rows`).
    size
        Pixels of the largest container's longer side in a montage.

    Returns
    -------
    (montages, summary)
        The montage files (one per point with a completed run) and the summary plot.
    """
    # rows come in plan order, so each montage has the containers in study order
    by_point: dict[str, list[tuple[str, Path]]] = {}
    for r in rows:
        if r.get("status") == "completed":
            by_point.setdefault(r["point"], []).append((r["container"], Path(r["folder"])))
    if not by_point:
        return [], None
    clim = _shared_limits(study, [f for items in by_point.values() for _, f in items])
    out_dir = study.folder / "montages"
    out_dir.mkdir(exist_ok=True)
    montages = []
    for point, items in by_point.items():
        pic = montage([f for _, f in items], out_dir / f"{safe_label(point)}.png",
                      field=study.field, titles=[label for label, _ in items], clim=clim, size=size)
        montages.append(pic.path)
    fig = summary_figure(study, rows)
    summary = study.folder / "summary.png"
    FigureCanvasAgg(fig).print_png(str(summary))
    return montages, summary
