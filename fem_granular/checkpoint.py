"""Checkpoints: everything a resume needs, written atomically, the last two kept.

A checkpoint ``checkpoints/ckpt_SSSSSSSSS.npz`` (S = the step) holds the state (t, step,
U, rho), the previous level of a two-step scheme with its explicit terms, dt and the
scheme, the initial mass, the number of frames written so far, and fingerprints of the
case and of the mesh. The time loop draws no random numbers (noise enters only the
initial state, from its seed), so there is no generator state to keep. Restarting from
it repeats the arithmetic of the uninterrupted run exactly: the matrices, and so their
factors, are rebuilt identically from the same case and mesh.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
import time
from pathlib import Path

import numpy as np

from .case import Case, case_to_toml
from .containers import Mesh2D
from .state import Level, State, StepControl
from .storage import RunFolderError

FORMAT = 2
KEEP = 2
FOLDER = "checkpoints"


def case_fingerprint(case: Case) -> str:
    """sha256 of the case as TOML, ignoring its name, source file and output folder."""
    neutral = dataclasses.replace(case, name="case", source=None,
                                  output=dataclasses.replace(case.output, folder="."))
    return hashlib.sha256(case_to_toml(neutral).encode()).hexdigest()


def mesh_fingerprint(mesh: Mesh2D) -> str:
    """sha256 of the node coordinates and triangles, in the solver's node order."""
    h = hashlib.sha256()
    for a in (mesh.points, mesh.triangles):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def write_checkpoint(folder: Path, state: State, *, dt: float, scheme: str, mass0: float,
                     n_frames: int, case_hash: str, mesh_hash: str, case_toml: str) -> Path:
    """Write a checkpoint of ``state`` into ``folder/checkpoints`` and keep the last two.

    The file is written to a temporary name, flushed to disk, then renamed, so a kill at
    any moment leaves either the old set of checkpoints or the new one.
    """
    target = Path(folder) / FOLDER
    target.mkdir(exist_ok=True)
    prev = state.prev
    arrays = {
        "format": np.array(FORMAT), "t": np.array(state.t), "step": np.array(state.step),
        "dt": np.array(dt), "scheme": np.array(scheme), "mass0": np.array(mass0),
        "n_frames": np.array(n_frames), "case_hash": np.array(case_hash),
        "mesh_hash": np.array(mesh_hash), "case_toml": np.array(case_toml),
        "written": np.array(time.time()), "U": state.U, "rho": state.rho,
        "has_prev": np.array(prev is not None),
    }
    if prev is not None:
        arrays |= {"prev_U": prev.U, "prev_rho": prev.rho, "prev_F_psi": prev.F_psi,
                   "prev_F_rho": prev.F_rho, "prev_dt": np.array(prev.dt)}
    if state.control is not None:
        arrays["control"] = np.array(dataclasses.astuple(state.control))
    path = target / f"ckpt_{state.step:09d}.npz"
    tmp = path.with_name(path.name + ".tmp")
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    with open(tmp, "wb") as fh:
        fh.write(buf.getvalue())
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    for old in list_checkpoints(folder)[:-KEEP] + list(target.glob("*.tmp")):
        old.unlink()   # older checkpoints, and half-written ones of a killed run
    return path


def list_checkpoints(folder: Path) -> list[Path]:
    """The complete checkpoints of a run folder, oldest first."""
    return sorted((Path(folder) / FOLDER).glob("ckpt_*.npz"))


def read_checkpoint(path: Path) -> tuple[State, dict]:
    """The state stored in a checkpoint, and its metadata (dt, scheme, hashes, ...)."""
    with np.load(path, allow_pickle=False) as z:
        if int(z["format"]) != FORMAT:
            raise RunFolderError(f"{path}: checkpoint format {int(z['format'])}, this version "
                                 f"reads format {FORMAT}; resume with the version that wrote it")
        prev = None
        if bool(z["has_prev"]):
            prev = Level(z["prev_U"], z["prev_rho"], z["prev_F_psi"], z["prev_F_rho"],
                         float(z["prev_dt"]))
        control = StepControl(*(int(x) for x in z["control"])) if "control" in z else None
        state = State(t=float(z["t"]), step=int(z["step"]), U=z["U"], rho=z["rho"], prev=prev,
                      control=control)
        meta = {k: z[k].item() for k in ("format", "dt", "scheme", "mass0", "n_frames",
                                         "case_hash", "mesh_hash", "case_toml", "written")}
    return state, meta


class Checkpointer:
    """Tracker that checkpoints each time the simulated time passes a multiple of
    ``every``, after ``wall_seconds`` of wall time since the last checkpoint, and on the
    final state (a stop, a blow-up, the end).

    ``meta()`` supplies the keyword arguments of :func:`write_checkpoint` other than the
    folder and the state (the frame count changes as the run goes).
    """

    def __init__(self, folder: Path, every: float, wall_seconds: float, meta) -> None:
        self.folder, self.every, self.wall_seconds, self.meta = folder, every, wall_seconds, meta
        self.last_step, self._last_time, self._last_t = -1, time.monotonic(), None

    def __call__(self, state: State, final: bool = False) -> None:
        # a relative slack of 1e-9 so that t = k * every counts as reaching the k-th multiple
        k = np.floor(state.t / self.every * (1 + 1e-9))
        due = (self._last_t is not None and k > self._last_t) or (
            time.monotonic() - self._last_time >= self.wall_seconds)
        self._last_t = k
        # the final one is always (re)written: a last frame may have been added since
        if final or (due and state.step != self.last_step):
            write_checkpoint(self.folder, state, **self.meta())
            self.last_step, self._last_time = state.step, time.monotonic()
