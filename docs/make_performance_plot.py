"""The py-pde / fem-granular cost ratio against resolution, from vs_pypde.py's --json output.

    python docs/make_performance_plot.py docs/data/vs_pypde_2026-12-18.json \\
        [docs/data/vs_pypde_oscillon_quick_2026-12-18.json ...] -o docs/img/vs_pypde_ratio.png

Each summary row (task, grid, fem-granular's and py-pde's CPU seconds per unit simulated
time at matched accuracy) is one point; a later file's row replaces an earlier one's for
the same task and grid (a re-run with a wider search). The performance targets (10x at
129^2, 50x at 513^2) are drawn as open markers.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

TARGETS = {128: 10.0, 512: 50.0}


def ratios(paths: list[Path]) -> dict[str, dict[int, float]]:
    """task -> grid intervals n -> py-pde CPU / fem-granular CPU per unit time."""
    out: dict[str, dict[int, float]] = {}
    for path in paths:
        for row in json.loads(path.read_text())["summary"]:
            out.setdefault(row["task"], {})[row["n"]] = (row["pypde"]["cpu_per"]
                                                         / row["ours"]["cpu_per"])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("json", nargs="+", type=Path)
    p.add_argument("-o", "--output", type=Path, default=Path("docs/img/vs_pypde_ratio.png"))
    args = p.parse_args()
    fig = Figure(figsize=(5.2, 3.6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for task, points in sorted(ratios(args.json).items()):
        n = sorted(points)
        ax.plot([(k + 1) ** 2 for k in n], [points[k] for k in n], "o-", label=task)
        for k in n:
            ax.annotate(f"{points[k]:.3g}x", ((k + 1) ** 2, points[k]),
                        textcoords="offset points", xytext=(6, -3), fontsize=8)
    ax.plot([(k + 1) ** 2 for k in TARGETS], list(TARGETS.values()), "k^", mfc="none",
            label="target")
    ax.set(xscale="log", yscale="log", xlabel="unknowns per field",
           ylabel="py-pde / fem-granular CPU",
           title="cost at matched accuracy, 2-core EPYC, 2026-12-18")
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.legend(fontsize=8)
    fig.tight_layout()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=110)
    print(args.output)


if __name__ == "__main__":
    main()
