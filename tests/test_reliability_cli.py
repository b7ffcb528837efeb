"""A hostile user at the command line: outputs, case files, the locale, the current folder.

Every attack runs the real console script (``fem-granular`` beside this interpreter) in a
subprocess and checks what a user sees and what is left on disk: exit 2, one paragraph on
stderr starting ``fem-granular: error:``, no "Traceback", a planted symlink's target byte
for byte as it was, and no folder or file half made. Outputs are refused before the work
(:mod:`fem_granular.destination`): the commands whose work takes minutes (a branch
continuation, pair runs) are given a timeout far below that work, so a refusal within it
was made first. A read-only folder is a read-only tmpfs in a private mount namespace
(``unshare -m``), since root ignores permission bits; that test is skipped where it cannot
be mounted. The tiny run is a disk of radius 6, h = 0.6, two steps (about 2 s).
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import FIG2_MODEL

FG = Path(sys.executable).with_name("fem-granular")
needs_render = pytest.mark.skipif(importlib.util.find_spec("pyvista") is None,
                                  reason="rendering needs the 'render' extra")
#: What a planted link points at; it must never change.
SECRET = b"not yours to overwrite\n"

TINY = "[model]\n" + "".join(f"{k} = {v!r}\n" for k, v in FIG2_MODEL.items()) + """
[container]
shape = "disk"
radius = 6.0

[mesh]
h = 0.6

[initial]
psi = "noise"
amplitude = 0.01

[time]
dt = 0.5
t_end = 1.0

[output]
folder = "unused"
save_every = 0.5
"""


def fg(*args: object, cwd: Path, env: dict | None = None,
       timeout: float = 120) -> subprocess.CompletedProcess:
    """The console script with ``args``, in ``cwd``."""
    return subprocess.run([str(FG), *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, errors="replace", timeout=timeout,
                          env={**os.environ, **(env or {})})


def refused(p: subprocess.CompletedProcess, *names: str) -> str:
    """Exit 2 with one paragraph (one line) naming ``names``, and no traceback."""
    err = p.stderr.strip()
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    assert err.startswith("fem-granular: error:") and "\n" not in err, err
    for name in names:
        assert name in err, (name, err)
    return err


def plant_link(at: Path, tmp_path: Path) -> Path:
    """A symlink at ``at`` to a file outside holding SECRET; returns that file."""
    target = tmp_path / "outside" / "secret.txt"
    target.parent.mkdir(exist_ok=True)
    target.write_bytes(SECRET)
    at.symlink_to(target)
    return target


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("run")
    (root / "tiny.toml").write_text(TINY)
    p = fg("run", "tiny.toml", "-o", "r", "-q", cwd=root)
    assert p.returncode == 0, p.stderr
    return root / "r"


# ------------------------------------------------------------------------ case files


@pytest.mark.parametrize("value, reason", [
    ("[" * 1000 + "]" * 1000, "nested too deeply"),
    ("9" * 5000, "more than 4300 digits"),
], ids=["deep-nesting", "5000-digits"])
def test_a_case_file_python_cannot_parse_is_one_paragraph(tmp_path, value, reason):
    """tomllib raises RecursionError and ValueError, not TOMLDecodeError, for these: they
    ended in a traceback. Now: exit 2 naming the file, for a case, a study and --set."""
    (tmp_path / "bad.toml").write_text(TINY.replace("gamma = 1.8", f"gamma = {value}"))
    refused(fg("theory", "bad.toml", cwd=tmp_path), "bad.toml", reason)
    if importlib.util.find_spec("distributed") is not None:    # a study file, the same
        refused(fg("study", "bad.toml", cwd=tmp_path), "bad.toml", reason)
    (tmp_path / "good.toml").write_text(TINY)
    refused(fg("theory", "good.toml", "--set", f"model.gamma={value}", cwd=tmp_path),
            "--set model.gamma=")


@pytest.mark.parametrize("kind", ["fifo", "device-link", "too-large"])
def test_a_case_file_that_is_no_regular_file_is_refused_at_once(tmp_path, kind):
    """A FIFO hung the command; a link to /dev/zero read without bound. Now the case is read
    through safe_read (a regular file of at most 1 MB; a link the user names is followed)."""
    case = tmp_path / "case.toml"
    if kind == "fifo":
        os.mkfifo(case)
    elif kind == "device-link":
        case.symlink_to("/dev/zero")
    else:
        case.write_text(TINY + "#" * (1 << 20) + "\n")
    what = {"fifo": "FIFO", "device-link": "character device", "too-large": "bytes"}[kind]
    refused(fg("theory", case, cwd=tmp_path, timeout=30), "case.toml", what)
    refused(fg("run", case, "-o", "out", "-q", cwd=tmp_path, timeout=30), "case.toml")
    assert not (tmp_path / "out").exists()


def test_a_polygon_of_5000_vertices_fits_the_cap(tmp_path):
    """The 1 MB cap is generous: a polygon of 5000 vertices is read (and validated)."""
    import math

    vertices = [[round(30 * math.cos(2 * math.pi * i / 5000), 9),
                 round(30 * math.sin(2 * math.pi * i / 5000), 9)] for i in range(5000)]
    case = TINY.replace('shape = "disk"\nradius = 6.0',
                        f'shape = "polygon"\nvertices = {json.dumps(vertices)}')
    (tmp_path / "poly.toml").write_text(case)
    assert (tmp_path / "poly.toml").stat().st_size > 100_000
    p = fg("theory", "poly.toml", cwd=tmp_path)
    assert p.returncode == 0, p.stderr


# ------------------------------------------------------------------- figure commands

#: Each output option of a command that computes before it writes: the arguments that make
#: the work long (a branch continuation takes minutes; the refusals come in seconds).
FIGURES = {
    "phase-diagram -o": (["phase-diagram", "--no-oscillons", "-o"], "fig.png"),
    "phase-diagram --table": (["phase-diagram", "--no-oscillons", "--table"], "t.csv"),
    "oscillon -o": (["oscillon", "-o"], "o.png"),
    "oscillon-branch -o": (["oscillon-branch", "-o"], "b.png"),
    "oscillon-branch --table": (["oscillon-branch", "--table"], "b.csv"),
    "oscillon-branch --convergence --table": (["oscillon-branch", "--convergence",
                                               "--table"], "c.csv"),
    "oscillon-pairs -o": (["oscillon-pairs", "-o"], "p.png"),
}


#: A link at every option; the other attacks at one -o and one --table (the same check).
ATTACKS = [(option, "symlink") for option in FIGURES] + [
    (option, attack) for option in ("phase-diagram -o", "oscillon-branch --table")
    for attack in ("fifo", "missing-folder", "dangling-folder")]


@pytest.mark.parametrize("option, attack", ATTACKS)
def test_a_figure_output_is_refused_before_the_work(tmp_path, option, attack):
    """phase-diagram -o/--table wrote through a symlink, and every figure command found a
    bad output only after its work (minutes for a branch). Now each is refused first."""
    args, name = FIGURES[option]
    out = tmp_path / name
    target = None
    if attack == "symlink":
        target = plant_link(out, tmp_path)
    elif attack == "fifo":
        os.mkfifo(out)
    elif attack == "missing-folder":
        out = tmp_path / "no" / "such" / name
        if args[-1] == "-o":       # figures make their missing folders, when written
            out = tmp_path / "file.txt" / name
            (tmp_path / "file.txt").write_text("a file, not a folder\n")
    else:
        (tmp_path / "gone").symlink_to(tmp_path / "nowhere")
        out = tmp_path / "gone" / name
    refused(fg(*args, out, cwd=tmp_path, timeout=60), str(out.name))
    if target is not None:
        assert out.is_symlink() and target.read_bytes() == SECRET
    assert not (tmp_path / "figures").exists()
    assert not (tmp_path / "nowhere").exists() and not (tmp_path / "no").exists()


def test_a_figure_replaces_its_own_earlier_file_atomically(tmp_path):
    """A figure command rewrites its own outputs (documented): a regular file of that name
    is replaced, by a rename (a hard link to it elsewhere keeps the old bytes)."""
    (tmp_path / "fig.png").write_bytes(b"old")
    os.link(tmp_path / "fig.png", tmp_path / "other-link")
    p = fg("oscillon", "--R", "30", "--h", "0.5", "-o", "fig.png", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "fig.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "other-link").read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.png", "other-link"]


# ------------------------------------------------------------------- oscillon-pairs


@pytest.mark.parametrize("attack", ["missing-folder", "exists", "symlink", "folder"])
def test_pair_runs_check_write_before_any_run(tmp_path, attack):
    """--write DIR/x.json with a missing DIR ran every pair (minutes to hours), then failed
    with a traceback and the data were gone. Now --write is checked first: a new regular
    file in an existing, writable folder. (A pair run takes minutes: the 60 s timeout shows
    that the refusal comes first.)"""
    out, target = tmp_path / "x.json", None
    if attack == "missing-folder":
        out = tmp_path / "no-such" / "x.json"
    elif attack == "exists":
        out.write_bytes(SECRET)
    elif attack == "symlink":
        target = plant_link(out, tmp_path)
    else:
        out.mkdir()
    refused(fg("oscillon-pairs", "--run", "like:31", "--write", out, cwd=tmp_path,
               timeout=60), "--write", str(out))
    if attack == "exists":
        assert out.read_bytes() == SECRET
    if target is not None:
        assert target.read_bytes() == SECRET
    assert not (tmp_path / "no-such").exists() and not (tmp_path / "figures").exists()


def test_a_file_made_at_the_write_path_during_the_runs_is_kept(tmp_path):
    """A file created at the --write path while the pairs ran was overwritten. The data are
    committed with a hard link, which fails like O_EXCL: the file made meanwhile is kept
    byte for byte, the new data beside it, and the message names both."""
    from fem_granular.destination import OutputError, destination

    dest = destination("--write", tmp_path / "x.json", replace=False)
    (tmp_path / "x.json").write_bytes(SECRET)          # someone, during the runs
    with pytest.raises(OutputError, match="appeared while the work ran") as err:
        dest.write('{"tracks": []}\n')
    assert (tmp_path / "x.json").read_bytes() == SECRET
    (kept,) = tmp_path.glob("x.new-*.json")
    assert kept.read_text() == '{"tracks": []}\n' and str(kept) in str(err.value)
    fresh = destination("--write", tmp_path / "y.json", replace=False)
    assert fresh.write("{}\n").read_text() == "{}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([kept.name, "x.json", "y.json"])


# --------------------------------------------------------------------- cases --copy


@pytest.mark.parametrize("attack", ["symlink", "dangling"])
def test_cases_copy_never_writes_through_a_link_under_dest(tmp_path, attack):
    """cases --copy followed a symlinked or dangling cases/ under DEST and wrote outside."""
    dest, outside = tmp_path / "dest", tmp_path / "outside"
    dest.mkdir()
    outside.mkdir()
    (dest / "cases").symlink_to(outside if attack == "symlink" else outside / "nowhere")
    refused(fg("cases", "--copy", "oscillon_disk", dest, cwd=tmp_path), "cases")
    assert list(outside.iterdir()) == [] and sorted(os.listdir(dest)) == ["cases"]


def test_cases_copy_onto_a_fifo_is_refused_at_once(tmp_path):
    """A FIFO at the copy's name hung the copy (shutil.copyfile opened it for writing)."""
    (tmp_path / "cases").mkdir()
    os.mkfifo(tmp_path / "cases" / "oscillon_disk.toml")
    refused(fg("cases", "--copy", "oscillon_disk", cwd=tmp_path, timeout=30), "FIFO")


def test_cases_copy_checks_every_file_before_writing_one(tmp_path):
    """A study copies its base case and a mesh: a link where the mesh goes refuses the whole
    copy, so no case is left without its mesh."""
    (tmp_path / "meshes").mkdir()
    target = plant_link(tmp_path / "meshes" / "guitar.geo", tmp_path)
    refused(fg("cases", "--copy", "all", cwd=tmp_path), "guitar.geo")
    assert target.read_bytes() == SECRET and not (tmp_path / "cases").exists()
    (tmp_path / "meshes" / "guitar.geo").unlink()
    p = fg("cases", "--copy", "all", "new/dest", cwd=tmp_path)   # a missing DEST is made
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "new" / "dest" / "meshes" / "guitar.geo").is_file()


# --------------------------------------------------------------- the run's own outputs


def test_analyze_outputs_are_checked_before_the_analysis(run_folder, tmp_path):
    """analyze -o to a missing folder, a FIFO or a link, and a link planted at the default
    RUN/analysis.json: refused, nothing written, the link's target as it was."""
    refused(fg("analyze", run_folder, "-o", tmp_path / "no" / "a.json", cwd=tmp_path),
            "does not exist")
    os.mkfifo(tmp_path / "a.json")
    refused(fg("analyze", run_folder, "-o", "a.json", cwd=tmp_path, timeout=60), "FIFO")
    target = plant_link(tmp_path / "b.csv", tmp_path)     # the CSV beside b.json
    refused(fg("analyze", run_folder, "-o", "b.json", cwd=tmp_path), "b.csv", "symlink")
    assert target.read_bytes() == SECRET and not (tmp_path / "b.json").exists()
    link = run_folder / "analysis.json"
    target2 = plant_link(link, tmp_path / "outside")
    try:
        refused(fg("analyze", run_folder, cwd=tmp_path), "analysis.json")
        assert target2.read_bytes() == SECRET
    finally:
        link.unlink()


def test_analyze_into_a_read_only_folder_is_exit_2(run_folder, tmp_path):
    """analyze into a read-only folder ended in a PermissionError/OSError traceback after
    the analysis. A read-only tmpfs in a private mount namespace (root ignores mode bits)."""
    if shutil.which("unshare") is None:
        pytest.skip("no unshare(1) to mount a read-only file system")
    ro = tmp_path / "ro"
    ro.mkdir()
    script = f'mount -t tmpfs -o ro tmpfs "{ro}" || exit 99; exec "$@"'
    p = subprocess.run(["unshare", "-m", "sh", "-c", script, "sh", str(FG), "analyze",
                        str(run_folder), "-o", str(ro / "a.json")], capture_output=True,
                       text=True, timeout=120)
    if p.returncode == 99:
        pytest.skip("cannot mount a read-only tmpfs here")
    refused(p, "not writable")


@needs_render
@pytest.mark.parametrize("command, option, name", [
    ("render", ["--frames", "0"], "r.png"), ("movie", ["--size", "64"], "m.gif"),
    ("montage", [], "mo.png"), ("plot", [], "d.png")])
def test_render_outputs_never_write_through_a_link(run_folder, tmp_path, command, option,
                                                   name):
    """render -o (and movie, montage, plot) wrote through a planted symlink."""
    target = plant_link(tmp_path / name, tmp_path)
    refused(fg(command, run_folder, *option, "-o", name, cwd=tmp_path, timeout=60), name,
            "symlink")
    assert target.read_bytes() == SECRET
    os.mkfifo(tmp_path / f"f-{name}")
    refused(fg(command, run_folder, *option, "-o", f"f-{name}", cwd=tmp_path, timeout=60),
            "FIFO")


# ---------------------------------------------------------- locale and current folder


C_LOCALE = {"PYTHONUTF8": "0", "PYTHONCOERCECLOCALE": "0", "LC_ALL": "C", "LANG": "C"}


def test_a_non_ascii_name_under_an_ascii_locale_is_refused_before_a_folder_is_made(
        tmp_path):
    """Under LC_ALL=C (no UTF-8 mode) Python decodes é in a file name as surrogate escapes,
    which case.toml cannot hold: run -o runé made the folder, then a UnicodeEncodeError. Now
    exit 2 before anything is made, naming the locale; a case read from a folder dé runs."""
    (tmp_path / "tiny.toml").write_text(TINY)
    refused(fg("run", "tiny.toml", "-o", "runé", "-q", cwd=tmp_path, env=C_LOCALE),
            "LC_ALL=C.UTF-8")
    refused(fg("cases", "--copy", "oscillon_disk", "dé", cwd=tmp_path, env=C_LOCALE),
            "UTF-8")
    refused(fg("phase-diagram", "--no-oscillons", "-o", "fé.png", cwd=tmp_path,
               env=C_LOCALE), "UTF-8")
    assert sorted(os.listdir(tmp_path)) == ["tiny.toml"]
    (tmp_path / "dé").mkdir()
    shutil.copy(tmp_path / "tiny.toml", tmp_path / "dé" / "tiny.toml")
    p = fg("run", "dé/tiny.toml", "-o", "out", "-q", cwd=tmp_path, env=C_LOCALE)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    assert (tmp_path / "out" / "case.toml").read_bytes().isascii()


@pytest.mark.parametrize("argv", [
    ["cases", "--copy", "oscillon_disk"],
    ["run", "{case}", "-o", "{root}/r", "--overwrite", "-q"],
    ["run", "{geo_case}", "-q"],
], ids=["cases-copy", "run-overwrite", "geo-case"])
def test_a_deleted_current_folder_is_one_paragraph(tmp_path, argv):
    """os.getcwd() raises FileNotFoundError in a folder that was deleted: cases --copy, run
    --overwrite and a .geo case ended in that traceback."""
    (tmp_path / "tiny.toml").write_text(TINY)
    (tmp_path / "sq.geo").write_text(
        "Point(1) = {0, 0, 0};\nPoint(2) = {8, 0, 0};\nPoint(3) = {8, 8, 0};\n"
        "Point(4) = {0, 8, 0};\nLine(1) = {1, 2};\nLine(2) = {2, 3};\nLine(3) = {3, 4};\n"
        "Line(4) = {4, 1};\nCurve Loop(1) = {1, 2, 3, 4};\nPlane Surface(1) = {1};\n")
    (tmp_path / "geo.toml").write_text(TINY.replace(
        'shape = "disk"\nradius = 6.0', f'shape = "file"\npath = "{tmp_path / "sq.geo"}"'))
    args = [a.format(case=tmp_path / "tiny.toml", geo_case=tmp_path / "geo.toml",
                     root=tmp_path) for a in argv]
    script = 'mkdir gone && cd gone && rmdir ../gone && exec "$@"'
    p = subprocess.run(["sh", "-c", script, "sh", str(FG), *args], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    refused(p, "current folder no longer exists")
    assert sorted(os.listdir(tmp_path)) == ["geo.toml", "sq.geo", "tiny.toml"]
