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
``.geo`` file by a relative path below the folder of the including file: letters, digits,
``_ + - .`` and ``/`` only, no component starting with a dot (so no ``..``), no drive
letter or absolute path, and no symlink at any component (each is checked with ``lstat``
and the file is opened with ``O_NOFOLLOW``), at most :data:`MAX_INCLUDE_DEPTH` deep. gmsh
resolves an Include against the path it opened, not the resolved file, and takes a name
such as ``"q:/x.geo"`` as absolute; so that gmsh and this check can never disagree about
which file an Include reads, gmsh is never given a user's path at all: :func:`check_geo`
returns the checked text with every Include replaced by the checked text of its file
(:class:`CheckedGeo`), and the mesher merges that one flattened file from a private
folder. gmsh's Include is textual (the file is parsed at that point, with the same global
variables), so the flattened file means the same, except that ``CurrentDir`` and
``CurrentFileName`` name the private copy.

``Delete`` is allowed for model entities only (``Delete {...}``, ``Recursive Delete {...}``,
``Delete;`` inside a boolean operation, ``Delete Field[n]``, ``Delete Embedded {...}``):
gmsh's ``Delete`` never removes files, but ``Delete All``/``Model``/``Options``/``Variables``
reset gmsh's state and are refused. ``Exit`` is refused because it ends the whole Python
process (with exit status 0, which would look like success).

``Printf``, ``Warning`` and ``Error`` are refused: they hand a format string from the file
to C's ``printf`` (a ``%s`` or ``%n`` crashes gmsh or writes memory), and a container
geometry has nothing to print (gmsh's terminal is silenced). ``Sprintf``, which names
physical groups, is kept only with a string literal of at most :data:`MAX_FORMAT_CHARS`
characters whose conversions are ``%e``, ``%g`` (upper case too) with at most two-digit
width and precision, or ``%%``: those read a double and write a bounded number of
characters, whatever the arguments.

The files are read once (:func:`~fem_granular.safe_read.read_regular`: regular files
only, at most :data:`MAX_GEO_BYTES` each) and tokenized once, and the whole tree is
bounded to :data:`MAX_GEO_TOKENS` tokens and, flattened, :data:`MAX_GEO_BYTES` characters,
so a hostile file costs bounded time and memory before gmsh sees it. No name, number or
string may be longer than :data:`MAX_TOKEN_CHARS`: gmsh copies them into fixed buffers for
its messages, and overflows them.
"""

from __future__ import annotations

import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path

from fem_granular.errors import MeshError
from fem_granular.safe_read import read_regular

__all__ = ["MAX_FORMAT_CHARS", "MAX_GEO_BYTES", "MAX_GEO_TOKENS", "MAX_INCLUDE_DEPTH",
           "MAX_TOKEN_CHARS", "REFUSED", "SAFE_WORDS", "CheckedGeo", "Token", "check_geo",
           "tokenize"]

#: Largest .geo file read (bytes), and largest flattened text; a container outline is a few
#: kilobytes.
MAX_GEO_BYTES = 10_000_000
#: Most tokens in the files of a .geo tree, each file counted once (a digitised wall of
#: 7e4 points has about 1e6): a file of one-character tokens is refused here instead of
#: costing gigabytes.
MAX_GEO_TOKENS = 1_000_000
#: Longest name, number or string (with its quotes): gmsh formats names and strings into
#: its messages in a 1024-byte buffer, and a defined variable of 3000 characters used
#: wrongly crashes it (SIGSEGV).
MAX_TOKEN_CHARS = 200
#: Longest ``Sprintf`` format literal: gmsh formats each piece of it (with one conversion)
#: into a 256-byte buffer, which a piece of 64 characters and a conversion of at most
#: two-digit width and precision (about 110 characters) cannot overflow.
MAX_FORMAT_CHARS = 64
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
    **dict.fromkeys(("Printf", "Warning", "Error"),
                    "prints through a C format string taken from the file (a hostile one "
                    "crashes gmsh), and a container geometry has nothing to print"),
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
CurrentFileName FixRelativePath Today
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
# A plain relative path of a .geo file: no absolute or drive-like name, no "." or ".."
# component (none may start with a dot), no backslash, no space.
_INCLUDE_NAME = re.compile(r"(?:[A-Za-z0-9_+-][A-Za-z0-9_.+-]*/)*[A-Za-z0-9_+-][A-Za-z0-9_.+-]*"
                           r"\.[gG][eE][oO]")
# A Sprintf format whose conversions each read one double and write a bounded text.
_SAFE_FORMAT = re.compile(r"(?:[^%]|%%|%[-+ #0]*[0-9]{0,2}(?:\.[0-9]{1,2})?[eEgG])*")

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


@dataclass(frozen=True, slots=True)
class Token:
    """A lexical token of a .geo file: ``kind`` is name, number, string or punct; ``pos`` is
    the offset of its first character in the file's text."""

    kind: str
    text: str
    line: int
    pos: int


@dataclass(frozen=True)
class CheckedGeo:
    """A checked .geo file, as gmsh is to read it.

    ``text`` is the top file with every ``Include`` statement replaced by the (checked,
    flattened) text of its file: all that gmsh is given. ``files`` are the paths of the
    files read, the top file first.
    """

    text: str
    files: list[Path]


def tokenize(text: str, name: str = "geometry file", limit: int = MAX_GEO_TOKENS) -> list[Token]:
    """Split .geo text into tokens the way gmsh's lexer does, dropping comments.

    Parameters
    ----------
    text : str
        The file's text (decoded as Latin-1, so that every byte maps to one character).
    name : str
        The file name for messages.
    limit : int
        Most tokens accepted.

    Returns
    -------
    list of Token
        Names, numbers, strings (with their quotes) and punctuation, each with the
        1-based line it starts on and its offset.

    Raises
    ------
    MeshError
        For a comment or a string that is not closed (gmsh would read the rest of the
        file differently from any check), a token longer than :data:`MAX_TOKEN_CHARS`, or
        more than ``limit`` tokens.
    """
    tokens: list[Token] = []
    line, counted = 1, 0
    for m in _TOKEN.finditer(text):  # every character is matched: the matches are contiguous
        kind, pos = m.lastgroup, m.start()
        if kind == "space" or kind == "comment":
            continue
        line += text.count("\n", counted, pos)
        counted = pos
        if kind == "punct" and (text[pos] in "\"'" or text.startswith("/*", pos)):
            what = "comment" if text[pos] == "/" else "string"
            raise MeshError(
                f"Geometry file {name}, line {line}: a {what} is opened here and never closed; "
                "gmsh would read the rest of the file as part of it. Close it."
            )
        if len(tokens) == limit:
            raise MeshError(
                f"Geometry file {name}, line {line}: the geometry has more than "
                f"{MAX_GEO_TOKENS} tokens (words, numbers and signs, with its Includes), far "
                "more than a container outline needs; refused before gmsh reads it. "
                "Simplify the geometry."
            )
        if m.end() - pos > MAX_TOKEN_CHARS:
            raise MeshError(
                f"Geometry file {name}, line {line}: a {kind} of {m.end() - pos} characters, "
                f"more than the {MAX_TOKEN_CHARS} allowed (gmsh overflows its message buffer "
                "on long names and strings); shorten it."
            )
        tokens.append(Token(kind, m.group(), line, pos))
    return tokens


# A file read by check_geo: its text, its tokens, and its Includes as (start, end, file)
# with [start, end) the span of the statement in the text.
_File = tuple[str, list[Token], list[tuple[int, int, Path]]]


def check_geo(path: Path) -> CheckedGeo:
    """Check a .geo file (and the files it includes) and flatten it for gmsh.

    Parameters
    ----------
    path : Path
        The top .geo file; ``Include`` may only name files below its folder.

    Returns
    -------
    CheckedGeo
        The flattened text, the only text gmsh is given, and the files read (the mesh
        cache key is the flattened text: editing an included file changes it).

    Raises
    ------
    MeshError
        If any file uses a command that can run programs, touch other files, end or pause
        the process, print, mesh inside the file, or a name that is neither on the
        allow-list nor defined by the files; if an Include names a file by anything but a
        plain relative path below the including file's folder, through a symlink, a computed
        name, a missing file or goes deeper than :data:`MAX_INCLUDE_DEPTH`; if a file has an
        unclosed comment or string; or if the tree is larger than :data:`MAX_GEO_TOKENS`
        tokens or, flattened, :data:`MAX_GEO_BYTES` characters.
    ~fem_granular.safe_read.UnsafeFileError
        If the top file is not a regular file of at most :data:`MAX_GEO_BYTES` bytes.
    """
    path = Path(path).resolve()
    files: dict[Path, _File] = {}
    _read_tree(path, files, chain=())
    defined = set()
    for _, tokens, _ in files.values():
        defined |= _defined_names(tokens)
    for file, (_, tokens, _) in files.items():
        _check_tokens(tokens, file, defined)
    size = _flat_size(path, files, {})
    if size > MAX_GEO_BYTES:
        raise MeshError(
            f"Geometry file {path.name} has {size} characters with its Includes in place, more "
            f"than the {MAX_GEO_BYTES} that are read; a container outline needs far less. "
            "Simplify the geometry."
        )
    return CheckedGeo(_flatten(path, files, {}), list(files))


def _read_tree(path: Path, files: dict[Path, _File], chain: tuple[Path, ...]) -> None:
    """Read and tokenize ``path`` and, recursively, the files it includes, into ``files``.

    ``chain`` holds the files whose Include led here: gmsh would follow a cycle forever.
    A file included twice is read once. The top file (empty ``chain``) is the resolved path
    the case names; an included one is opened without following a symlink.
    """
    if path in files:
        return
    used = sum(len(tokens) for _, tokens, _ in files.values())
    data = read_regular(path, "Geometry file", MAX_GEO_BYTES, follow=not chain)
    text = data.decode("latin-1")
    tokens = tokenize(text, path.name, MAX_GEO_TOKENS - used)
    includes: list[tuple[int, int, Path]] = []
    files[path] = (text, tokens, includes)
    for k, tok in enumerate(tokens):
        if tok.kind == "name" and tok.text == "Include" and not _after_member(tokens, k):
            child = _include_target(tokens, k, path)
            if child in chain or child == path or len(chain) + 1 > MAX_INCLUDE_DEPTH:
                raise MeshError(
                    f"Geometry file {path.name}, line {tok.line}: Include of {child.name} "
                    f"makes a cycle or goes more than {MAX_INCLUDE_DEPTH} files deep, which "
                    "gmsh would follow until it fails; refused."
                )
            includes.append((tok.pos, tokens[k + 2].pos + 1, child))
            _read_tree(child, files, (*chain, path))


def _include_target(tokens: list[Token], k: int, path: Path) -> Path:
    """The file that the ``Include`` at ``tokens[k]`` of ``path`` names, if it is a safe one.

    Each component below ``path``'s folder is checked with ``lstat``: no symlink, folders
    on the way, a regular file at the end (opened with ``O_NOFOLLOW`` when it is read).
    """
    where = f"Geometry file {path.name}, line {tokens[k].line}: Include"
    arg = tokens[k + 1] if k + 1 < len(tokens) else None
    end = tokens[k + 2] if k + 2 < len(tokens) else None
    if arg is None or arg.kind != "string" or end is None or end.text != ";":
        raise MeshError(
            f"{where} must name its file by a plain string literal, as in Include "
            "\"part.geo\"; a computed file name (StrCat, Sprintf, a variable) cannot be checked "
            "and is refused."
        )
    name = arg.text[1:-1]
    allowed = ("only a relative path below the including file's folder, of letters, digits, "
               "'_+-.' and '/', no component starting with a dot, ending in .geo, with no "
               "symlink on the way, may be included")
    if not _INCLUDE_NAME.fullmatch(name):
        raise MeshError(f"{where} \"{name}\" is refused: {allowed}.")
    target, parts = path.parent, name.split("/")
    for i, part in enumerate(parts):
        target = target / part
        try:
            mode = os.lstat(target).st_mode
        except OSError as err:
            raise MeshError(f"{where} \"{name}\": {target} cannot be read ({err.strerror}); "
                            f"{allowed}.") from err
        last = i == len(parts) - 1
        if stat.S_ISLNK(mode) or not (stat.S_ISREG(mode) if last else stat.S_ISDIR(mode)):
            kind = "a symlink" if stat.S_ISLNK(mode) else "not a regular file or folder"
            raise MeshError(f"{where} \"{name}\": {target} is {kind}; {allowed}.")
    return target


def _flat_size(path: Path, files: dict[Path, _File], done: dict[Path, int]) -> int:
    """Length of :func:`_flatten` of ``path``, without building it (a file included many
    times over could make gigabytes); ``done`` memoizes."""
    if path not in done:
        text, _, includes = files[path]
        done[path] = len(text) + sum(_flat_size(child, files, done) + 2 - (end - begin)
                                     for begin, end, child in includes)
    return done[path]


def _flatten(path: Path, files: dict[Path, _File], done: dict[Path, str]) -> str:
    """The text of ``path`` with each Include replaced by the flattened included text.

    Newlines around an included text end a last line that is a ``//`` comment, as the end
    of the included file does for gmsh. ``done`` memoizes the files flattened so far.
    """
    if path not in done:
        text, _, includes = files[path]
        pieces, start = [], 0
        for begin, end, child in includes:
            pieces += [text[start:begin], "\n", _flatten(child, files, done), "\n"]
            start = end
        pieces.append(text[start:])
        done[path] = "".join(pieces)
    return done[path]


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


def _format_problem(tokens: list[Token], k: int) -> str | None:
    """Why the ``Sprintf`` at ``tokens[k]`` is refused, or None if its format is safe."""
    fmt = tokens[k + 2] if k + 2 < len(tokens) and tokens[k + 1].text == "(" else None
    if (fmt is not None and fmt.kind == "string" and len(fmt.text) - 2 <= MAX_FORMAT_CHARS
            and _SAFE_FORMAT.fullmatch(fmt.text[1:-1])):
        return None
    return ("hands its format to C's printf; it is allowed only with a string literal of at "
            f"most {MAX_FORMAT_CHARS} characters whose conversions are %e, %g, %E or %G (flags, "
            "width and precision of at most two digits) or %%, as in Sprintf(\"ring %g\", n)")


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
    if word == "Sprintf":
        return _format_problem(tokens, k)
    if word == "Include":
        return None  # its target was checked when the files were read
    if word in SAFE_WORDS or word in defined:
        return None
    if k > 0 and tokens[k - 1].text == "Color":
        return None  # a colour name, as in Color Red {Surface{1};}
    return ("is not a word of gmsh's geometry language that this tool allows, nor a name the "
            "file defines")
