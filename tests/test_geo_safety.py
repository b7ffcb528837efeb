"""Tests for fem_granular.geo_safety: a .geo file that could run programs or touch files is
refused before gmsh reads it (issue 16, item 1), and harmless files still mesh.

Every refusal is checked for the file name, the line and the command word; the commands
that would leave a trace are given a sentinel file to create, which must not appear.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import gmsh
import numpy as np
import pytest
from conftest import make_case

from fem_granular import geo_safety, meshing
from fem_granular.cli import main
from fem_granular.errors import InputError, MeshError
from fem_granular.geo_safety import check_geo, tokenize
from fem_granular.mesh_sizes import MeshOptions
from fem_granular.meshing import build_mesh, generate_mesh
from fem_granular.shapes import parse_container

PROJECT = Path(__file__).resolve().parents[1]

# A disk of radius 3 (OpenCASCADE); the statement under test goes on line 4.
DISK = 'SetFactory("OpenCASCADE");\nr = 3;\nDisk(1) = {0, 0, 0, r};\n'

# (statement on line 4, the word the refusal must name). {s} is a sentinel file path.
REFUSED = {
    "SystemCall": ('SystemCall "touch {s}";', "SystemCall"),
    "NonBlockingSystemCall": ('NonBlockingSystemCall "touch {s}";', "NonBlockingSystemCall"),
    "System": ('System "touch {s}";', "System"),
    "Shell": ('Shell "touch {s}";', "Shell"),
    "OnelabRun": ('OnelabRun("x", "touch {s}");', "OnelabRun"),
    "OnelabRun_command": ('OnelabRun "touch {s}";', "OnelabRun"),
    "OnelabAction": ('OnelabAction "run";', "OnelabAction"),
    "S2N": ('S2N["SystemCall"] "touch {s}";', "S2N"),
    "S2N_StrCat": ('c = StrCat("System", "Call");\nS2N[c] "touch {s}";', "S2N"),
    "StringToName": ('StringToName["SystemCall"] "touch {s}";', "StringToName"),
    "variable_named_SystemCall": ('SystemCall = 1;\nSystemCall "touch {s}";', "SystemCall"),
    "Merge": ('Merge "other.msh";', "Merge"),
    "MergeWithBoundingBox": ('MergeWithBoundingBox "other.msh";', "MergeWithBoundingBox"),
    "Save": ('Save "{s}";', "Save"),
    "Print": ('Print "{s}";', "Print"),
    "Printf_to_file": ('Printf("x") > "{s}";', "Printf"),
    "Printf_append": ('Printf("%g", r) >> "{s}";', "Printf"),
    "Printf": ('Printf("%s%s%s%s%n");', "Printf"),
    "Warning": ('Warning("%s");', "Warning"),
    "Error": ('Error("%n", r);', "Error"),
    "Sprintf_s": ('x = Sprintf("%s%s%s", r);', "Sprintf"),
    "Sprintf_n": ('x = Sprintf("%g%n", r, r);', "Sprintf"),
    "Sprintf_f": ('x = Sprintf("%f", 1e308);', "Sprintf"),
    "Sprintf_wide": ('x = Sprintf("%999g", r);', "Sprintf"),
    "Sprintf_long": ('x = Sprintf("' + 'a' * 65 + '");', "Sprintf"),
    "Sprintf_variable": ('f = "%s";\nx = Sprintf(f, r);', "Sprintf"),
    "Delete_All": ("Delete All;", "Delete"),
    "Delete_Model": ("Delete Model;", "Delete"),
    "Delete_Options": ("Delete Options;", "Delete"),
    "Delete_Variables": ("Delete Variables;", "Delete"),
    "CreateDir": ('CreateDir "{s}";', "CreateDir"),
    "ShapeFromFile": ('v() = ShapeFromFile("part.brep");', "ShapeFromFile"),
    "ListFromFile": ('x() = ListFromFile["data.txt"];', "ListFromFile"),
    "FileExists": ('x = FileExists("data.txt");', "FileExists"),
    "GetEnv": ('home = GetEnv("HOME");', "GetEnv"),
    "Exit": ("Exit;", "Exit"),
    "Abort": ("Abort;", "Abort"),
    "Sleep": ("Sleep 100;", "Sleep"),
    "SetName": ('SetName "x";', "SetName"),
    "NewModel": ("NewModel;", "NewModel"),
    "Mesh_command": ("Mesh 2;", "Mesh"),
    "RefineMesh": ("RefineMesh;", "RefineMesh"),
    "OptimizeMesh": ('OptimizeMesh "Netgen";', "OptimizeMesh"),
    "Coherence_Mesh": ("Coherence Mesh;", "Mesh"),
    "Plugin": ("Plugin(Crack).Run;", "Plugin"),
    "ExternalProcess_field": ("Field[1] = ExternalProcess;", "ExternalProcess"),
    "Structured_field": ("Field[1] = Structured;", "Structured"),
    "General_option": ("General.Terminal = 1;", "General"),
    "Solver_option": ('Solver.Executable0 = "/bin/sh";', "Solver"),
    "PostProcessing_option": ("PostProcessing.Format = 1;", "PostProcessing"),
    "View": ('View "v" { SP(0, 0, 0){1}; };', "View"),
    "Draw": ("Draw;", "Draw"),
    "unknown_word": ("Frobnicate 3;", "Frobnicate"),
}


def mesh_area(mesh) -> float:
    """Total area of the triangles of a Mesh2D."""
    p = mesh.points[mesh.triangles]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return 0.5 * float(np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]).sum())


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", REFUSED)
def test_dangerous_command_is_refused_with_its_line(name, tmp_path):
    statement, word = REFUSED[name]
    sentinel = tmp_path / "SENTINEL"
    geo = write(tmp_path / "evil.geo", DISK + statement.replace("{s}", str(sentinel)) + "\n")
    # the statement starts on line 4; the first line naming the word is refused
    line = 4 + next(k for k, text in enumerate(statement.splitlines()) if word in text)
    with pytest.raises(MeshError) as err:
        check_geo(geo)
    message = str(err.value)
    assert f"evil.geo, line {line}: '{word}'" in message, message
    assert "refused" in message
    # through the mesh builder too (the hook right before gmsh.merge): nothing has run
    spec = parse_container({"shape": "file", "path": "evil.geo"}, tmp_path)
    with pytest.raises(MeshError, match=f"line {line}"):
        build_mesh(spec, MeshOptions(h=1.0), tmp_path / "cache")
    assert not sentinel.exists()


def test_gmsh_itself_would_run_the_command(tmp_path):
    """The threat is real: gmsh.merge of such a file runs the shell command (so a test
    above that finds no sentinel file shows the check, not gmsh, stopped it)."""
    sentinel = tmp_path / "SENTINEL"
    geo = write(tmp_path / "evil.geo", DISK + f'SystemCall "touch {sentinel}";\n')
    code = ("import gmsh, sys; gmsh.initialize(readConfigFiles=False, interruptible=False); "
            "gmsh.option.setNumber('General.Terminal', 0); gmsh.merge(sys.argv[1])")
    subprocess.run([sys.executable, "-c", code, str(geo)], check=True, timeout=60)
    assert sentinel.exists()


def test_gmsh_exit_in_a_geo_would_end_the_process_with_status_0(tmp_path):
    """Why Exit is refused: gmsh.merge ends the calling Python process, reporting success."""
    geo = write(tmp_path / "exit.geo", DISK + "Exit;\n")
    code = ("import gmsh, sys; gmsh.initialize(readConfigFiles=False, interruptible=False); "
            "gmsh.option.setNumber('General.Terminal', 0); gmsh.merge(sys.argv[1]); "
            "print('still running')")
    done = subprocess.run([sys.executable, "-c", code, str(geo)], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0 and "still running" not in done.stdout


def write_case(path: Path, geo: str) -> Path:
    """A short case file (TOML) whose container is the .geo file ``geo``."""
    case = make_case({"shape": "file", "path": geo}, 1.0, dt=0.5, t_end=1.0,
                     initial={"psi": "noise", "amplitude": 0.1, "seed": 1})
    # json renders these strings and numbers as TOML does
    lines = [f"[{name}]\n" + "\n".join(f"{k} = {json.dumps(v)}" for k, v in table.items())
             for name, table in case.items()]
    return write(path, "\n\n".join(lines) + "\n")


def test_cli_refuses_the_case_with_exit_2_and_runs_nothing(tmp_path, capsys):
    sentinel = tmp_path / "SENTINEL"
    write(tmp_path / "evil.geo", DISK + f'SystemCall "touch {sentinel}";\n')
    case = write_case(tmp_path / "case.toml", "evil.geo")
    code = main(["run", str(case), "-o", str(tmp_path / "run"), "-q"])
    err = capsys.readouterr().err
    assert code == 2
    assert "evil.geo, line 4: 'SystemCall' runs a program" in err
    assert "Traceback" not in err
    assert not sentinel.exists()


HARMLESS = """\
// SystemCall "touch {s}"; Include "/etc/passwd"; Exit; Merge "x.msh";
/* Save "{s}"; Print "{s}";
   Delete All; S2N["SystemCall"] "touch {s}"; General.Terminal = 1; */
words = Sprintf("SystemCall, Exit and Include are only words here");
label = "Include";
note = 'SystemCall "touch {s}"';
SetFactory("OpenCASCADE");
Mesh.Algorithm = 6;
Geometry.Tolerance = 1e-8;
lc = 3;
Disk(1) = {{0, 0, 0, lc}};
Physical Surface("Merge Save Print") = {{1}};
"""


def test_comments_and_strings_do_not_trigger_refusals(tmp_path):
    sentinel = tmp_path / "SENTINEL"
    geo = write(tmp_path / "harmless.geo", HARMLESS.format(s=sentinel))
    assert check_geo(geo).files == [geo.resolve()]
    spec = parse_container({"shape": "file", "path": "harmless.geo"}, tmp_path)
    mesh = build_mesh(spec, MeshOptions(h=0.5), tmp_path / "cache")
    area = mesh_area(mesh)
    # chord deficit of edges <= h on a circle of radius 3: 2 pi R h^2 / (12 R) = 0.13
    assert abs(area - math.pi * 9.0) < 0.2
    assert not sentinel.exists()


def test_the_shipped_guitar_passes_and_meshes(tmp_path):
    guitar = PROJECT / "meshes" / "guitar.geo"
    assert check_geo(guitar).files == [guitar.resolve()]
    spec = parse_container({"shape": "file", "path": str(guitar)}, tmp_path)
    mesh = build_mesh(spec, MeshOptions(h=1.0), tmp_path / "cache")
    area = mesh_area(mesh)
    # the file says: area 3600 to 0.1 %; the polygon loses at most 2 x 235 x 1^2 / (12 x 21)
    assert abs(area - 3600.0) < 0.001 * 3600 + 2.0


VARIED = """\
// A geometry using many constructs of the built-in kernel
DefineConstant[ lc = {0.5, Min 0.1, Max 2, Step 0.1, Name "Parameters/lc"} ];
R = 3; n = 6;
Point(1) = {0, 0, 0, lc};
For i In {0:n-1}
  p[i] = newp;
  Point(p[i]) = {R * Cos(2 * Pi * i / n), R * Sin(2 * Pi * i / n), 0, lc};
EndFor
For i In {0:n-1}
  l[i] = newl;
  Line(l[i]) = {p[i], p[(i + 1) % n]};
EndFor
Curve Loop(1) = {l[]};
If (#l[] == n)
  Plane Surface(1) = {1};
ElseIf (n < 3)
  m = Sprintf("too few sides: %g", n);
Else
  m = "unexpected";
EndIf
Function MakeHole
  c = newp; Point(c) = {cx, cy, 0, lc / 2};
  Return
cx = 0.5; cy = 0.2; Call MakeHole;
Point{c} In Surface{1};
Transfinite Curve{l[0]} = 8 Using Progression 1.1;
Mesh.Algorithm = 6; Mesh.MeshSizeFactor = 1;
Geometry.Tolerance = 1e-9;
Field[1] = Distance; Field[1].PointsList = {c};
Field[2] = Threshold; Field[2].InField = 1; Field[2].SizeMin = lc / 4; Field[2].SizeMax = lc;
Field[2].DistMin = 0.2; Field[2].DistMax = 1;
Background Field = 2;
name = Sprintf("hexagon %g", R);
Physical Surface(StrCat("domain ", name)) = {1};
Physical Curve("wall") = {l[]};
Color Red { Surface{1}; }
Hide {:}
Show {:}
"""


def test_a_varied_geometry_file_passes_and_meshes(tmp_path):
    """Variables, loops, conditionals, macros, fields, options, physical groups, colours:
    the allow-list lets a real geometry file through (gmsh reads it without a warning)."""
    geo = write(tmp_path / "hexagon.geo", VARIED)
    assert check_geo(geo).files == [geo.resolve()]
    spec = parse_container({"shape": "file", "path": "hexagon.geo"}, tmp_path)
    mesh = build_mesh(spec, MeshOptions(h=0.5), tmp_path / "cache")
    # the regular hexagon of radius 3 has straight walls: its area 3 sqrt(3) / 2 R^2 exactly
    assert mesh_area(mesh) == pytest.approx(1.5 * math.sqrt(3) * 9.0, rel=1e-9)


PART = "a = 2;\nPoint(1) = {0, 0, 0};\nPoint(2) = {a, 0, 0};\nPoint(3) = {a, 1, 0};\n"
MAIN = ('Include "sub/part.geo";\nPoint(4) = {0, 1, 0};\n'
        "Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};\n"
        "Curve Loop(1) = {1, 2, 3, 4};\nPlane Surface(1) = {1};\n")


def test_include_of_a_safe_file_in_the_folder_is_allowed(tmp_path):
    part = write(tmp_path / "case" / "sub" / "part.geo", PART)
    main_geo = write(tmp_path / "case" / "main.geo", MAIN)
    assert check_geo(main_geo).files == [main_geo.resolve(), part.resolve()]
    spec = parse_container({"shape": "file", "path": "main.geo"}, tmp_path / "case")
    mesh = build_mesh(spec, MeshOptions(h=0.25), tmp_path / "cache")
    area = mesh_area(mesh)
    assert area == pytest.approx(2.0, rel=1e-12)  # the 2 x 1 rectangle of the two files
    # the included file is part of the cache key: editing it gives a new mesh
    first = generate_mesh(spec, MeshOptions(h=0.25), tmp_path / "cache")
    write(part, PART.replace("a = 2;", "a = 3;"))
    assert generate_mesh(spec, MeshOptions(h=0.25), tmp_path / "cache") != first


def test_an_included_file_is_checked_too(tmp_path):
    sentinel = tmp_path / "SENTINEL"
    write(tmp_path / "case" / "sub" / "part.geo", PART + f'SystemCall "touch {sentinel}";\n')
    main_geo = write(tmp_path / "case" / "main.geo", MAIN)
    with pytest.raises(MeshError, match="part.geo, line 5: 'SystemCall'"):
        check_geo(main_geo)


@pytest.mark.parametrize("include, words", [
    ('Include "../outside.geo";', ["is refused", "no component starting with a dot"]),
    ('Include "link.geo";', ["link.geo is a symlink"]),  # a symlink pointing out
    ('Include "inside.geo";', ["inside.geo is a symlink"]),  # even one pointing in
    ('Include "linkdir/part.geo";', ["linkdir is a symlink"]),  # a folder on the way
    (f'Include "{Path("/etc/hostname")}";', ["is refused", "relative path"]),
    ('Include "q:/x.geo";', ["is refused", "relative path"]),  # absolute for gmsh
    ('Include "./sub/part.geo";', ["is refused"]),
    ('Include "sub//part.geo";', ["is refused"]),
    ('Include "sub\\part.geo";', ["is refused"]),
    ('Include StrCat("sub/", "part.geo");', ["plain string literal"]),
    ("f = 'part.geo';\nInclude f;", ["plain string literal"]),
    ('Include "missing.geo";', ["cannot be read"]),
    ('Include "notes.txt";', ["is refused"]),
    ('Include "sub.geo";', ["not a regular file"]),  # a folder
])
def test_unsafe_includes_are_refused(include, words, tmp_path):
    write(tmp_path / "outside.geo", PART)
    (tmp_path / "case").mkdir()
    (tmp_path / "case" / "link.geo").symlink_to(tmp_path / "outside.geo")
    write(tmp_path / "case" / "notes.txt", PART)
    write(tmp_path / "case" / "sub" / "part.geo", PART)
    (tmp_path / "case" / "sub.geo").mkdir()
    (tmp_path / "case" / "inside.geo").symlink_to(tmp_path / "case" / "sub" / "part.geo")
    (tmp_path / "case" / "linkdir").symlink_to(tmp_path / "case" / "sub")
    main_geo = write(tmp_path / "case" / "main.geo", DISK + include + "\n")
    line = 3 + len(include.splitlines())
    with pytest.raises(MeshError) as err:
        check_geo(main_geo)
    assert f"main.geo, line {line}: Include" in str(err.value)
    for word in words:
        assert word in str(err.value)


def test_include_cycles_and_deep_chains_are_refused(tmp_path):
    write(tmp_path / "a.geo", 'Include "b.geo";\n')
    write(tmp_path / "b.geo", 'Point(1) = {0, 0, 0};\nInclude "a.geo";\n')
    with pytest.raises(MeshError, match="b.geo, line 2: Include of a.geo makes a cycle"):
        check_geo(tmp_path / "a.geo")
    depth = geo_safety.MAX_INCLUDE_DEPTH + 1
    for k in range(depth):
        write(tmp_path / f"c{k}.geo", f'Include "c{k + 1}.geo";\n')
    write(tmp_path / f"c{depth}.geo", "Point(1) = {0, 0, 0};\n")
    with pytest.raises(MeshError, match="deep"):
        check_geo(tmp_path / "c0.geo")
    # one less is fine
    assert len(check_geo(tmp_path / "c1.geo").files) == depth


@pytest.mark.parametrize("text, line, what", [
    ('Point(1) = {0, 0, 0};\n/* never closed\nSystemCall "x";\n', 2, "comment"),
    ('Point(1) = {0, 0, 0};\nname = "never closed;\nSystemCall "x";\n', 3, "string"),
])
def test_unclosed_comments_and_strings_are_refused(text, line, what, tmp_path):
    geo = write(tmp_path / "open.geo", text)
    with pytest.raises(MeshError, match=f"open.geo, line {line}: a {what} is opened"):
        check_geo(geo)


def test_tokenizer_counts_lines_through_comments_and_strings():
    text = 'a = 1; /* one\ntwo */ b = "x\ny";\n// c = 3;\nd = \'q\';'
    tokens = tokenize(text)
    assert [(t.text, t.line) for t in tokens if t.kind == "name"] == [
        ("a", 1), ("b", 2), ("d", 5)]
    assert [t.text for t in tokens if t.kind == "string"] == ['"x\ny"', "'q'"]


def test_an_oversized_file_is_refused_without_reading_it(tmp_path, monkeypatch):
    monkeypatch.setattr(geo_safety, "MAX_GEO_BYTES", 100)
    geo = write(tmp_path / "big.geo", "// " + "x" * 200 + "\n")
    with pytest.raises(InputError, match="big.geo: has 204 bytes"):
        check_geo(geo)


# The two Include attacks of the review: gmsh reads an unchecked c.geo (a SystemCall that
# touches {s}) that the old check never saw. Each is (files, symlinks, cwd files).
EVIL = 'SystemCall "touch {s}";\n'
SAFE_PART = "Point(9) = {0, 0, 0};\n"
INCLUDE_ATTACKS = {
    # gmsh resolves b.geo's Include against the link a.geo it opened, not sub/b.geo
    "symlinked_include": ({"top.geo": DISK + 'Include "a.geo";\n',
                           "sub/b.geo": 'Include "c.geo";\n', "sub/c.geo": SAFE_PART,
                           "c.geo": EVIL}, {"a.geo": "sub/b.geo"}, {}),
    # gmsh takes "q:/x.geo" as absolute and opens it from the current folder
    "drive_like_name": ({"top.geo": DISK + 'Include "q:/x.geo";\n', "q:/x.geo": SAFE_PART},
                        {}, {"q:/x.geo": EVIL}),
}


def plant(folder: Path, files: dict[str, str], sentinel: Path) -> None:
    for name, text in files.items():
        write(folder / name, text.replace("{s}", str(sentinel)))


@pytest.mark.parametrize("attack", INCLUDE_ATTACKS)
def test_the_reported_include_attacks_run_nothing(attack, tmp_path):
    """gmsh itself runs the unchecked file's SystemCall; the CLI (a subprocess, run from
    the attacker's current folder) exits 2 naming the Include, and the sentinel is not
    written: gmsh is only ever given the flattened, checked text."""
    files, links, cwd_files = INCLUDE_ATTACKS[attack]
    sentinel = tmp_path / "SENTINEL"
    case_dir, cwd = tmp_path / "case", tmp_path / "cwd"
    plant(case_dir, files, sentinel)
    plant(cwd, cwd_files, sentinel)
    cwd.mkdir(exist_ok=True)
    for name, target in links.items():
        (case_dir / name).symlink_to(case_dir / target)
    # the threat is real: gmsh, opening top.geo as the old code did, runs the command
    code = ("import gmsh, sys; gmsh.initialize(readConfigFiles=False, interruptible=False); "
            "gmsh.option.setNumber('General.Terminal', 0); gmsh.merge(sys.argv[1])")
    subprocess.run([sys.executable, "-c", code, str(case_dir / "top.geo")], cwd=cwd,
                   check=True, timeout=60)
    assert sentinel.exists()
    sentinel.unlink()
    case = write_case(case_dir / "case.toml", "top.geo")
    script = Path(sys.executable).with_name("fem-granular")
    done = subprocess.run([str(script), "run", str(case), "-o", str(tmp_path / "run"), "-q"],
                          cwd=cwd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    assert done.stderr.count("\n") == 1 and "top.geo, line 4: Include" in done.stderr
    assert not sentinel.exists()


def test_the_flattened_text_means_the_same_as_the_includes(tmp_path):
    """Variables cross files, an Include in a loop body is read each time round, and an
    included file ending in a // comment without a newline does not swallow the line
    after its Include: the flattened file meshes as gmsh meshes the original."""
    write(tmp_path / "sub" / "side.geo", "k += 1;\nPoint(newp) = {k, k * k / 4, 0};\n// end")
    write(tmp_path / "main.geo",
          'k = 0;\nPoint(1) = {0, 0, 0};\nFor i In {1:3}\n  Include "sub/side.geo";\nEndFor\n'
          "Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};\n"
          "Curve Loop(1) = {1, 2, 3, 4};\nPlane Surface(1) = {1};\n")
    checked = check_geo(tmp_path / "main.geo")
    assert "Include" not in checked.text and checked.files == [
        (tmp_path / "main.geo").resolve(), (tmp_path / "sub" / "side.geo").resolve()]
    write(tmp_path / "flat" / "flat.geo", checked.text)
    assert model_points(tmp_path / "flat" / "flat.geo") == model_points(tmp_path / "main.geo")
    spec = parse_container({"shape": "file", "path": "main.geo"}, tmp_path)
    mesh = build_mesh(spec, MeshOptions(h=0.5), tmp_path / "cache")
    # the quadrilateral (0,0), (1,0.25), (2,1), (3,2.25): shoelace area 1
    assert mesh_area(mesh) == pytest.approx(1.0, rel=1e-9)


def model_points(geo: Path) -> list[tuple[int, list[float]]]:
    """The tags and coordinates of the points gmsh makes of ``geo`` (in this process)."""
    with meshing._gmsh_model("points"):
        gmsh.merge(str(geo))
        return [(tag, list(gmsh.model.getValue(0, tag, []))) for _, tag in
                gmsh.model.getEntities(0)]


def test_a_file_included_many_times_is_refused_before_it_is_built(tmp_path, monkeypatch):
    """Includes multiply text (8 levels of 10 Includes: 1e8 copies); the flattened size is
    computed before any text is joined."""
    monkeypatch.setattr(geo_safety, "MAX_GEO_BYTES", 10_000)
    write(tmp_path / "c8.geo", "Point(1) = {0, 0, 0};\n" * 20)
    for k in range(8):
        write(tmp_path / f"c{k}.geo", f'Include "c{k + 1}.geo";\n' * 10)
    with pytest.raises(MeshError, match="characters with its Includes in place"):
        check_geo(tmp_path / "c0.geo")


def test_a_file_of_too_many_tokens_is_refused_as_soon_as_it_has_them(tmp_path, monkeypatch):
    """The review's 10 MB file of one-character tokens cost 30 s and 1.2 GB per check, and
    was checked twice. Now it is read and tokenized once, and the tokenizer stops at the
    limit: at the real MAX_GEO_TOKENS = 1e6 that was measured at 3.6 s and 140 MB; here the
    limit is 1e4, so the whole 10 MB file is refused in well under the 5 s allowed (for a
    loaded machine) if and only if the tokenizer stops early (all of it takes 30 s)."""
    monkeypatch.setattr(geo_safety, "MAX_GEO_TOKENS", 10_000)
    geo = tmp_path / "big.geo"
    geo.write_bytes(b";" * (geo_safety.MAX_GEO_BYTES - 1000))
    start = time.perf_counter()
    with pytest.raises(MeshError, match="more than 10000 tokens"):
        check_geo(geo)
    assert time.perf_counter() - start < 5.0


def test_a_long_name_that_crashes_gmsh_is_refused(tmp_path):
    """gmsh formats names into a 1024-byte message buffer: a defined variable of 3000
    characters used as a list crashes it (SIGSEGV, here in a subprocess). The check
    refuses any token longer than MAX_TOKEN_CHARS, naming the line."""
    name = "y" * 3000
    geo = write(tmp_path / "long.geo", f"{name} = 1;\n{name}[2] += 1;\nPoint(1) = {{0, 0, 0}};\n")
    code = ("import gmsh, sys; gmsh.initialize(readConfigFiles=False, interruptible=False); "
            "gmsh.option.setNumber('General.Terminal', 0); gmsh.merge(sys.argv[1])")
    done = subprocess.run([sys.executable, "-c", code, str(geo)], capture_output=True,
                          timeout=60)
    assert done.returncode < 0  # killed by a signal
    with pytest.raises(MeshError, match="long.geo, line 1: a name of 3000 characters"):
        check_geo(geo)
    write(tmp_path / "ok.geo", f"{'y' * 200} = 1;\n")  # at the limit: allowed
    check_geo(tmp_path / "ok.geo")
