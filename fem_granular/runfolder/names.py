"""The names of a run folder's files, the limits its readers keep to, and its error types.

Every other module of the package (and every module outside it that names a run file)
takes its file names from here, or, for the frames and their index, from the format
that writes them (:mod:`fem_granular.runfolder.formats`).
"""

from __future__ import annotations

import re
from pathlib import Path

from ..errors import InputError
from ..mesh_sizes import MAX_NODES
from ..validation import path_problem

STATUS, LOCK, CASE, MESH = "status.json", ".lock", "case.toml", "mesh.msh"
CSV, FRAMES, CHECKPOINTS = "diagnostics.csv", "frames", "checkpoints"
PROVENANCE, LOG = "provenance.json", "run.log"
#: The point fields of every frame, in this order.
FIELDS = ("re_psi", "im_psi", "abs_psi", "rho")
#: The files every run writes at the top of its folder, whatever its format (each format
#: adds its index and its own files: fem_granular.runfolder.folder.run_files).
CORE_FILES = (STATUS, LOCK, CASE, MESH, CSV, PROVENANCE, LOG)
#: Files a study adds to each of its run folders (fem_granular.parallel).
STUDY_FILES = ("result.json", "error.txt")
#: The names a run gives the files of CHECKPOINTS (fem_granular.checkpoint).
CHECKPOINT_NAMES = re.compile(r"ckpt_(\d{9})\.npz")
#: What the readers write into a run folder by default: ``analyze`` its ANALYSIS_FILES
#: (fem_granular.analysis.write_analysis), ``render``, ``movie``, ``montage`` and ``plot``
#: the IMAGES folder, with IMAGE_NAMES only (fem_granular.render, fem_granular.plots; a
#: movie is written as a hidden ``.FIELD.partial.mp4`` first). ``--overwrite`` removes them
#: as the tool's own, but only as regular files, in a real folder.
ANALYSIS_FILES, IMAGES = ("analysis.json", "analysis.csv"), "images"
_ANY_FIELD = "(?:" + "|".join(FIELDS) + ")"
IMAGE_NAMES = re.compile(rf"{_ANY_FIELD}_\d{{6}}\.png|{_ANY_FIELD}\.mp4|"
                         rf"\.{_ANY_FIELD}\.partial\.mp4|montage_{_ANY_FIELD}\.png|"
                         r"diagnostics\.png")
#: The most frames the readers take from one run folder. The index is rewritten whole at
#: every frame, so a run of more frames spends its time rewriting it; the caps of the files
#: that grow by a line per frame follow from this.
MAX_FRAMES = 100_000
#: The largest size read of each run file, checked before reading it (fem_granular.safe_read),
#: so that a damaged or planted file cannot take all memory. Each format adds the
#: limits of its index and its own files (FrameFormat.limits).
LIMITS = {
    STATUS: 1 << 20,              # a status, t, step and one message: below a kilobyte
    PROVENANCE: 8 << 20,          # about 1 kB per session: thousands of resumes
    CASE: 1 << 20,                # a case with every default filled in: about 0.5 kB
    CSV: MAX_FRAMES * 512,        # a row of 12 numbers of at most 25 characters per frame
    # a VTU frame: 3 coordinates and 4 fields of 8 bytes and 2 triangles (24 bytes of
    # indices, an offset, a type) per node, base64 adds a third: about 200 bytes per node
    FRAMES: 400 * MAX_NODES,
}


class RunFolderError(InputError):
    """A path that is not a usable run folder: missing, not one, inconsistent, or locked."""


class FrameSelectionError(InputError):
    """A frame selection (``--frames``, ``--frame``) that names no frame of the run."""


def checked_path(path: str | Path, what: str) -> Path:
    """``path`` as a Path, or a :class:`RunFolderError` naming ``what`` (e.g. "run folder")
    when :func:`path_problem` finds it unusable."""
    problem = path_problem(str(path))
    if problem is not None:
        raise RunFolderError(f"{what} {str(path)!r}: not a usable path: {problem}.")
    return Path(path)

