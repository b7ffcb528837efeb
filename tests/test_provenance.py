"""Provenance that reproduces a run (fem_granular.provenance, fem_granular.gitinfo): the git
commit, a dirty flag and the diff's hash (flipped for real in a temporary git repository,
and in a worktree), the commit stamped into a wheel at build time, BLAS/LAPACK, platform and
CPU, the working directory, the sha256 of the case and the mesh, a study's id and task."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from test_reliability_cli import TINY

import fem_granular as fg
from fem_granular import gitinfo, provenance
from fem_granular.case import load_case

ROOT = Path(__file__).resolve().parents[1]
needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")

# the Fig. 2 model on a disk of radius 6, two steps: a real run folder in a fraction of a second
CASE = TINY


def git(root: Path, *args: str) -> str:
    done = subprocess.run(["git", "-C", str(root), "-c", "user.name=t", "-c", "user.email=t@t",
                           "-c", "init.defaultBranch=main", *args], capture_output=True,
                          text=True, check=True)
    return done.stdout.strip()


@pytest.fixture
def repo(tmp_path) -> Path:
    """A git repository with one committed file, ``code.py``."""
    root = tmp_path / "repo"
    root.mkdir()
    git(root, "init", "-q")
    (root / "code.py").write_text("x = 1\n")
    git(root, "add", "code.py")
    git(root, "commit", "-q", "-m", "one")
    return root


@needs_git
def test_the_dirty_flag_flips_when_a_tracked_file_changes(repo):
    head = git(repo, "rev-parse", "HEAD")
    assert gitinfo.commit(repo) == head
    clean = gitinfo.tree_state(repo)
    assert clean == (False, hashlib.sha256(b"").hexdigest())
    (repo / "code.py").write_text("x = 2\n")
    dirty, diff = gitinfo.tree_state(repo)
    assert dirty is True
    assert diff == hashlib.sha256(git(repo, "diff", "HEAD", "--binary").encode()
                                  + b"\n").hexdigest()
    (repo / "code.py").write_text("x = 3\n")
    assert gitinfo.tree_state(repo)[1] != diff          # another change, another hash
    (repo / "untracked.py").write_text("y = 1\n")       # untracked files are not part of it
    (repo / "code.py").write_text("x = 1\n")
    assert gitinfo.tree_state(repo) == clean
    git(repo, "commit", "-q", "--allow-empty", "-m", "two")
    assert gitinfo.commit(repo) == git(repo, "rev-parse", "HEAD") != head


@needs_git
def test_the_commit_of_a_worktree_and_of_packed_refs(repo, tmp_path):
    """A worktree's ``.git`` is a file naming its git folder, and its branch lives in the
    main repository; ``git pack-refs`` moves the branches into packed-refs."""
    other = tmp_path / "other"
    git(repo, "worktree", "add", "-q", "-b", "side", str(other))
    (other / "side.py").write_text("z = 1\n")
    git(other, "add", "side.py")
    git(other, "commit", "-q", "-m", "side")
    assert gitinfo.commit(other) == git(other, "rev-parse", "HEAD") != gitinfo.commit(repo)
    assert gitinfo.tree_state(other)[0] is False
    git(repo, "pack-refs", "--all")
    assert not (repo / ".git" / "refs" / "heads" / "side").exists()
    assert gitinfo.commit(other) == git(other, "rev-parse", "HEAD")


def test_outside_a_clone_nothing_is_guessed(tmp_path):
    assert gitinfo.commit(tmp_path) is None
    assert gitinfo.tree_state(tmp_path) == (None, None)
    (tmp_path / ".git").write_text("not a gitdir line\n")
    assert gitinfo.commit(tmp_path) is None


def test_a_run_records_inputs_machine_blas_and_code(tmp_path, monkeypatch):
    """The keys of a run's session, and their values checked against their sources."""
    from threadpoolctl import threadpool_info

    case_file = tmp_path / "tiny.toml"
    case_file.write_text(CASE)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    folder = tmp_path / "run"
    fg.run(load_case(case_file), folder=folder, progress=False)
    (session,) = json.loads((folder / "provenance.json").read_text())["sessions"]

    def sha(path: Path) -> str:
        return hashlib.sha256(path.read_bytes()).hexdigest()

    assert session["inputs"] == {
        "case_sha256": sha(folder / "case.toml"), "mesh_sha256": sha(folder / "mesh.msh"),
        "case_file": {"path": str(case_file), "sha256": sha(case_file)}, "mesh_file": None}
    assert session["cwd"] == str(work)
    assert session["study"] is None
    here = provenance.code_state()
    assert {k: session[k] for k in here} == {**here, "git_diff_sha256": session[
        "git_diff_sha256"]}     # the diff may change while the suite runs; its form may not
    if session["git_source"] == "clone":
        assert len(session["git_commit"]) == 40 and isinstance(session["git_dirty"], bool)
        assert len(session["git_diff_sha256"] or "0" * 64) == 64
    libraries = {(i["internal_api"], i["version"]) for i in threadpool_info()}
    assert {(b["internal_api"], b["version"]) for b in session["blas"]} <= libraries
    assert any(b["user_api"] == "blas" for b in session["blas"])
    machine = session["platform"]
    assert machine["machine"] == platform.machine() and machine["cpu_count"] == os.cpu_count()
    assert machine["system"] == platform.system() and machine["cpu"]
    assert 1 <= machine["cpus_usable"] <= os.cpu_count()


def test_a_file_containers_mesh_is_hashed(tmp_path):
    geo = shutil.copy(ROOT / "meshes" / "guitar.geo", tmp_path / "guitar.geo")
    case = fg.with_overrides(fg.load_case(_write(tmp_path, CASE)),
                             container={"shape": "file", "path": str(geo)})
    found = provenance.inputs(None, case)["mesh_file"]
    assert found == {"path": str(geo),
                     "sha256": hashlib.sha256(Path(geo).read_bytes()).hexdigest()}


def _write(folder: Path, text: str) -> Path:
    path = folder / "case.toml"
    path.write_text(text)
    return path


def test_an_input_that_is_gone_or_not_a_file_is_recorded_as_unknown(tmp_path):
    """Provenance informs, it never stops a run: a removed case file, a FIFO, a symlink in
    the run folder give None, not an error."""
    case = fg.load_case(_write(tmp_path, CASE))
    (tmp_path / "case.toml").unlink()
    folder = tmp_path / "run"
    folder.mkdir()
    os.mkfifo(folder / "case.toml")                         # would block a plain open()
    (folder / "mesh.msh").symlink_to(ROOT / "README.md")     # never followed in a run folder
    assert provenance.inputs(folder, case) == {
        "case_sha256": None, "mesh_sha256": None,
        "case_file": {"path": str(tmp_path / "case.toml"), "sha256": None}, "mesh_file": None}


def test_a_study_task_is_recorded_and_forgotten_after():
    plan = {"disk__model.gamma=1.8": "ab" * 32}
    sid = provenance.study_id(plan)
    assert len(sid) == 16 and sid == provenance.study_id(dict(plan))
    assert sid != provenance.study_id({"disk__model.gamma=1.8": "cd" * 32})
    with provenance.study_task("shapes", sid, "disk__model.gamma=1.8"):
        assert provenance.session("run", {})["study"] == {
            "name": "shapes", "id": sid, "run": "disk__model.gamma=1.8"}
    assert provenance.session("run", {})["study"] is None


def test_a_resume_with_other_uncommitted_changes_is_a_difference():
    before = {"fem_granular": "0.1.0", "git_commit": "a" * 40, "git_diff_sha256": "1" * 64,
              "versions": {"numpy": "2.0"}}
    now = {**before, "git_diff_sha256": "2" * 64}
    assert provenance.differences(before, now) == [f"git_diff_sha256 {'1' * 64} -> {'2' * 64}"]
    older = {k: v for k, v in before.items() if k != "git_diff_sha256"}   # an older version
    assert provenance.differences(older, now) == []


@needs_git
def test_a_wheel_carries_the_commit_it_was_built_from(tmp_path):
    """``pip wheel`` from a clone stamps ``fem_granular/_build.json`` (setup.py), and the
    installed package, with no ``.git`` beside it, records that commit as ``build``."""
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "setup.py", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    for folder in ("fem_granular", "cases", "meshes"):
        shutil.copytree(ROOT / folder, src / folder,
                        ignore=shutil.ignore_patterns("cache", "__pycache__", "_build.json"))
    git(src, "init", "-q")
    git(src, "add", "-A")
    git(src, "commit", "-q", "-m", "build me")
    head = git(src, "rev-parse", "HEAD")
    (src / "README.md").write_text("changed after the commit\n")
    out = tmp_path / "wheel"
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps",
                           "-w", str(out), "-q"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    (wheel,) = out.glob("fem_granular-*.whl")
    stamp = json.loads(zipfile.ZipFile(wheel).read("fem_granular/_build.json"))
    assert stamp["git_commit"] == head and stamp["git_dirty"] is True
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = ("import json; from fem_granular import provenance as p; "
            "print(json.dumps(p.code_state()))")
    ran = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(site)}, cwd=tmp_path)
    assert ran.returncode == 0, ran.stderr
    assert json.loads(ran.stdout) == {**stamp, "git_source": "build"}
