"""The frame formats of ``[output] format``: each one class, registered in :data:`FORMATS`.

A :class:`FrameFormat` declares a frame's file name (``frames/frame_NNNNNN`` and its
suffix), the magic bytes every whole frame starts with, the index file that lists the
frames (``run.pvd``, ``run.xdmf``), the other files it writes at the top of the folder
(``mesh.h5``) and the size limits of each, and it writes and reads its mesh, frames and
index. The rest of the package asks the registry: ``[output] format`` is checked against
its names, a run folder's format is the one whose index is there (:func:`format_of`), the
frames a run owns are the names of any registered format (:data:`OWN_NAMES`), and resume
asks the format whether a frame looks whole. A new format is one class::

    @register
    class Npz(FrameFormat):
        name, suffix, magic, index = "npz", ".npz", b"PK", "run.npz.json"
        ...  # write_frame, index_text, parse_index, read_frame

(``tests/test_runfolder_formats.py`` runs and resumes a case with exactly that.)
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

from ..mesh_sizes import MAX_NODES
from .names import (
    CHECKPOINT_NAMES,
    CHECKPOINTS,
    FIELDS,
    FRAMES,
    LIMITS,
    MAX_FRAMES,
    RunFolderError,
)
from .safe import check_run_file, read_run_file, write_file, write_with

#: The index of a VTU run; the mesh and index of an XDMF run.
PVD, XDMF, MESH_H5 = "run.pvd", "run.xdmf", "mesh.h5"
#: A frame's name without its suffix, and the digits of its number.
_STEM, _DIGITS = "frame_", 6

Entries = list[tuple[float, str]]



@dataclass(frozen=True)
class Frame:
    """One saved frame: the mesh and its nodal fields."""

    t: float
    points: np.ndarray
    triangles: np.ndarray
    fields: dict[str, np.ndarray]

    @property
    def psi(self) -> np.ndarray:
        """Complex psi at the nodes."""
        return self.fields["re_psi"] + 1j * self.fields["im_psi"]

    @property
    def rho(self) -> np.ndarray:
        """The density at the nodes."""
        return self.fields["rho"]


def _finite(path: Path, frame: Frame) -> Frame:
    """``frame``, if its coordinates and fields are finite: a run never writes NaN or inf
    (the blow-up guard stops before such a state is saved), so they mean a damaged file."""
    bad = [k for k, v in (("points", frame.points), *frame.fields.items())
           if not np.all(np.isfinite(v))]
    if bad:
        raise RunFolderError(f"{path}: holds non-finite values (NaN or inf) in "
                             f"{', '.join(bad)}; a run never writes them, so the file is "
                             "damaged.")
    return frame




def point_fields(U: np.ndarray, rho: np.ndarray) -> dict[str, np.ndarray]:
    """The nodal FIELDS of interleaved ``U`` (Re psi, Im psi) and ``rho``."""
    u, v = U[0::2].copy(), U[1::2].copy()
    return {"re_psi": u, "im_psi": v, "abs_psi": np.hypot(u, v), "rho": np.array(rho)}



class FrameFormat:
    """One ``[output] format``: how the frames of a run and their index are written and
    read. Subclass it, set the class attributes, implement the four methods marked
    below, and :func:`register` the class.

    Every file goes through :func:`~fem_granular.runfolder.safe.write_file` or
    :func:`~fem_granular.runfolder.safe.write_with` (atomic, never through a link), and
    every read is of an untrusted file: check it (``check_run_file``, ``read_run_file``,
    with the limits declared here) before a library opens it.
    """

    #: The value of ``[output] format``.
    name: ClassVar[str]
    #: The suffix of a frame's file (``frames/frame_NNNNNN`` + suffix).
    suffix: ClassVar[str]
    #: The first bytes of every frame: frames are written whole (atomically), so a frame
    #: without them was damaged from outside, and resume treats it as missing.
    magic: ClassVar[bytes]
    #: The index file, at the top of the run folder; its presence tells the format.
    index: ClassVar[str]
    #: How the index is named in messages ("PVD index").
    index_kind: ClassVar[str] = "index"
    #: Other files the format writes at the top of the run folder (a mesh written once).
    files: ClassVar[tuple[str, ...]] = ()
    #: The size limit of the index and of each of ``files``.
    limits: ClassVar[dict[str, int]] = {}

    def frame_name(self, k: int) -> str:
        """The path of frame ``k`` inside a run folder."""
        return f"{FRAMES}/{_STEM}{k:0{_DIGITS}d}{self.suffix}"

    def is_frame_file(self, name: str) -> bool:
        """Whether ``name`` (a file name in FRAMES) is the name this format gives a frame."""
        stem, suffix = name[:-len(self.suffix)], name[-len(self.suffix):]
        digits = stem[len(_STEM):]
        return (suffix == self.suffix and stem.startswith(_STEM) and len(digits) == _DIGITS
                and digits.isascii() and digits.isdigit())

    def looks_whole(self, path: Path) -> bool:
        """Whether a frame file is there and starts as this format's frames do (a cheap
        check, not a full read)."""
        try:
            with open(path, "rb") as fh:
                return fh.read(len(self.magic)).startswith(self.magic)
        except OSError:
            return False

    def write_mesh(self, folder: Path, points: np.ndarray, triangles: np.ndarray) -> None:
        """Write what the frames share, once, when a run starts or resumes (default:
        nothing; every frame holds its mesh)."""

    def write_frame(self, folder: Path, name: str, t: float, points: np.ndarray,
                    triangles: np.ndarray, fields: dict[str, np.ndarray]) -> None:
        """Write the frame ``name`` (relative to ``folder``) at time ``t``, atomically.
        To implement."""
        raise NotImplementedError

    def index_text(self, entries: Entries, n_points: int, n_triangles: int) -> str | bytes:
        """The index listing ``entries`` ``(t, frame name)``. To implement."""
        raise NotImplementedError

    def parse_index(self, data: bytes) -> Entries:
        """The ``(t, frame name)`` entries of an index's bytes, unchecked beyond their
        syntax; raise ValueError (or ET.ParseError, KeyError) when it is not one. To
        implement."""
        raise NotImplementedError

    def read_frame(self, path: Path, t: float, folder: Path, follow: bool) -> Frame:
        """The frame at ``path`` of the run folder ``folder``, its time ``t`` if known
        (else NaN: then the time stored in the frame); a symlink at ``path`` is followed
        only if ``follow``. Raise RunFolderError naming the file. To implement."""
        raise NotImplementedError

    def write_index(self, folder: Path, entries: Entries, n_points: int,
                    n_triangles: int) -> None:
        """Write the index listing ``entries``, atomically."""
        write_file(folder, self.index, self.index_text(entries, n_points, n_triangles))

    def read_index(self, folder: Path) -> Entries:
        """The ``(t, frame name)`` of each frame the index lists, each checked to be a
        frame of this run folder (:func:`inside`).

        Raises
        ------
        RunFolderError
            No index, or one that is not this format's.
        """
        path = Path(folder) / self.index
        if not os.path.lexists(path):
            raise RunFolderError(f"{folder}: has no {self.index}, so no frame was written "
                                 "(was the run stopped before its first frame?).")
        data = read_run_file(folder, self.index, self.index_kind, text=False,
                             limit=self.limits[self.index])
        try:
            entries = self.parse_index(data)
        except (ET.ParseError, KeyError, ValueError, AttributeError, TypeError) as err:
            raise RunFolderError(f"{path}: not a valid {self.index_kind} ({err}).") from err
        return inside(folder, path, entries, self)


#: The registered formats by ``[output] format`` name; the first is the default.
FORMATS: dict[str, FrameFormat] = {}


def register(cls: type[FrameFormat]) -> type[FrameFormat]:
    """Add the format ``cls`` to :data:`FORMATS` (a class decorator)."""
    FORMATS[cls.name] = cls()
    return cls


def frame_format(name: str) -> FrameFormat:
    """The registered format ``name`` (``[output] format``, checked by the case parser)."""
    try:
        return FORMATS[name]
    except KeyError:
        raise RunFolderError(f"[output] format: {name!r} is not one of "
                             f"{', '.join(FORMATS)}.") from None


def format_of(folder: Path) -> FrameFormat:
    """The format of a run folder: the one whose index is there (of any kind: a link or
    a FIFO is then refused by its reader), else the default's."""
    default, *others = FORMATS.values()
    return next((f for f in others if os.path.lexists(Path(folder) / f.index)), default)


def format_of_file(path: Path) -> FrameFormat | None:
    """The format whose frames have the suffix of ``path``, if any."""
    return next((f for f in FORMATS.values() if Path(path).suffix == f.suffix), None)


class _FrameNames:
    """The names a run gives its frames, in every registered format (like the compiled
    pattern of CHECKPOINT_NAMES: ``fullmatch``)."""

    def fullmatch(self, name: str) -> bool:
        return any(f.is_frame_file(name) for f in FORMATS.values())


#: The names a run gives the files of FRAMES and CHECKPOINTS (fem_granular.checkpoint).
OWN_NAMES = {FRAMES: _FrameNames(), CHECKPOINTS: CHECKPOINT_NAMES}


def frame_name(k: int, fmt: str = "vtu") -> str:
    """The path of frame ``k`` inside a run folder of output format ``fmt``."""
    return FORMATS[fmt].frame_name(k)


def inside(folder: Path, index: Path, entries: Entries, fmt: FrameFormat) -> Entries:
    """``entries``, if each names a frame as the writer does (``frames/frame_NNNNNN`` and
    the format's suffix), so inside the run folder, and there are at most MAX_FRAMES."""
    for _, name in entries:
        sub, _, file = name.partition("/")
        if not (sub == FRAMES and fmt.is_frame_file(file)):
            raise RunFolderError(f"{index}: lists {name!r}, which is not a frame of this run "
                                 f"folder (a run lists only {fmt.frame_name(0)}, "
                                 f"{fmt.frame_name(1)}, ... inside it).")
    if len(entries) > MAX_FRAMES:
        raise RunFolderError(f"{index}: lists {len(entries)} frames, more than the "
                             f"{MAX_FRAMES} read from one run folder.")
    return entries


def read_frame_file(path: str | Path, t: float = float("nan"), *,
                    folder: Path | None = None, follow: bool = True) -> Frame:
    """Read a frame of any registered format (a VTU, of a run folder or a lone file, with
    meshio; the HDF5 frame of an XDMF run folder with its ``mesh.h5``), by its suffix.

    Parameters
    ----------
    path
        The frame file.
    t
        Its time, if known (else the time stored in it).
    folder
        The run folder it belongs to (where a format keeps what the frames share);
        default the folder above ``frames/``.
    follow
        Whether a symlink at ``path`` is followed: a lone file a user names may be a link
        they made; the frames of a run folder never are.

    Raises
    ------
    RunFolderError
        Not a regular file (a FIFO, a device, a link when not ``follow``), too large, or not
        a readable frame with triangles and the point fields re_psi, im_psi, rho.
    """
    path = Path(path)
    fmt = format_of_file(path) or FORMATS["vtu"]    # a lone file of another name: try VTU
    return fmt.read_frame(path, t, folder or path.parent.parent, follow)


# ----------------------------------------------------------------------------------- VTU


def _pvd(frames: Entries) -> str:
    sets = "\n".join(
        f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(f)}/>'
        for t, f in frames)
    return ('<?xml version="1.0"?>\n'
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            f"  <Collection>\n{sets}\n  </Collection>\n</VTKFile>\n")


def _write_vtu(path: Path, mesh: meshio.Mesh, t: float) -> None:
    """meshio's VTU, with the time added as field data ``TimeValue`` (the name ParaView
    and pyvista read), which meshio's VTU writer leaves out."""
    meshio.write(path, mesh, file_format="vtu", binary=True, compression="zlib")
    field = (f'<UnstructuredGrid>\n<FieldData>\n<DataArray type="Float64" Name="TimeValue" '
             f'NumberOfTuples="1" format="ascii">{t!r}</DataArray>\n</FieldData>').encode()
    data = path.read_bytes()
    path.write_bytes(data.replace(b"<UnstructuredGrid>", field, 1))


@register
class Vtu(FrameFormat):
    """A VTU per frame (mesh included, zlib-compressed, the time as field data
    ``TimeValue``), indexed by ``run.pvd``: what ParaView and pyvista open."""

    name, suffix, magic, index, index_kind = "vtu", ".vtu", b"<?xml", PVD, "PVD index"
    limits: ClassVar[dict[str, int]] = {PVD: MAX_FRAMES * 256}  # one ~100-byte line a frame

    def write_frame(self, folder: Path, name: str, t: float, points: np.ndarray,
                    triangles: np.ndarray, fields: dict[str, np.ndarray]) -> None:
        mesh = meshio.Mesh(np.column_stack([points, np.zeros(len(points))]),
                           [("triangle", np.asarray(triangles))], point_data=fields)
        write_with(folder, name, lambda p: _write_vtu(p, mesh, t))

    def index_text(self, entries: Entries, n_points: int, n_triangles: int) -> str:
        return _pvd(entries)

    def parse_index(self, data: bytes) -> Entries:
        root = ET.fromstring(data)
        return [(float(d.attrib["timestep"]), d.attrib["file"]) for d in root.iter("DataSet")]

    def read_frame(self, path: Path, t: float, folder: Path, follow: bool) -> Frame:
        check_run_file(path, "frame", LIMITS[FRAMES], follow)
        try:
            # the VTU reader itself: meshio.read ends the process (sys.exit) on a broken file
            m = meshio.vtu.read(path)
            tri = np.asarray(m.cells_dict["triangle"])
            fields = {k: np.asarray(v, dtype=float) for k, v in m.point_data.items()
                      if np.ndim(v) == 1}
            missing = [k for k in ("re_psi", "im_psi", "rho") if k not in fields]
            if missing or not len(m.points) or tri.ndim != 2 or tri.shape[1] != 3:
                raise ValueError(f"missing {', '.join(missing) or 'points or triangles'}")
            if tri.min() < 0 or tri.max() >= len(m.points):
                raise ValueError("triangle indices out of range")
            if "TimeValue" in m.field_data and np.isnan(t):
                t = float(np.ravel(m.field_data["TimeValue"])[0])
        except Exception as err:  # meshio's readers raise many kinds; the message matters
            raise RunFolderError(f"{path}: not a readable frame with triangles and the "
                                 f"fields re_psi, im_psi, rho ({type(err).__name__}: "
                                 f"{err}).") from err
        return _finite(path, Frame(t, np.asarray(m.points, dtype=float)[:, :2], tri, fields))


# ---------------------------------------------------------------------------------- XDMF


def _write_h5(path: Path, datasets: dict[str, np.ndarray], t: float | None = None) -> None:
    import h5py

    with h5py.File(path, "w") as f:
        for name, values in datasets.items():
            f.create_dataset(name, data=values)
        if t is not None:
            f.attrs["time"] = t



def _xdmf(frames: Entries, n_points: int, n_triangles: int) -> str:
    """An XDMF 3 temporal collection: every frame shares ``mesh.h5``'s topology and
    geometry (written once) and reads its fields from its own HDF5 file."""
    def item(ref: str, dims: str, kind: str = "Float", prec: int = 8) -> str:
        return (f'<DataItem DataType="{kind}" Dimensions="{dims}" Format="HDF" '
                f'Precision="{prec}">{ref}</DataItem>')

    grids = []
    for t, name in frames:
        attrs = "".join(
            f'<Attribute Name="{field}" AttributeType="Scalar" Center="Node">'
            f"{item(f'{name}:/{field}', str(n_points))}</Attribute>" for field in FIELDS)
        grids.append(
            f'    <Grid Name="frame" GridType="Uniform"><Time Value="{t!r}"/>'
            f'<Topology TopologyType="Triangle" NumberOfElements="{n_triangles}">'
            f"{item(f'{MESH_H5}:/triangles', f'{n_triangles} 3', 'Int')}</Topology>"
            f'<Geometry GeometryType="XY">{item(f"{MESH_H5}:/points", f"{n_points} 2")}'
            f"</Geometry>{attrs}</Grid>")
    body = "\n".join(grids)
    return ('<?xml version="1.0"?>\n<Xdmf Version="3.0">\n<Domain>\n'
            '  <Grid Name="run" GridType="Collection" CollectionType="Temporal">\n'
            f"{body}\n  </Grid>\n</Domain>\n</Xdmf>\n")


def _h5_dataset(f, name: str):
    """The dataset ``name`` of an open HDF5 file, if its data are inside the file: an
    external or soft link, an external raw file or a virtual dataset would read another
    file (anything on the machine) as if it were this run's."""
    import h5py

    if not isinstance(f.get(name, getlink=True), h5py.HardLink):
        raise ValueError(f"{name!r} is missing or a link to elsewhere")
    ds = f[name]
    if not isinstance(ds, h5py.Dataset) or ds.is_virtual or ds.external:
        raise ValueError(f"{name!r} is not a dataset stored in the file")
    return ds




def _fields_file(grid: ET.Element) -> str:
    """The one HDF5 file that the fields of an XDMF frame come from; its mesh must be the
    run's own ``mesh.h5`` (a reader takes the mesh from there, whatever the index says)."""
    def files(path: str) -> set[str]:
        return {item.text.strip().rpartition(":")[0] for item in grid.iterfind(path)}

    mesh = files("Topology/DataItem") | files("Geometry/DataItem")
    fields = files("Attribute/DataItem")
    if mesh != {MESH_H5} or len(fields) != 1:
        raise ValueError(f"a frame's mesh must be {MESH_H5} and its fields one file; it names "
                         f"{', '.join(sorted(mesh | fields)) or 'none'}")
    return fields.pop()



@register
class Xdmf(FrameFormat):
    """The mesh once in ``mesh.h5``, an HDF5 file of the fields (and the time, as the
    attribute ``time``) per frame, indexed by ``run.xdmf`` (XDMF 3, a temporal
    collection): smaller and faster than VTU, and ParaView and pyvista open it too."""

    name, suffix, magic, index, index_kind = "xdmf", ".h5", b"\x89HDF", XDMF, "XDMF index"
    files = (MESH_H5,)
    limits: ClassVar[dict[str, int]] = {
        XDMF: MAX_FRAMES * 4096,      # one Grid (about 1.1 kB) per frame
        MESH_H5: 100 * MAX_NODES,     # 16 bytes of coordinates and 48 of triangles per node
    }

    def write_mesh(self, folder: Path, points: np.ndarray, triangles: np.ndarray) -> None:
        if not (Path(folder) / MESH_H5).is_file():
            write_with(folder, MESH_H5, lambda p: _write_h5(
                p, {"points": np.asarray(points, dtype=float),
                    "triangles": np.asarray(triangles).astype(np.int64)}))

    def write_frame(self, folder: Path, name: str, t: float, points: np.ndarray,
                    triangles: np.ndarray, fields: dict[str, np.ndarray]) -> None:
        write_with(folder, name, lambda p: _write_h5(p, fields, t))

    def index_text(self, entries: Entries, n_points: int, n_triangles: int) -> str:
        return _xdmf(entries, n_points, n_triangles)

    def parse_index(self, data: bytes) -> Entries:
        entries = []
        for grid in ET.fromstring(data).iter("Grid"):
            if grid.get("GridType") == "Uniform":
                entries.append((float(grid.find("Time").attrib["Value"]), _fields_file(grid)))
        return entries

    def read_frame(self, path: Path, t: float, folder: Path, follow: bool) -> Frame:
        return _read_h5_frame(path, t, Path(folder) / MESH_H5, follow)


def _read_h5_frame(path: Path, t: float, mesh: Path, follow: bool) -> Frame:
    """An XDMF run's frame: its fields, and the mesh from the run folder's ``mesh.h5``."""
    import h5py

    # the index's file names are checked (inside); these are the files h5py will open
    check_run_file(mesh, "mesh", Xdmf.limits[MESH_H5])
    check_run_file(path, "frame", LIMITS[FRAMES], follow)
    try:
        with h5py.File(mesh, "r") as m:
            points = np.asarray(_h5_dataset(m, "points"), dtype=float)
            tri = np.asarray(_h5_dataset(m, "triangles"))
        with h5py.File(path, "r") as f:
            datasets = {k: _h5_dataset(f, k) for k in f}    # each checked before it is read
            fields = {k: np.asarray(d, dtype=float) for k, d in datasets.items() if d.ndim == 1}
            if np.isnan(t) and "time" in f.attrs:
                t = float(f.attrs["time"])
        bad = [k for k in FIELDS[:2] + ("rho",) if k not in fields
               or fields[k].shape != (len(points),)]
        if (bad or points.ndim != 2 or points.shape[1] != 2 or tri.ndim != 2
                or tri.shape[1] != 3 or not len(tri)):
            raise ValueError(f"missing or mis-sized {', '.join(bad) or 'points or triangles'}")
        if tri.min() < 0 or tri.max() >= len(points):
            raise ValueError("triangle indices out of range")
    except Exception as err:  # h5py raises OSError, KeyError, ...; the message is what matters
        raise RunFolderError(f"{path} (with {mesh.name}): not a readable frame with the "
                             f"fields re_psi, im_psi, rho ({type(err).__name__}: {err}).") from err
    return _finite(path, Frame(t, points, tri, fields))
