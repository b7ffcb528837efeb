"""Compare the run folders of two versions of the code, byte for byte.

Run the same short cases with each version into two trees (``A/NAME``, ``B/NAME``), for
instance the main branch unpacked elsewhere (``git archive main | tar -x -C OLD``, then
``PYTHONPATH=OLD fem-granular run ...``) and this checkout::

    for out in A B; do   # once with PYTHONPATH=OLD for A, once without for B
      fem-granular run cases/oscillon_disk.toml -o $out/osc -q --set time.t_end=4.0 \\
        --set output.save_every=1.0 --set mesh.h=2.0
      fem-granular run cases/oscillon_disk.toml -o $out/oscx -q --set time.t_end=4.0 \\
        --set output.save_every=1.0 --set mesh.h=2.0 --set 'output.format="xdmf"'
    done
    python benchmarks/compare_runs.py A B

Every frame, index (``run.pvd``/``run.xdmf``), ``mesh.msh`` and ``mesh.h5`` must be the
same bytes, and ``diagnostics.csv`` the same text but for the ``wall_time`` column. The
files that record the session (``provenance.json``, ``run.log``, ``status.json``, the
lock), ``case.toml`` (it names its folder) and the checkpoints (they hold the wall-clock
time of writing) are left out. Exit status 1 if anything differs.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

#: Files that differ between any two sessions, whatever the code.
SESSION = {"provenance.json", "run.log", "status.json", ".lock", "case.toml"}


def _files(run: Path) -> list[str]:
    return sorted(str(p.relative_to(run)) for p in run.rglob("*")
                  if p.is_file() and not str(p.relative_to(run)).startswith("checkpoints"))


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return [{k: v for k, v in row.items() if k != "wall_time"}
                for row in csv.DictReader(fh)]


def compare(a: Path, b: Path) -> list[str]:
    """What differs between the run folders of ``a`` and those of the same name in ``b``."""
    problems = []
    for run in sorted(p for p in a.iterdir() if p.is_dir()):
        other = b / run.name
        if _files(run) != _files(other):
            problems.append(f"{run.name}: other files ({set(_files(run)) ^ set(_files(other))})")
            continue
        for name in _files(run):
            if name == "diagnostics.csv":
                if _rows(run / name) != _rows(other / name):
                    problems.append(f"{run.name}/{name}: other diagnostics")
            elif name not in SESSION and (run / name).read_bytes() != (other / name).read_bytes():
                problems.append(f"{run.name}/{name}: other bytes")
    return problems


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] in ("-h", "--help"):
        print(f"usage: python {sys.argv[0]} A B\n{__doc__}")
        sys.exit(0 if sys.argv[1:2] in (["-h"], ["--help"]) else 2)
    found = compare(Path(sys.argv[1]), Path(sys.argv[2]))
    print("\n".join(found) or "the same frames, indices, meshes and diagnostics")
    sys.exit(1 if found else 0)
