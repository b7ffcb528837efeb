"""Storage: the run folder, its VTU frames, the PVD index and the diagnostics table.

A run folder holds::

    case.toml          the case as run (every default filled in)
    mesh.msh           the mesh in the node order of the frames (Gmsh 2.2, "wall" lines tagged)
    frames/frame_NNNNNN.vtu   one VTU file per saved frame: re_psi, im_psi, abs_psi, rho
    run.pvd            the time series index that ParaView and pyvista open
    diagnostics.csv    one row per saved frame (CSV_COLUMNS)
    status.json        running / completed / interrupted / terminated / blew-up, t, step
    checkpoints/       the last two checkpoints (fem_granular.checkpoint)

Every file that is rewritten (the PVD index) goes through a temporary file and a rename,
so an interrupted run never leaves it half written.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

from .containers import Mesh2D
from .diagnostics import COLUMNS
from .errors import InputError
from .state import State, on_grid

MARKERS = ("case.toml", "run.pvd")
#: The diagnostics of a state, then the step that led to it, the steps rejected so far by
#: the adaptive controller, and the wall time since the start of the run.
CSV_COLUMNS = (*COLUMNS, "dt", "rejected", "wall_time")


class RunFolderError(InputError):
    """The output folder exists already, or cannot be used."""


def prepare_folder(folder: Path, overwrite: bool = False) -> Path:
    """Create an empty run folder, refusing to replace results silently.

    An existing non-empty folder is an error unless ``overwrite``; even then only a folder
    that looks like a run folder (it holds ``case.toml`` or ``run.pvd``) is emptied, so a
    mistyped ``[output] folder`` cannot delete unrelated files.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise RunFolderError(f"{folder}: the output path exists and is a file, not a folder; "
                             "choose another [output] folder (or -o)")
    if folder.exists() and any(folder.iterdir()):
        if not overwrite:
            raise RunFolderError(
                f"{folder}: the output folder exists and holds earlier results; pass "
                "--overwrite (overwrite=True) to replace them, or set [output] folder to a new path"
            )
        if not any((folder / name).exists() for name in MARKERS):
            raise RunFolderError(
                f"{folder}: refusing to overwrite a folder that is not a fem-granular run "
                f"(it has none of {', '.join(MARKERS)}); choose another [output] folder"
            )
        shutil.rmtree(folder)
    try:
        (folder / "frames").mkdir(parents=True, exist_ok=True)
        probe = folder / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise RunFolderError(
            f"{folder}: cannot create or write the output folder ({err.strerror})") from err
    return folder


def check_disk_space(folder: Path, n_frames: int, n_nodes: int, n_triangles: int) -> None:
    """Refuse to start when the frames and checkpoints would not fit on the disk.

    The estimate is uncompressed (frames are zlib-compressed, so it errs on the safe
    side): per frame 3 coordinates and 4 fields of 8 bytes per node and 3 int64 indices
    plus an offset and a type per triangle; per checkpoint about 10 doubles per node.
    """
    frame = 8 * 7 * n_nodes + 33 * n_triangles
    need = n_frames * frame + 2 * 80 * n_nodes + (1 << 20)
    free = shutil.disk_usage(folder).free
    if need > free:
        raise RunFolderError(
            f"{folder}: not enough disk space: the run writes about {need / 1e6:.1f} MB "
            f"({n_frames} frames of {frame / 1e6:.2f} MB) and {free / 1e6:.1f} MB are free. "
            "Free space, choose another [output] folder, or save fewer frames "
            "([output] save_every)."
        )


def write_status(folder: Path, **fields: object) -> None:
    """Record the run's status (running, completed, ...) in ``status.json``, atomically."""
    write_atomic(Path(folder) / "status.json", json.dumps(fields, indent=1) + "\n")


def read_status(folder: Path) -> dict:
    """The content of ``status.json`` (empty if there is none)."""
    path = Path(folder) / "status.json"
    return json.loads(path.read_text()) if path.exists() else {}


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_mesh(path: Path, mesh: Mesh2D) -> None:
    """Write the mesh (in the solver's node order) as a Gmsh 2.2 file with tagged walls."""
    pts = np.column_stack([mesh.points, np.zeros(len(mesh.points))])
    cells = [("triangle", mesh.triangles), ("line", mesh.boundary_edges)]
    # physical tag 1 = "domain", 2 = "wall"; one geometrical entity each
    physical = [np.full(len(c), tag, dtype=np.int32)
                for (_, c), tag in zip(cells, (1, 2), strict=True)]
    data = {"gmsh:physical": physical, "gmsh:geometrical": physical}
    m = meshio.Mesh(pts, cells, cell_data=data,
                    field_data={"domain": np.array([1, 2]), "wall": np.array([2, 1])})
    meshio.write(path, m, file_format="gmsh22", binary=True)  # binary: exact coordinates


def point_fields(state: State) -> dict[str, np.ndarray]:
    """The nodal fields written to every frame."""
    u, v = state.u.copy(), state.v.copy()
    return {"re_psi": u, "im_psi": v, "abs_psi": np.hypot(u, v), "rho": state.rho.copy()}


class FrameStore:
    """Writes frames, the PVD index and the diagnostics table of one run folder."""

    def __init__(self, folder: Path, mesh: Mesh2D) -> None:
        self.folder = Path(folder)
        self._points = np.column_stack([mesh.points, np.zeros(len(mesh.points))])
        self._cells = [("triangle", mesh.triangles)]
        self.frames: list[tuple[float, str]] = []
        self._csv = self.folder / "diagnostics.csv"

    @classmethod
    def reopen(cls, folder: Path, mesh: Mesh2D, n_frames: int,
               every: float) -> tuple[FrameStore, list[dict]]:
        """A store that continues after the first ``n_frames`` frames of an existing run.

        Frames written after those (by a run killed before its next checkpoint) are
        dropped from the PVD index and the CSV, so a resumed run writes each frame once;
        so is a last frame at a time that is no multiple of the save interval ``every``
        (written when the run was stopped), which
        makes the resumed series the same as an uninterrupted one. Returns the store and
        the kept diagnostics rows.
        """
        store = cls(folder, mesh)
        pvd = (store.folder / "run.pvd").read_text() if (store.folder / "run.pvd").exists() else ""
        found = re.findall(r'timestep="([^"]+)"[^>]*file="([^"]+)"', pvd)
        store.frames = [(float(t), f) for t, f in found][:n_frames]
        rows: list[dict] = []
        if store._csv.exists():
            with store._csv.open() as fh:
                rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
        rows = rows[:n_frames]
        if len(store.frames) != n_frames or len(rows) != n_frames:
            raise RunFolderError(
                f"{folder}: the run folder holds {len(store.frames)} frames in run.pvd and "
                f"{len(rows)} rows in diagnostics.csv, but its checkpoint expects "
                f"{n_frames}; it cannot be resumed consistently."
            )
        while rows and not on_grid(rows[-1]["t"], every):
            rows.pop()
            store.frames.pop()
        store._write_pvd()
        header = list(CSV_COLUMNS)
        write_atomic(store._csv, ",".join(header) + "\n" + "".join(
            ",".join(str(int(r[k])) if k in ("step", "rejected") else repr(r[k])
                     for k in header) + "\n"
            for r in rows))
        return store, rows

    def write_frame(self, state: State, row: dict[str, float]) -> Path:
        """Write the VTU of ``state``, add it to the PVD index and append ``row`` to the CSV."""
        name = f"frames/frame_{len(self.frames):06d}.vtu"
        meshio.write(self.folder / name,
                     meshio.Mesh(self._points, self._cells, point_data=point_fields(state)),
                     file_format="vtu", binary=True, compression="zlib")
        self.frames.append((state.t, name))
        self._write_pvd()
        new = not self._csv.exists()
        with self._csv.open("a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=CSV_COLUMNS)
            if new:
                writer.writeheader()
            writer.writerow({k: row[k] for k in writer.fieldnames})
        return self.folder / name

    def _write_pvd(self) -> None:
        sets = "\n".join(
            f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(f)}/>'
            for t, f in self.frames
        )
        write_atomic(
            self.folder / "run.pvd",
            '<?xml version="1.0"?>\n'
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            f"  <Collection>\n{sets}\n  </Collection>\n</VTKFile>\n",
        )


def read_diagnostics(folder: Path) -> dict[str, np.ndarray]:
    """The diagnostics table of a run folder as a dict of column arrays."""
    with (Path(folder) / "diagnostics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in (rows[0] if rows else [])}
