"""Refuse a gmsh ``.geo`` file that could run programs or touch files, before gmsh reads it.

A ``.geo`` file is a program: besides geometry, gmsh's language has commands that run shell
commands (``SystemCall``), read or write other files (``Include``, ``Merge``, ``Save``,
``Print``, ``Printf(...) > "file"``), end the process (``Exit``) or build any command name
from a string at run time (``S2N["SystemCall"]``). :func:`check_geo` reads the file as gmsh's
lexer does (``//`` and ``/* */`` comments, ``"..."`` and ``'...'`` strings without escapes,
names ``[A-Za-z_][A-Za-z0-9_]*``) and lets it through only if every name in it is

- a word of the geometry language on the allow-list :data:`SAFE_WORDS` (points, curves,
  surfaces, OpenCASCADE shapes and boolean operations, transforms, physical groups, mesh
  sizes, size fields, loops, conditionals and macros, math and string functions);
- ``Mesh`` or ``Geometry`` followed by ``.`` (an option of those two categories);
- the name of a colour after ``Color``, or a member after ``.`` or ``::``;
- or a variable, list, function or structure that the checked files themselves define
  (``name = ...``, ``name[] = ...``, ``For name In``, ``Function name``, ``Struct name``).

Anything else is refused with a :class:`~fem_granular.errors.MeshError` naming the file, the
line and the word. Words known to be dangerous (:data:`REFUSED`) are refused with the reason,
even where the file assigns them as variables: gmsh matches command names as plain strings,
so ``SystemCall = 1;`` does not stop ``SystemCall "...";`` from running. Only the command word
is checked, never the text of a string: a comment or a string literal that mentions
``SystemCall`` is harmless, and a command name built from strings needs ``S2N``, which is
refused.

``Include "part.geo";`` is allowed when its argument is a plain string literal naming a
``.geo`` file inside the folder of the top file (after resolving symlinks), at most
:data:`MAX_INCLUDE_DEPTH` deep; the included file is checked the same way. ``Delete`` is
allowed for model entities only (``Delete {...}``, ``Recursive Delete {...}``, ``Delete;``
inside a boolean operation, ``Delete Field[n]``, ``Delete Embedded {...}``): gmsh's
``Delete`` never removes files, but ``Delete All``/``Model``/``Options``/``Variables`` reset
gmsh's state and are refused. ``Exit`` is refused because it ends the whole Python process
(with exit status 0, which would look like success).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from fem_granular.errors import MeshError

__all__ = ["MAX_GEO_BYTES", "MAX_INCLUDE_DEPTH", "REFUSED", "SAFE_WORDS", "Token", "check_geo",
           "tokenize"]

#: Largest .geo file read (bytes); a container outline is a few kilobytes.
MAX_GEO_BYTES = 10_000_000
#: Deepest chain of ``Include`` statements followed (also stops an Include cycle).
MAX_INCLUDE_DEPTH = 8

_RUNS = "runs a program"
_FILES = "reads or writes files other than the checked .geo files"
_MESHES = ("meshes or changes a mesh inside the file, before the size of the mesh is checked; "
           "the solver meshes the geometry itself with [mesh] h")
_VIEWS = "handles post-processing views, which can be saved to files"
_GUI = "acts on gmsh's graphical interface"

#: Words refused wherever they stand as a name, with the reason given to the user.
REFUSED: dict[str, str] = {
    **dict.fromkeys(("SystemCall", "NonBlockingSystemCall", "System", "Shell", "OnelabRun",
                     "OnelabAction", "GmshExecutableName"), _RUNS),
    "ExternalProcess": "is a size field that runs a program",
    "Plugin": "runs a gmsh plugin (plugins read and write views and files)",
    **dict.fromkeys(("Merge", "MergeWithBoundingBox", "Save", "Print", "CreateDir",
                     "ShapeFromFile", "ListFromFile", "FileExists", "SendToServer",
                     "AbsolutePath"), _FILES),
    "Structured": "is a size field that reads a file",
    "GetEnv": "reads the environment of the process",
    "Exit": "ends the whole process (with exit status 0, as if the run had succeeded)",
    "Abort": "stops reading the file half way",
    "Sleep": "pauses the process",
    "SetName": "renames gmsh's model",
    "NewModel": "replaces gmsh's model",
    **dict.fromkeys(("RefineMesh", "AdaptMesh", "RecombineMesh", "OptimizeMesh", "SetOrder",
                     "PartitionMesh", "CreateOverlaps", "Remesh", "RelocateMesh",
                     "ReorientMesh", "TransformMesh", "RenumberMeshNodes",
                     "RenumberMeshElements", "CreateTopology", "CreateGeometry",
                     "ClassifySurfaces", "SetPartition", "Homology", "Cohomology",
                     "Betti"), _MESHES),
    **dict.fromkeys(("S2N", "StringToName"), "turns a string into a command name, which "
                    "could spell any refused command"),
    **dict.fromkeys(("General", "Solver", "PostProcessing", "Options"),
                    "sets or reads gmsh options outside the Mesh and Geometry categories "
                    "(they name programs and files)"),
    **dict.fromkeys(("View", "Alias", "AliasWithOptions", "CopyOptions", "Combine", "T2", "T3",
                     "TextAttributes", "PostView", "Background"), _VIEWS),
    **dict.fromkeys(("Draw", "SetChanged", "UnsplitWindow", "SetCurrentWindow",
                     "SplitCurrentWindowHorizontal", "SplitCurrentWindowVertical", "Slide"),
                    _GUI),
}
# ("Background" is allowed in "Background Field = n;"; see _check_name.)

#: Words of the geometry language that are allowed (gmsh's names are case-sensitive).
SAFE_WORDS = frozenset("""
Abs Acos ArcCos ArcSin ArcTan ArcTan2 Asin Atan Atan2 Ceil Cos Cosh Exp Fabs Floor Fmod Hypot
Log Log10 Max Min Modulo Rand Round Sin Sinh Sqrt Step Tan Tanh Pi Cpu Memory TotalMemory
MPI_Rank MPI_Size GMSH_MAJOR_VERSION GMSH_MINOR_VERSION GMSH_PATCH_VERSION LinSpace LogSpace
List Unique Find Exists GetForced GetForcedStr GetNumber GetString GetValue GetStringValue
Str StrCat Sprintf StrChoice StrCmp StrFind StrLen StrPrefix StrRelative StrReplace StrSub
UpperCase LowerCase LowerCaseIn NameToString N2S DirName CurrentDir CurrentDirectory
CurrentFileName FixRelativePath Today Printf Warning Error
newreg newp newl newc newll newcl news newsl newv newf
DefineConstant DefineNumber DefineString UndefineConstant Struct Name Label Min Max Step
Choices Visible ReadOnly Help Highlight Units Closed AutoCheck
For In EndFor If ElseIf Else EndIf Function Macro Return Call
SetFactory SyncModel BoundingBox Coherence HealShapes Geometry
Point Line Curve Circle Ellipse Ellipsis Spline BSpline Bezier Nurbs Knots Order CatmullRom
Catenary Loop Wire Surface Plane Ruled Compound Volume Sphere PolarSphere Box Block Cylinder
Cone Torus Wedge Ellipsoid Rectangle Disk Quadric Parametric ThruSections ThickSolid Fillet
Chamfer Sewing Degenerated
BooleanUnion BooleanIntersection BooleanDifference BooleanSection BooleanFragments
BooleanFuse BooleanCommon BooleanCut BooleanCoherence Delete Recursive
Translate Rotate Symmetry Dilate Affine Duplicata Boundary CombinedBoundary PointsOf
Intersect Split Extrude Layers Recombine ScaleLastLayer QuadTriAddVerts QuadTriNoNewVerts
RecombLaterals Hole Using Index Physical Parent GeoEntity Mass CenterOfMass MatrixOfInertia
Characteristic Length MeshSize MeshSizeFromBoundary MeshAlgorithm Transfinite Progression
Power Bump Beta Progression_HWall Bump_HWall Beta_HWall Beta_Symmetrical
Beta_Symmetrical_HWall Left Right Alternate AlternateLeft AlternateRight TransfQuadTri
Smoother Periodic Reverse ReverseMesh Embedded SetTag SetMaxTag Show Hide Color ColorTable
Field Distance Threshold MathEval MathEvalAniso Ball Frustum MinAniso IntersectAniso Restrict
Constant Curvature Gradient Laplacian Mean Param Attractor AttractorAnisoCurve BoundaryLayer
AutomaticMeshSizeField Extend Octree
""".split())

# Words after Delete that delete model entities or fields (anything else resets gmsh's state).
_DELETE_OK = frozenset(("{", ";", "Field", "Embedded"))
_ASSIGN = frozenset(("=", "+=", "-=", "*=", "/=", "++", "--"))
_DEFINERS = frozenset(("For", "Function", "Macro", "Struct"))
_OPEN = {"(": ")", "[": "]", "{": "}"}

_TOKEN = re.compile(
    r"""(?P<space>\s+)
      | (?P<comment>/\*.*?\*/|//[^\n]*)
      | (?P<string>"[^"]*"|'[^']*')
      | (?P<number>\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)
      | (?P<name>[A-Za-z_][A-Za-z0-9_]*)
      | (?P<punct>\.\.\.|::|\+=|-=|\*=|/=|\+\+|--|==|!=|<=|>=|>>|<<|\|\||&&|[^\s])
    """,
    re.VERBOSE | re.DOTALL,
)


@dataclass(frozen=True)
class Token:
    """A lexical token of a .geo file: ``kind`` is name, number, string or punct."""

    kind: str
    text: str
    line: int


def tokenize(text: str, name: str = "geometry file") -> list[Token]:
    """Split .geo text into tokens the way gmsh's lexer does, dropping comments.

    Parameters
    ----------
    text : str
        The file's text (decoded as Latin-1, so that every byte maps to one character).
    name : str
        The file name for messages.

    Returns
    -------
    list of Token
        Names, numbers, strings (with their quotes) and punctuation, each with the
        1-based line it starts on.

    Raises
    ------
    MeshError
        For a comment or a string that is not closed: gmsh would read the rest of the
        file differently from any check.
    """
    tokens, line, pos = [], 1, 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        kind = m.lastgroup
        unclosed = text[pos] in "\"'" and kind != "string" or (
            text.startswith("/*", pos) and kind != "comment")
        if unclosed:
            what = "comment" if text[pos] == "/" else "string"
            raise MeshError(
                f"Geometry file {name}, line {line}: a {what} is opened here and never closed; "
                "gmsh would read the rest of the file as part of it. Close it."
            )
        if kind not in ("space", "comment"):
            tokens.append(Token(kind, m.group(), line))
        line += m.group().count("\n")
        pos = m.end()
    return tokens


def check_geo(path: Path) -> list[Path]:
    """Check a .geo file (and the files it includes) before gmsh reads it.

    Parameters
    ----------
    path : Path
        The top .geo file; ``Include`` may only name files inside its folder.

    Returns
    -------
    list of Path
        The resolved paths of every file that gmsh will read, the top file first (for
        the mesh cache key: editing an included file must change the key).

    Raises
    ------
    MeshError
        If any file uses a command that can run programs, touch other files, end or pause
        the process, mesh inside the file, or a name that is neither on the allow-list nor
        defined by the files; if an Include names a file outside the folder, a computed
        name, a missing file or goes deeper than :data:`MAX_INCLUDE_DEPTH`; or if a file
        is larger than :data:`MAX_GEO_BYTES` or has an unclosed comment or string.
    """
    path = Path(path).resolve()
    files: dict[Path, list[Token]] = {}
    _read_tree(path, path.parent, files, chain=())
    defined = set()
    for tokens in files.values():
        defined |= _defined_names(tokens)
    for file, tokens in files.items():
        _check_tokens(tokens, file, defined)
    return list(files)


def _read_tree(path: Path, root: Path, files: dict[Path, list[Token]],
               chain: tuple[Path, ...]) -> None:
    """Tokenize ``path`` and, recursively, the files it includes, into ``files``.

    ``chain`` holds the files whose Include led here: gmsh would follow a cycle forever.
    """
    if path in files:
        return
    size = path.stat().st_size
    if size > MAX_GEO_BYTES:
        raise MeshError(
            f"Geometry file {path.name} has {size} bytes, more than the {MAX_GEO_BYTES} that "
            "are read; a container outline needs far less. Simplify the geometry."
        )
    tokens = tokenize(path.read_bytes().decode("latin-1"), path.name)
    files[path] = tokens
    for k, tok in enumerate(tokens):
        if tok.kind == "name" and tok.text == "Include" and not _after_member(tokens, k):
            child = _include_target(tokens, k, path, root)
            if child in chain or child == path or len(chain) + 1 > MAX_INCLUDE_DEPTH:
                raise MeshError(
                    f"Geometry file {path.name}, line {tok.line}: Include of {child.name} "
                    f"makes a cycle or goes more than {MAX_INCLUDE_DEPTH} files deep, which "
                    "gmsh would follow until it fails; refused."
                )
            _read_tree(child, root, files, (*chain, path))


def _include_target(tokens: list[Token], k: int, path: Path, root: Path) -> Path:
    """The file that the ``Include`` at ``tokens[k]`` reads, if it is a safe one."""
    line = tokens[k].line
    where = f"Geometry file {path.name}, line {line}: Include"
    arg = tokens[k + 1] if k + 1 < len(tokens) else None
    end = tokens[k + 2] if k + 2 < len(tokens) else None
    if arg is None or arg.kind != "string" or end is None or end.text != ";":
        raise MeshError(
            f"{where} must name its file by a plain string literal, as in Include "
            "\"part.geo\"; a computed file name (StrCat, Sprintf, a variable) cannot be checked "
            "and is refused."
        )
    name = arg.text[1:-1]
    target = (path.parent / name).resolve()  # gmsh resolves relative to the including file
    if not target.is_relative_to(root):
        raise MeshError(
            f"{where} \"{name}\" reads {target}, outside the folder {root} of the geometry "
            "file (after following symlinks); only files in that folder may be included."
        )
    if target.suffix.lower() != ".geo" or not target.is_file():
        raise MeshError(
            f"{where} \"{name}\": there is no .geo file {target}; only existing .geo files in "
            f"the folder {root} may be included."
        )
    return target


def _after_member(tokens: list[Token], k: int) -> bool:
    """Whether ``tokens[k]`` is a member name (after ``.`` or ``::``), not a command."""
    return k > 0 and tokens[k - 1].text in (".", "::")


def _skip_group(tokens: list[Token], k: int) -> int:
    """Index just past the bracket group opening at ``tokens[k]`` (or ``k`` if none)."""
    if k >= len(tokens) or tokens[k].text not in _OPEN:
        return k
    depth = 0
    for j in range(k, len(tokens)):
        text = tokens[j].text
        if text in _OPEN:
            depth += 1
        elif text in _OPEN.values():
            depth -= 1
            if depth == 0:
                return j + 1
    return len(tokens)


def _defined_names(tokens: list[Token]) -> set[str]:
    """Names the file defines: assigned (with any indices), loop variables, macros, structs."""
    names = set()
    for k, tok in enumerate(tokens):
        if tok.kind != "name" or tok.text in REFUSED or tok.text in SAFE_WORDS:
            continue
        if k > 0 and tokens[k - 1].text in _DEFINERS:
            names.add(tok.text)
            continue
        j = k + 1
        while j < len(tokens) and tokens[j].text in ("[", "(", "~"):
            j = _skip_group(tokens, j + 1 if tokens[j].text == "~" else j)
        if j < len(tokens) and tokens[j].text in _ASSIGN:
            names.add(tok.text)
    return names


def _check_tokens(tokens: list[Token], path: Path, defined: set[str]) -> None:
    """Refuse the first name in ``tokens`` that is not allowed."""
    for k, tok in enumerate(tokens):
        if tok.kind == "name" and not _after_member(tokens, k):
            reason = _check_name(tokens, k, defined)
            if reason:
                raise MeshError(
                    f"Geometry file {path.name}, line {tok.line}: {tok.text!r} {reason}, so "
                    "the file is refused before gmsh reads it. A container .geo file may only "
                    "build geometry: points, curves, surfaces, OpenCASCADE shapes and boolean "
                    "operations, transforms, physical groups, mesh sizes and size fields, "
                    "Mesh.* and Geometry.* options, variables, loops and macros, and Include "
                    "of .geo files in its own folder."
                )


def _check_name(tokens: list[Token], k: int, defined: set[str]) -> str | None:
    """Why the name at ``tokens[k]`` is refused, or None if it is allowed."""
    word = tokens[k].text
    nxt = tokens[k + 1].text if k + 1 < len(tokens) else ""
    if word == "Background" and nxt == "Field":  # Background Field = n; sets the size field
        return None
    if word in REFUSED:
        return REFUSED[word]
    if word in ("Mesh", "Geometry") and nxt == ".":
        return None  # an option of the mesh or geometry category
    if word == "Mesh":
        return _MESHES
    if word == "Delete" and nxt not in _DELETE_OK:
        return (f"{nxt} resets gmsh's state (only model entities and fields may be deleted, "
                "as in Delete {Surface{1};})")
    if word in ("Printf", "Warning", "Error"):
        end = _skip_group(tokens, k + 1)
        if end < len(tokens) and tokens[end].text in (">", ">>"):
            return f"with > or >> writes to a file ({_FILES})"
    if word == "Include":
        return None  # its target was checked when the files were read
    if word in SAFE_WORDS or word in defined:
        return None
    if k > 0 and tokens[k - 1].text == "Color":
        return None  # a colour name, as in Color Red {Surface{1};}
    return ("is not a word of gmsh's geometry language that this tool allows, nor a name the "
            "file defines")
