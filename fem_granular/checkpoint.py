"""Checkpoints: everything a resume needs, verified on reading, the last two kept.

A checkpoint ``checkpoints/ckpt_SSSSSSSSS.npz`` (S = the step) holds the state (t, step,
U, rho), the history levels of a multistep scheme (fields, explicit terms and step of
each, ``h{i}_*`` for level n - 1 - i), dt and the scheme, the initial mass, the number of
frames written so far, fingerprints of the case and of the mesh, and a ``checksum``: the
sha256 of every other array (:func:`digest`). A run with ``[noise]`` adds the generator's
state (``rng``, numpy's ``PCG64.state`` as JSON) and each level's noise increment
(``h{i}_B_psi``), so that the resumed run draws exactly what the uninterrupted one draws.
Restarting from it repeats the arithmetic of the uninterrupted run exactly: the
matrices, and so their factors, are rebuilt identically from the same case and mesh.

A checkpoint is only used after :func:`read_checkpoint` has verified it: readable, the
checksum matching, every key present with its dtype and shape (U has 2N entries, rho N,
no more history levels than the scheme keeps, N that of the mesh). :func:`load_newest_good`
falls back to the older checkpoint when the newest fails, and says which failed and why.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .case import Case, case_to_toml
from .lagrange import CurvedMesh
from .mesh_sizes import MAX_NODES
from .runfolder.names import CHECKPOINT_NAMES, CHECKPOINTS, RunFolderError
from .runfolder.safe import is_regular_file, is_scratch, write_file
from .safe_read import UnsafeFileError, read_regular
from .schemes import SCHEMES
from .state import Level, State, StepControl
from .triangulation import Mesh2D

FORMAT = 3
KEEP = 2
FOLDER = CHECKPOINTS
_NAME = CHECKPOINT_NAMES

#: The scalar entries: kind ("i" integer, "f" finite float, "U" text) of each.
_SCALARS = {"format": "i", "t": "f", "step": "i", "dt": "f", "mass0": "f", "n_frames": "i",
            "written": "f", "n_levels": "i", "scheme": "U", "case_hash": "U",
            "mesh_hash": "U", "case_toml": "U"}
#: Entries per node of the fields of a state and of a history level (interleaved psi: 2).
_FIELDS = {"U": 2, "rho": 1}
_LEVEL = {"U": 2, "rho": 1, "F_psi": 2, "F_rho": 1}
#: The metadata :func:`read_checkpoint` returns.
META = ("format", "dt", "scheme", "mass0", "n_frames", "case_hash", "mesh_hash", "case_toml",
        "written")


class CheckpointError(RunFolderError):
    """A checkpoint that cannot be used: unreadable, corrupt, incomplete or not this run's."""


def case_fingerprint(case: Case) -> str:
    """sha256 of the case as TOML, ignoring its name, source file and output folder."""
    neutral = dataclasses.replace(case, name="case", source=None,
                                  output=dataclasses.replace(case.output, folder="."))
    return hashlib.sha256(case_to_toml(neutral).encode()).hexdigest()


def mesh_fingerprint(mesh: Mesh2D | CurvedMesh) -> str:
    """sha256 of the node coordinates and triangles, in the solver's node order (of a
    curved mesh of order 2-4: all its nodes, the dofs, and its corner triangles)."""
    h = hashlib.sha256()
    for a in (mesh.points, mesh.triangles):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def digest(arrays: dict[str, np.ndarray]) -> str:
    """sha256 over the canonical bytes of ``arrays`` in sorted key order: for each, its
    name, dtype, shape and C-ordered data, so that any change of a value, a type, a shape
    or a key changes the digest."""
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(f"{key}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_checkpoint(folder: Path, state: State, *, dt: float, scheme: str, mass0: float,
                     n_frames: int, case_hash: str, mesh_hash: str, case_toml: str) -> Path:
    """Write a checkpoint of ``state`` into ``folder/checkpoints`` and keep the last two.

    Written through :func:`fem_granular.runfolder.write_file` (a fresh temporary name,
    fsync, rename), so a kill at any moment leaves either the old set of checkpoints or the
    new one. Checkpoints of later steps than ``state`` are removed: they belong to a run
    that was resumed from an earlier checkpoint (a bad newest one) and are superseded.
    """
    arrays = {
        "format": np.array(FORMAT), "t": np.array(float(state.t)),
        "step": np.array(state.step), "dt": np.array(float(dt)), "scheme": np.array(scheme),
        "mass0": np.array(float(mass0)), "n_frames": np.array(n_frames),
        "case_hash": np.array(case_hash), "mesh_hash": np.array(mesh_hash),
        "case_toml": np.array(case_toml), "written": np.array(time.time()),
        "U": state.U, "rho": state.rho, "n_levels": np.array(len(state.history)),
    }
    for i, level in enumerate(state.history):
        arrays |= {f"h{i}_{k}": np.asarray(getattr(level, k)) for k in (*_LEVEL, "dt")}
        if level.B_psi is not None:
            arrays[f"h{i}_B_psi"] = level.B_psi
    if state.rng is not None:
        arrays["rng"] = np.array(json.dumps(state.rng))
    if state.control is not None:
        arrays["control"] = np.array(dataclasses.astuple(state.control))
    arrays["checksum"] = np.array(digest(arrays))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path = write_file(folder, f"{FOLDER}/ckpt_{state.step:09d}.npz", buf.getvalue())
    found = list_checkpoints(folder)
    later = [p for p in found if _step_of(p) > state.step]
    kept = [p for p in found if _step_of(p) <= state.step]
    for old in later + kept[:-KEEP] + _stale_temporaries(folder):
        old.unlink()   # superseded or older checkpoints, and half-written ones of a kill
    return path


def _step_of(path: Path) -> int:
    return int(_NAME.fullmatch(path.name).group(1))


def _stale_temporaries(folder: Path) -> list[Path]:
    """The temporary files of :func:`write_file` a kill left in ``checkpoints/`` (exactly
    its own names, :func:`fem_granular.runfolder.is_scratch`)."""
    d = Path(folder) / FOLDER
    return [p for p in d.iterdir() if is_scratch(p) and is_regular_file(p)] if d.is_dir() else []


def list_checkpoints(folder: Path) -> list[Path]:
    """The checkpoint files of a run folder, oldest first: regular files named
    ``ckpt_SSSSSSSSS.npz`` (symlinks, FIFOs, temporaries and anything else are
    ignored). Whether each is usable is :func:`read_checkpoint`'s to say."""
    d = Path(folder) / FOLDER
    if d.is_symlink() or not d.is_dir():
        return []
    return sorted(p for p in d.iterdir() if _NAME.fullmatch(p.name) and is_regular_file(p))


def size_limit(n_nodes: int | None) -> int:
    """The largest checkpoint read for a mesh of ``n_nodes`` nodes (any mesh if None): the
    state (3 doubles per node) and the most history levels a scheme keeps (8 each, with
    the noise increment), plus 1 MB for the case, the scalars and the zip headers."""
    most = max(s.levels for s in SCHEMES.values())
    return 8 * (3 + 8 * most) * (n_nodes or MAX_NODES) + (1 << 20)


def _load(path: Path, n_nodes: int | None) -> dict[str, np.ndarray]:
    """Every array of the file, read in full (so that zip's CRC of each is checked), from
    its bytes read once through :func:`fem_granular.safe_read.read_regular` (a regular
    file of at most :func:`size_limit`, never through a link)."""
    try:
        data = read_regular(path, "checkpoint", size_limit(n_nodes))
    except UnsafeFileError as err:
        raise CheckpointError(str(err).removeprefix(f"checkpoint {path}: ")) from None
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as err:   # zipfile, zlib, numpy's format reader: many kinds
        raise CheckpointError(f"unreadable ({type(err).__name__}: {err})") from err


def _require(ok: bool, reason: str) -> None:
    if not ok:
        raise CheckpointError(reason)


def _scalar(data: dict, key: str, kind: str):
    _require(key in data, f"the entry {key!r} is missing")
    a = data[key]
    ok = a.shape == () and (a.dtype.kind in "iu" if kind == "i" else a.dtype.kind == kind)
    _require(ok, f"{key!r} is not a scalar of kind {kind!r} (dtype {a.dtype}, shape {a.shape})")
    value = a.item()
    _require(kind != "f" or np.isfinite(value), f"{key!r} is not finite ({value})")
    return value


def _vector(data: dict, key: str, size: int) -> np.ndarray:
    _require(key in data, f"the entry {key!r} is missing")
    a = data[key]
    _require(a.dtype == np.float64 and a.shape == (size,),
             f"{key!r} has dtype {a.dtype} and shape {a.shape}, not float64 ({size},)")
    # a run never checkpoints a non-finite state (the blow-up guard stops before it)
    _require(bool(np.all(np.isfinite(a))), f"{key!r} holds non-finite values (NaN or inf)")
    return a


def _verify(data: dict[str, np.ndarray], n_nodes: int | None) -> tuple[State, dict]:
    _require("format" in data, "the entry 'format' is missing: not a fem-granular checkpoint")
    fmt = _scalar(data, "format", "i")
    _require(fmt == FORMAT, f"checkpoint format {fmt}; this version reads format {FORMAT} "
                            "(resume with the version that wrote it)")
    _require("checksum" in data and data["checksum"].shape == ()
             and data["checksum"].dtype.kind == "U", "the entry 'checksum' is missing")
    rest = {k: v for k, v in data.items() if k != "checksum"}
    _require(digest(rest) == data["checksum"].item(),
             "its checksum does not match its content (corrupted)")
    meta = {k: _scalar(data, k, kind) for k, kind in _SCALARS.items()}
    _require(meta["scheme"] in SCHEMES, f"unknown scheme {meta['scheme']!r}")
    _require(meta["step"] >= 0 and meta["n_frames"] >= 1 and meta["dt"] > 0,
             "step, n_frames or dt out of range")
    _require("rho" in data, "the entry 'rho' is missing")
    n = data["rho"].shape[0] if data["rho"].ndim == 1 else 0
    _require(n > 0, f"'rho' has shape {data['rho'].shape}, not that of a field (N,)")
    if n_nodes is not None:
        _require(n == n_nodes, f"it holds {n} nodes, the mesh has {n_nodes}")
    fields = {k: _vector(data, k, per * n) for k, per in _FIELDS.items()}
    levels = meta["n_levels"]
    most = SCHEMES[meta["scheme"]].levels
    _require(0 <= levels <= most, f"{levels} history levels; {meta['scheme']} keeps at most "
                                  f"{most}")
    history = []
    for i in range(levels):
        arrays = {k: _vector(data, f"h{i}_{k}", per * n) for k, per in _LEVEL.items()}
        level_dt = _scalar(data, f"h{i}_dt", "f")
        _require(level_dt > 0, f"'h{i}_dt' = {level_dt} is not positive")
        noise = _vector(data, f"h{i}_B_psi", 2 * n) if f"h{i}_B_psi" in data else None
        history.append(Level(**arrays, dt=level_dt, B_psi=noise))
    control = None
    if "control" in data:
        c = data["control"]
        _require(c.dtype.kind in "iu" and c.shape == (len(dataclasses.fields(StepControl)),),
                 f"'control' has dtype {c.dtype} and shape {c.shape}")
        control = StepControl(*(int(x) for x in c))
    rng = _rng(data)
    _require(all((level.B_psi is not None) == (rng is not None) for level in history),
             "the noise increments of the history levels and the generator state 'rng' "
             "must be there together")
    state = State(t=meta["t"], step=meta["step"], U=fields["U"], rho=fields["rho"],
                  history=tuple(history), control=control, rng=rng)
    return state, {k: meta[k] for k in META} | {"noisy": rng is not None}


def _rng(data: dict[str, np.ndarray]) -> dict | None:
    """The noise generator's state, if the checkpoint has one, checked by loading it."""
    if "rng" not in data:
        return None
    a = data["rng"]
    _require(a.shape == () and a.dtype.kind == "U", "'rng' is not a text scalar")
    try:
        state = json.loads(a.item())
        np.random.PCG64(0).state = state
    except (ValueError, TypeError, KeyError, OverflowError, RecursionError) as err:
        raise CheckpointError(f"'rng' is not a PCG64 generator state ({err})") from None
    return state


def read_checkpoint(path: Path, n_nodes: int | None = None) -> tuple[State, dict]:
    """The state stored in a verified checkpoint, and its metadata (dt, scheme, hashes, ...).

    Parameters
    ----------
    path
        The checkpoint file.
    n_nodes
        The node count of the run's mesh, if known: the fields must have that many.

    Raises
    ------
    CheckpointError
        Naming the file and the first thing wrong with it.
    """
    try:
        return _verify(_load(Path(path), n_nodes), n_nodes)
    except CheckpointError as err:
        raise CheckpointError(f"{path}: not a usable checkpoint: {err}") from None


def load_newest_good(folder: Path, n_nodes: int | None = None,
                     foreign: Callable[[dict], str | None] | None = None
                     ) -> tuple[State, dict, Path, list[tuple[Path, str]]]:
    """The newest checkpoint of a run folder that passes :func:`read_checkpoint` and is of
    this run.

    Parameters
    ----------
    folder
        The run folder.
    n_nodes
        The node count of the run's mesh, if known.
    foreign
        ``foreign(meta)`` says why a verified checkpoint is not of this run (its case or
        mesh fingerprint is another's), or None if it is. Such a checkpoint is passed over
        like a corrupt one, for the older.

    Returns
    -------
    (state, meta, path, skipped)
        The state and metadata (with ``noisy``: whether it holds a noise generator
        state), the file they came from, and ``(file, reason)`` for each
        newer checkpoint that failed, newest first (empty when the newest was good).

    Raises
    ------
    RunFolderError
        No checkpoint at all, or none good: the message names each file and why.
    """
    found = list_checkpoints(folder)
    if not found:
        raise RunFolderError(f"{folder}: has no checkpoint to resume from (nothing in "
                             f"{Path(folder) / FOLDER})")
    skipped: list[tuple[Path, str]] = []
    for path in reversed(found):
        try:
            state, meta = read_checkpoint(path, n_nodes)
        except CheckpointError as err:
            skipped.append((path, str(err)))
            continue
        other = foreign(meta) if foreign is not None else None
        if other is not None:
            skipped.append((path, f"{path}: not this run's checkpoint: {other}"))
            continue
        return state, meta, path, skipped
    raise RunFolderError(
        f"{folder}: no usable checkpoint to resume from: "
        + "; ".join(reason for _, reason in skipped)
        + ". Start the run again (fem-granular run ... --overwrite).")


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
