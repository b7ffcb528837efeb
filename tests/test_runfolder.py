"""The run folder's one writer and reader (fem_granular.runfolder), and the faults of issue
16 that touch it: --overwrite never deletes what a run did not write (2), resume rebuilds
the index from the frames on disk and never drops the last good state (4), an I/O error
mid-run is recorded and resumable (6), no write follows a symlink and a folder has one
writer (7), and a non-finite initial state is refused (8).

Each test was run against the code before the fix and failed there (the old
``--overwrite`` removed the whole folder, resume listed a deleted frame, a file-size limit
gave a traceback and left status ``running``, a planted symlink was written through).
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import meshio
import numpy as np
import pytest

from fem_granular import runfolder as rf
from fem_granular import simulation
from fem_granular.cli import main

# A small, fast, nontrivial run: the Fig. 2 model slightly above gamma_c on a disk of
# radius 6 (about 150 nodes), 40 frames. Every frame differs (the state grows and moves).
CASE = """\
[model]
gamma = 1.85
omega = 1.0
b = 2.0
alpha = 1.0
eta = 2.78
mu = 0.527
[container]
shape = "disk"
radius = 6.0
[mesh]
h = 0.8
[initial]
psi = "gaussians"
bumps = [{ x = 1.0, y = 0.0, amplitude = 1.5, width = 3.0 }]
[time]
dt = 0.25
t_end = 40.0
[output]
save_every = 1.0
"""


def tree(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder`` (relative path -> digest), but for the lock
    file, which names its latest holder."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.is_symlink() and p.name != rf.LOCK}


def point_data(folder: Path) -> list[dict[str, np.ndarray]]:
    return [meshio.read(folder / name).point_data for _, name in rf.read_pvd(folder)]


def rows_without_wall_time(folder: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in rf.read_rows(folder)]


def assert_same_series(a: Path, b: Path) -> None:
    """Same frame times, bit-identical fields, same diagnostics but for the wall time."""
    assert [t for t, _ in rf.read_pvd(a)] == [t for t, _ in rf.read_pvd(b)]
    for x, y in zip(point_data(a), point_data(b), strict=True):
        for k in x:
            assert np.array_equal(x[k], y[k]), k
    assert rows_without_wall_time(a) == rows_without_wall_time(b)


@pytest.fixture
def case_file(tmp_path: Path) -> Path:
    path = tmp_path / "case.toml"
    path.write_text(CASE)
    return path


def made_run(tmp_path_factory, name: str, text: str) -> Path:
    """The run folder of the case ``text``, run once through the CLI."""
    d = tmp_path_factory.mktemp(name)
    (d / "case.toml").write_text(text)
    assert main(["run", str(d / "case.toml"), "-o", str(d / "run"), "-q"]) == 0
    return d / "run"


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted run."""
    return made_run(tmp_path_factory, "ref", CASE)


def test_reference_is_nontrivial(reference):
    frames = point_data(reference)
    assert len(frames) == 41
    assert frames[-1]["abs_psi"].max() > 0.1
    assert not np.array_equal(frames[-1]["re_psi"], frames[-2]["re_psi"])


# ------------------------------------------------------------------ 2: --overwrite


def test_overwrite_of_the_current_folder_removes_nothing(case_file, tmp_path, monkeypatch,
                                                         capsys):
    """The reported fault: ``run case.toml -o . --overwrite`` in a project folder deleted it."""
    (tmp_path / "notes.txt").write_text("my notes")
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "x.csv").write_text("1,2")
    monkeypatch.chdir(tmp_path)
    before = tree(tmp_path)
    for target in (".", ".."):
        assert main(["run", "case.toml", "-o", target, "--overwrite", "-q"]) == 2
        err = capsys.readouterr().err
        assert "Nothing was removed" in err and "Traceback" not in err
    assert tree(tmp_path) == before


def test_overwrite_of_home_is_refused_even_if_it_looks_like_a_run(case_file, tmp_path,
                                                                  monkeypatch, capsys):
    home = tmp_path / "home"
    home.mkdir()
    (home / "status.json").write_text('{"status": "completed"}')
    (home / "case.toml").write_text(CASE)
    monkeypatch.setenv("HOME", str(home))
    before = tree(home)
    assert main(["run", str(case_file), "-o", str(home), "--overwrite", "-q"]) == 2
    assert "home folder" in capsys.readouterr().err
    assert tree(home) == before


def test_overwrite_refuses_a_run_folder_with_other_files(case_file, tmp_path, capsys):
    folder = tmp_path / "run"
    assert main(["run", str(case_file), "-o", str(folder), "-q"]) == 0
    (folder / "my_analysis.ipynb").write_text("{}")
    (folder / "frames" / "keep.png").write_bytes(b"\x89PNG")
    before = tree(folder)
    assert main(["run", str(case_file), "-o", str(folder), "--overwrite", "-q"]) == 2
    err = capsys.readouterr().err
    assert "my_analysis.ipynb" in err and "frames/keep.png" in err
    assert tree(folder) == before


def test_overwrite_refuses_a_folder_without_status(case_file, tmp_path):
    folder = tmp_path / "old"
    folder.mkdir()
    (folder / "case.toml").write_text(CASE)      # looked like a run to the old rule
    (folder / "run.pvd").write_text("")
    before = tree(folder)
    assert main(["run", str(case_file), "-o", str(folder), "--overwrite", "-q"]) == 2
    assert tree(folder) == before


def test_overwrite_replaces_a_run_folder(case_file, tmp_path, reference):
    folder = tmp_path / "run"
    assert main(["run", str(case_file), "-o", str(folder), "-q"]) == 0
    (folder / "frames" / "frame_000099.vtu").write_bytes(b"stale")   # a run's own kind
    assert main(["run", str(case_file), "-o", str(folder), "--overwrite", "-q"]) == 0
    assert not (folder / "frames" / "frame_000099.vtu").exists()
    assert_same_series(reference, folder)


# --------------------------------------------------------- 4: frames lost on resume


def stopped_run(case_file: Path, folder: Path, t_stop: float) -> None:
    """Run ``case_file`` and stop it by a real SIGINT once the state reaches ``t_stop``
    (raised from the diagnostics of that frame), as Ctrl-C would: exit 130, a final frame
    and a checkpoint at t_stop."""
    real, sent = simulation.diagnostics, []

    def watched(state, *args):
        if state.t >= t_stop and not sent:
            sent.append(state.t)
            signal.raise_signal(signal.SIGINT)
        return real(state, *args)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(simulation, "diagnostics", watched)
        assert main(["run", str(case_file), "-o", str(folder), "-q"]) == 130
    assert sent == [t_stop] and rf.read_status(folder)["status"] == "interrupted"


def test_resume_rewrites_a_deleted_last_frame(reference, tmp_path):
    folder = tmp_path / "run"
    (tmp_path / "case.toml").write_text(CASE)
    stopped_run(tmp_path / "case.toml", folder, 20.0)
    (folder / "frames" / "frame_000020.vtu").unlink()      # the checkpoint's own frame
    assert main(["resume", str(folder), "-q"]) == 0
    assert_same_series(reference, folder)


def plant_scratch(folder: Path) -> list[Path]:
    """What a writer killed mid-file leaves: meshio's private folder with a partial frame,
    and a half-written temporary index."""
    scratch = folder / "frames" / ".fg-tmp-00c0ffee1234.frame_000021.vtu.d"
    scratch.mkdir()
    (scratch / "frame_000021.vtu").write_bytes(b"<?xml version")
    tmp = folder / ".fg-tmp-0123456789ab.run.pvd.tmp"
    tmp.write_text("<VTKFile")
    return [scratch, tmp]


def test_resume_after_a_kill_mid_write_removes_its_temporaries(reference, tmp_path):
    folder = tmp_path / "run"
    (tmp_path / "case.toml").write_text(CASE)
    stopped_run(tmp_path / "case.toml", folder, 20.0)
    left = plant_scratch(folder)
    assert main(["resume", str(folder), "-q"]) == 0
    assert not any(p.exists() for p in left)
    assert_same_series(reference, folder)
    plant_scratch(folder)                             # and --overwrite takes them too
    assert main(["run", str(tmp_path / "case.toml"), "-o", str(folder), "--overwrite",
                 "-q"]) == 0
    assert_same_series(reference, folder)


def test_resume_refuses_when_an_earlier_frame_is_missing(tmp_path, capsys):
    folder = tmp_path / "run"
    (tmp_path / "case.toml").write_text(CASE)
    stopped_run(tmp_path / "case.toml", folder, 20.0)
    (folder / "frames" / "frame_000007.vtu").unlink()
    before = tree(folder)
    assert main(["resume", str(folder), "-q"]) == 2
    assert "frames/frame_000007.vtu is missing" in capsys.readouterr().err
    assert tree(folder) == before


def test_resume_drops_a_cut_csv_row_and_frames_after_the_checkpoint(reference, tmp_path):
    folder = tmp_path / "run"
    (tmp_path / "case.toml").write_text(CASE)
    stopped_run(tmp_path / "case.toml", folder, 20.0)
    # a run killed after its checkpoint: one more frame, and a row cut mid-write
    shutil.copy(folder / "frames" / "frame_000020.vtu", folder / "frames" / "frame_000021.vtu")
    with (folder / "diagnostics.csv").open("a") as fh:
        fh.write("21.0,84,2.5")
    assert main(["resume", str(folder), "-q"]) == 0
    assert_same_series(reference, folder)


def test_resume_of_a_blown_up_run_keeps_its_last_good_state(tmp_path, capsys):
    (tmp_path / "case.toml").write_text(CASE.replace("dt = 0.25", "dt = 4.0").replace(
        "save_every = 1.0", "save_every = 8.0"))
    folder = tmp_path / "run"
    assert main(["run", str(tmp_path / "case.toml"), "-o", str(folder), "-q"]) == 3
    frames, rows = rf.read_pvd(folder), rf.read_rows(folder)
    last_good = rf.read_status(folder)["t"]
    assert len(frames) == len(rows) and frames[-1][0] == rows[-1]["t"] == last_good
    before = tree(folder)
    assert main(["resume", str(folder), "-q"]) == 2
    assert "blew up" in capsys.readouterr().err
    assert tree(folder) == before                       # last good frame, row, checkpoint
    assert rf.read_pvd(folder) == frames and rf.read_rows(folder) == rows


# ---------------------------------------------------------------- 6: I/O failure


def _limited(limit: int):
    def preexec() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return preexec


#: A small disk (small frames and checkpoints) saving every step (a long CSV).
MANY_FRAMES = CASE.replace("radius = 6.0", "radius = 3.0").replace("save_every = 1.0",
                                                                  "save_every = 0.25")


def test_file_size_limit_mid_run_is_an_io_error_and_resumes(tmp_path):
    """Under ``ulimit -f`` the diagnostics table is the file that grows past the limit:
    its row is cut mid-write. The run must stop with exit 4 and status io-error, and a
    resume without the limit must finish with the uninterrupted run's frames."""
    (tmp_path / "case.toml").write_text(MANY_FRAMES)
    reference = tmp_path / "reference"
    assert main(["run", str(tmp_path / "case.toml"), "-o", str(reference), "-q"]) == 0
    biggest = max(p.stat().st_size for p in reference.rglob("*") if p.is_file()
                  and p.name != "diagnostics.csv")
    limit = biggest + 512
    assert (reference / "diagnostics.csv").stat().st_size > limit + 1000, \
        "the test case must grow its CSV past the limit: save more frames"
    p = subprocess.run([sys.executable, "-m", "fem_granular", "run", "case.toml", "-o", "run",
                        "-q"], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                       preexec_fn=_limited(limit))
    assert p.returncode == 4, p.stderr
    assert "Traceback" not in p.stderr and "I/O error" in p.stderr
    status = rf.read_status(tmp_path / "run")
    assert status["status"] == "io-error" and "File too large" in status["message"]
    # where it stopped, not the initial state (it recorded t = 0, step = 0): the step of
    # the frame whose row was cut, dt = 0.25
    assert status["t"] > 1.0 and status["step"] == round(status["t"] / 0.25)
    assert not (tmp_path / "run" / "diagnostics.csv").read_text().endswith("\n")  # cut row
    r = subprocess.run([sys.executable, "-m", "fem_granular", "resume", "run", "-q"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert_same_series(reference, tmp_path / "run")


def test_full_disk_mid_run_is_an_io_error_and_resumes(reference, tmp_path):
    """A real full file system: a small tmpfs, where the machine lets us mount one."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    used = sum(p.stat().st_size for p in reference.rglob("*") if p.is_file())
    size = (used // 2) // 4096 * 4096
    try:
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)],
                       check=True, capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as err:
        pytest.skip(f"cannot mount a small tmpfs here ({err}); the file-size-limit test "
                    "covers the same write points")
    try:
        shutil.copy(reference.parent / "case.toml", mnt / "case.toml")
        # the free-space check refuses a run that cannot fit: let it start, as on a disk
        # that another program fills during the run
        p = subprocess.run([sys.executable, "-c", (
            "import sys; from fem_granular import runfolder, cli; "
            "runfolder.check_disk_space = lambda *a: None; "
            "import fem_granular.simulation as s; s.check_disk_space = lambda *a: None; "
            "sys.exit(cli.main(['run', 'case.toml', '-o', 'run', '-q']))")],
            cwd=mnt, capture_output=True, text=True, timeout=300)
        assert p.returncode == 4, p.stderr
        assert "Traceback" not in p.stderr
        assert rf.read_status(mnt / "run")["status"] == "io-error"
        shutil.copytree(mnt / "run", tmp_path / "run")
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True, timeout=30)
    assert main(["resume", str(tmp_path / "run"), "-q"]) == 0
    assert_same_series(reference, tmp_path / "run")


# ------------------------------------------------------------ 7: symlinks and lock


@pytest.mark.parametrize("plant", ["frames", "frame", "checkpoints", "status"])
def test_planted_symlinks_are_never_written_through(tmp_path, plant, capsys):
    folder = tmp_path / "run"
    (tmp_path / "case.toml").write_text(CASE)
    stopped_run(tmp_path / "case.toml", folder, 20.0)
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "victim").write_text("precious")
    if plant in ("frames", "checkpoints"):
        shutil.copytree(folder / plant, outside / plant)
        shutil.rmtree(folder / plant)
        (folder / plant).symlink_to(outside / plant)
    elif plant == "frame":
        (folder / "frames" / "frame_000021.vtu").symlink_to(outside / "victim")
    else:
        (folder / "status.json").rename(outside / "status.json")
        (folder / "status.json").symlink_to(outside / "status.json")
    before = tree(outside)
    assert main(["resume", str(folder), "-q"]) == 2
    assert "symlink" in capsys.readouterr().err
    assert tree(outside) == before


def test_a_planted_temporary_name_is_not_followed(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    victim = tmp_path / "victim"
    victim.write_text("precious")
    for name in ("run.pvd.tmp", ".run.pvd.tmp", ".fg-tmp-.run.pvd.tmp"):
        (folder / name).symlink_to(victim)
    rf.write_file(folder, "run.pvd", "<VTKFile/>")
    assert victim.read_text() == "precious"
    assert (folder / "run.pvd").read_text() == "<VTKFile/>"


def test_write_file_refuses_paths_out_of_the_folder(tmp_path):
    for rel in ("../x", "/etc/x", "a/../../x"):
        with pytest.raises(ValueError):
            rf.write_file(tmp_path, rel, "x")


def hold_lock(folder: Path) -> subprocess.Popen:
    """Another process that takes the folder's lock and keeps it until killed."""
    p = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from fem_granular.runfolder import RunLock; "
        f"RunLock({str(folder)!r}); print('locked', flush=True); time.sleep(120)")],
        stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "locked"
    return p


def test_second_writer_is_refused_naming_the_holder(tmp_path, capsys):
    folder = tmp_path / "run"
    (tmp_path / "case.toml").write_text(CASE)
    stopped_run(tmp_path / "case.toml", folder, 20.0)
    holder = hold_lock(folder)
    try:
        before = tree(folder)
        assert main(["resume", str(folder), "-q"]) == 2
        err = capsys.readouterr().err
        assert f"pid {holder.pid}" in err and os.uname().nodename in err
        assert main(["run", str(tmp_path / "case.toml"), "-o", str(folder), "--overwrite",
                     "-q"]) == 2
        assert tree(folder) == before
    finally:
        holder.kill()
        holder.wait()
    assert main(["resume", str(folder), "-q"]) == 0


def test_lock_is_reentrant_in_its_thread_only(tmp_path):
    import threading

    outer = rf.RunLock(tmp_path)
    inner = rf.RunLock(tmp_path)          # the same thread: a study task and its run
    inner.release()
    errors = []
    worker = threading.Thread(target=lambda: errors.append(
        pytest.raises(rf.RunFolderError, rf.RunLock, tmp_path)))
    worker.start()
    worker.join()
    assert errors and "another fem-granular process" in str(errors[0].value)
    outer.release()
    rf.RunLock(tmp_path).release()        # free again


def test_lock_is_released_by_a_killed_process(tmp_path):
    p = hold_lock(tmp_path)
    with pytest.raises(rf.RunFolderError, match=f"pid {p.pid}"):
        rf.RunLock(tmp_path)
    p.send_signal(signal.SIGKILL)
    p.wait()
    rf.RunLock(tmp_path).release()          # the kernel dropped the dead holder's lock


# ------------------------------------------------------------- 8: the initial state


def test_non_finite_initial_state_is_refused(tmp_path, capsys):
    (tmp_path / "case.toml").write_text(CASE.replace("amplitude = 1.5", "amplitude = 1e300"))
    assert main(["run", str(tmp_path / "case.toml"), "-o", str(tmp_path / "run"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "[initial]" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


# ----------------------------------------------------------------------- the reader


def test_reader_sees_the_frames_time_and_fields(reference):
    run = rf.open_run(reference)
    assert len(run) == 41 and run.times[-1] == 40.0
    last = run.frame(-1)
    assert last.t == 40.0 and set(rf.FIELDS) <= set(last.fields)
    assert rf.read_frame_file(run.files[3]).t == run.times[3]   # the VTU knows its time
    assert rf.is_run_folder(reference) and not rf.is_run_folder(reference / "frames")


def test_a_frame_with_non_finite_values_is_refused(reference, tmp_path):
    """A run never writes NaN (the blow-up guard stops first): a frame holding one is
    damaged, and the reader says so, naming the file and the field, instead of passing
    NaN on to analyze or render."""
    import meshio

    m = meshio.read(rf.open_run(reference).files[5])
    m.point_data["rho"] = m.point_data["rho"].copy()
    m.point_data["rho"][7] = np.nan
    bad = tmp_path / "bad.vtu"
    meshio.write(bad, m)
    with pytest.raises(rf.RunFolderError, match=r"bad\.vtu: holds non-finite values .* in rho"):
        rf.read_frame_file(bad)


def test_broken_pipe_ends_quietly(case_file):
    p = subprocess.Popen([sys.executable, "-m", "fem_granular", "theory", str(case_file)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()                        # the reader goes away before the first line
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 0 and "Traceback" not in err, err


# ------------------------------------------------------------------ XDMF output


XDMF_CASE = CASE.replace("[output]\n", '[output]\nformat = "xdmf"\n')


@pytest.fixture(scope="module")
def xdmf_run(tmp_path_factory) -> Path:
    return made_run(tmp_path_factory, "xdmf", XDMF_CASE)


def test_xdmf_holds_the_same_frames_as_vtu(reference, xdmf_run):
    """The same run in both formats: equal times and bit-identical fields; the mesh is
    written once (mesh.h5), not in every frame."""
    a, b = rf.open_run(reference), rf.open_run(xdmf_run)
    assert a.times == b.times and len(b) == 41
    for k in range(len(a)):
        fa, fb = a.frame(k), b.frame(k)
        assert fa.t == fb.t
        assert np.array_equal(fa.points, fb.points)
        assert np.array_equal(fa.triangles, fb.triangles)
        for name in rf.FIELDS:
            assert np.array_equal(fa.fields[name], fb.fields[name]), name
    assert not (xdmf_run / "run.pvd").exists()
    import h5py
    with h5py.File(xdmf_run / "frames" / "frame_000003.h5") as f:
        assert sorted(f) == sorted(rf.FIELDS) and f.attrs["time"] == 3.0


def test_pyvista_opens_the_xdmf_series(xdmf_run):
    pyvista = pytest.importorskip("pyvista")
    reader = pyvista.get_reader(str(xdmf_run / "run.xdmf"))
    assert reader.number_time_points == 41
    reader.set_active_time_point(7)
    grid = reader.read()
    ours = rf.open_run(xdmf_run).frame(7)
    assert reader.active_time_value == ours.t == 7.0
    assert np.array_equal(np.asarray(grid.point_data["rho"]), ours.rho)
    assert np.array_equal(np.asarray(grid.points)[:, :2], ours.points)


def test_xdmf_run_stops_and_resumes_bit_identical(xdmf_run, tmp_path):
    (tmp_path / "case.toml").write_text(XDMF_CASE)
    folder = tmp_path / "run"
    stopped_run(tmp_path / "case.toml", folder, 20.0)
    (folder / "frames" / "frame_000020.h5").unlink()       # rewritten from the checkpoint
    assert main(["resume", str(folder), "-q"]) == 0
    a, b = rf.open_run(xdmf_run), rf.open_run(folder)
    assert a.times == b.times
    for k in range(len(a)):
        assert np.array_equal(a.frame(k).psi, b.frame(k).psi)
    assert rows_without_wall_time(xdmf_run) == rows_without_wall_time(folder)


def test_every_reader_takes_an_xdmf_run(xdmf_run, tmp_path, capsys):
    """analyze, render and [initial] psi = "file" read it through the one reader."""
    assert main(["analyze", str(xdmf_run), "--frame", "last", "-o",
                 str(tmp_path / "a.json")]) == 0
    assert main(["render", str(xdmf_run), "-o", str(tmp_path / "a.png"), "--size", "120",
                 "-q"]) == 0
    assert (tmp_path / "a.png").stat().st_size > 1000
    (tmp_path / "next.toml").write_text(CASE.replace(
        'psi = "gaussians"\nbumps = [{ x = 1.0, y = 0.0, amplitude = 1.5, width = 3.0 }]',
        f'psi = "file"\npath = "{xdmf_run}"').replace("t_end = 40.0", "t_end = 1.0"))
    assert main(["run", str(tmp_path / "next.toml"), "-o", str(tmp_path / "next"),
                 "-q"]) == 0, capsys.readouterr().err
    first = rf.open_run(tmp_path / "next").frame(0)
    assert np.array_equal(first.psi, rf.open_run(xdmf_run).frame(-1).psi)


# ------------------------------------------------------------ provenance and the log


def test_provenance_records_the_code_and_each_session(reference, tmp_path):
    """provenance.json: one session per run and resume, with the versions, the command
    line, UTC times, the status and the solver; run.log holds each session's lines."""
    import platform

    import numpy
    import scipy

    import fem_granular

    sessions = json.loads((reference / "provenance.json").read_text())["sessions"]
    assert len(sessions) == 1
    first = sessions[0]
    assert first["kind"] == "run" and first["status"] == "completed"
    assert first["fem_granular"] == fem_granular.__version__
    assert first["versions"]["python"] == platform.python_version()
    assert first["versions"]["numpy"] == numpy.__version__
    assert first["versions"]["scipy"] == scipy.__version__
    assert {"skfem", "gmsh", "meshio"} <= set(first["versions"])
    assert first["host"] == os.uname().nodename and isinstance(first["command"], list)
    assert first["started"] <= first["ended"] and first["ended"].endswith("Z")
    assert first["solver"]["ordering"] in ("nested dissection", "MMD_AT_PLUS_A")
    commit = first["git_commit"]
    assert commit is None or len(commit) == 40
    log = (reference / "run.log").read_text()
    assert "INFO run " in log and "completed at t = 40" in log

    folder = tmp_path / "run"
    (tmp_path / "case.toml").write_text(CASE)
    stopped_run(tmp_path / "case.toml", folder, 20.0)
    assert main(["resume", str(folder), "-q"]) == 0
    kinds = [(s["kind"], s["status"]) for s in
             json.loads((folder / "provenance.json").read_text())["sessions"]]
    assert kinds == [("run", "interrupted"), ("resume", "completed")]
    assert "INFO resume " in (folder / "run.log").read_text()


def test_resume_warns_when_the_code_changed(tmp_path, capsys):
    folder = tmp_path / "run"
    (tmp_path / "case.toml").write_text(CASE)
    stopped_run(tmp_path / "case.toml", folder, 20.0)
    path = folder / "provenance.json"
    data = json.loads(path.read_text())
    data["sessions"][0]["versions"]["numpy"] = "1.0.0"
    path.write_text(json.dumps(data))
    assert main(["resume", str(folder), "-q"]) == 0     # a warning, not a refusal
    warning = "numpy 1.0.0 -> "
    assert warning in (folder / "run.log").read_text()
    assert main(["resume", str(folder)]) == 0            # completed: nothing to do
    capsys.readouterr()


def test_a_broken_provenance_never_stops_a_resume(tmp_path):
    folder = tmp_path / "run"
    (tmp_path / "case.toml").write_text(CASE)
    stopped_run(tmp_path / "case.toml", folder, 20.0)
    (folder / "provenance.json").write_text("{not json")
    assert main(["resume", str(folder), "-q"]) == 0
    sessions = json.loads((folder / "provenance.json").read_text())["sessions"]
    assert [s["kind"] for s in sessions] == ["resume"]


# ------------------------------------------ the user's own files in a run folder (review 3)


def plant_user_files(folder: Path) -> dict[str, str]:
    """What a user keeps in a run folder: a git repository, Jupyter's checkpoints, a hidden
    file ending in .tmp, the same hidden entries in frames/ and checkpoints/. Returns the
    sha256 of every file planted, by path."""
    for where in (folder, folder / "frames", folder / "checkpoints"):
        (where / ".git" / "objects").mkdir(parents=True)
        (where / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
        (where / ".ipynb_checkpoints").mkdir()
        (where / ".ipynb_checkpoints" / "notes-checkpoint.ipynb").write_text("{}")
        (where / ".hidden.tmp").write_text("mine")
    return user_files(folder)


def user_files(folder: Path) -> dict[str, str]:
    return {k: v for k, v in tree(folder).items()
            if any(part in (".git", ".ipynb_checkpoints", ".hidden.tmp")
                   for part in Path(k).parts)}


def test_resume_and_overwrite_keep_hidden_files_they_did_not_write(tmp_path, capsys):
    """Found: resume removed every hidden folder (and hidden *.tmp file) of a run folder,
    frames/ and checkpoints/ as a killed writer's temporary, a user's .git included, and
    --overwrite removed them too. Only the writer's own names (.fg-tmp-<hex>.NAME.tmp/.d)
    are temporaries now: resume leaves the rest alone and --overwrite refuses."""
    folder = tmp_path / "run"
    (tmp_path / "case.toml").write_text(CASE)
    stopped_run(tmp_path / "case.toml", folder, 20.0)
    planted = plant_user_files(folder)
    assert len(planted) == 9
    assert main(["resume", str(folder), "-q"]) == 0
    assert user_files(folder) == planted
    capsys.readouterr()
    before = tree(folder)
    assert main(["run", str(tmp_path / "case.toml"), "-o", str(folder), "--overwrite",
                 "-q"]) == 2
    err = capsys.readouterr().err
    assert "refusing to overwrite" in err and ".git" in err and "Traceback" not in err
    assert tree(folder) == before


def test_overwrite_removes_what_analyze_and_plot_wrote(reference, tmp_path, capsys):
    """Found: analysis.json/.csv of analyze and the images/ of render and plot, written
    into the run folder by default, made --overwrite refuse the folder. They are the
    tool's own files now, but only by their exact names, as regular files in a real
    folder: anything else there is still refused."""
    folder = tmp_path / "run"
    shutil.copytree(reference, folder)
    (tmp_path / "case.toml").write_text(CASE)
    assert main(["analyze", str(folder), "--frame", "last"]) == 0
    assert main(["plot", str(folder)]) == 0
    for name in ("re_psi_000040.png", "rho.mp4", ".abs_psi.partial.mp4", "montage_im_psi.png"):
        (folder / "images" / name).write_bytes(b"image")     # render's, movie's, montage's
    assert {p.name for p in folder.iterdir()} >= {"analysis.json", "analysis.csv", "images"}
    outside = tmp_path / "outside.png"
    outside.write_bytes(b"precious")
    for plant in ("images/notes.txt", "images/link.png", "analysis.json"):
        work = tmp_path / plant.replace("/", "_")
        shutil.copytree(folder, work, symlinks=True)
        if plant == "images/notes.txt":
            (work / plant).write_text("mine")
        elif plant == "images/link.png":
            (work / "images" / "diagnostics.png").unlink()
            (work / "images" / "diagnostics.png").symlink_to(outside)
        else:
            (work / plant).unlink()
            (work / plant).symlink_to(outside)
        before = tree(work)
        assert main(["run", str(tmp_path / "case.toml"), "-o", str(work), "--overwrite",
                     "-q"]) == 2, plant
        assert "refusing to overwrite" in capsys.readouterr().err
        assert tree(work) == before and outside.read_bytes() == b"precious"
    assert main(["run", str(tmp_path / "case.toml"), "-o", str(folder), "--overwrite",
                 "-q"]) == 0
    assert not (folder / "images").exists() and not (folder / "analysis.json").exists()
    assert_same_series(reference, folder)


def test_an_xdmf_index_naming_files_outside_the_frames_is_refused(xdmf_run, tmp_path,
                                                                  capsys):
    """Found: a frame listed at the top of run.xdmf ("frame_000000.h5", not in frames/)
    took its mesh from the folder above the run (frames/.. of the file), a silently wrong
    analysis. Every file an index names must be one of the run's own frames, and the
    mesh it names the run's mesh.h5."""
    work = tmp_path / "run"
    shutil.copytree(xdmf_run, work)
    shutil.copy(work / "frames" / "frame_000040.h5", work / "frame_000040.h5")
    shutil.copy(work / rf.MESH_H5, tmp_path / rf.MESH_H5)     # the decoy above the run
    index = (work / rf.XDMF).read_text()
    for edited in (index.replace("frames/frame_000040.h5", "frame_000040.h5"),
                   index.replace("mesh.h5:/points", "../mesh.h5:/points")):
        (work / rf.XDMF).write_text(edited)
        assert main(["analyze", str(work), "--frame", "last", "-o",
                     str(tmp_path / "a.json")]) == 2
        err = capsys.readouterr().err
        assert "run.xdmf" in err and "Traceback" not in err
        assert not (tmp_path / "a.json").exists()


def test_an_hdf5_frame_linking_to_another_file_is_refused(xdmf_run, tmp_path, capsys):
    """An HDF5 external link (or a virtual dataset) makes h5py read another file as the
    frame's field: refused, the data must be in the run's own files."""
    import h5py

    work = tmp_path / "run"
    shutil.copytree(xdmf_run, work)
    with h5py.File(tmp_path / "elsewhere.h5", "w") as f:
        f["rho"] = np.zeros(len(rf.open_run(xdmf_run).frame(0).rho))
    with h5py.File(work / "frames" / "frame_000040.h5", "a") as f:
        del f["rho"]
        f["rho"] = h5py.ExternalLink(str(tmp_path / "elsewhere.h5"), "rho")
    assert main(["analyze", str(work), "--frame", "last", "-o", str(tmp_path / "a.json")]) == 2
    assert "link to elsewhere" in capsys.readouterr().err


def test_resume_of_a_read_only_run_folder_is_a_clean_exit_2(reference, tmp_path):
    """Found: resume of a run folder on a read-only file system ended in a PermissionError
    (an OSError) traceback from the lock. Root ignores the permission bits, so the test
    mounts a read-only tmpfs, where the machine lets it."""
    mnt = tmp_path / "ro"
    mnt.mkdir()
    try:
        subprocess.run(["mount", "-t", "tmpfs", "tmpfs", str(mnt)], check=True,
                       capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as err:
        pytest.skip(f"cannot mount a tmpfs here ({err})")
    try:
        shutil.copytree(reference, mnt / "run")
        (mnt / "run" / rf.LOCK).unlink()                   # the lock is made on resume
        subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True,
                       capture_output=True, timeout=30)
        p = subprocess.run([sys.executable, "-m", "fem_granular", "resume", str(mnt / "run"),
                            "-q"], capture_output=True, text=True, timeout=300)
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True, timeout=30)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert "lock" in p.stderr and "writable" in p.stderr


def test_a_failed_write_while_a_resume_is_set_up_is_a_clean_exit_2(reference, tmp_path,
                                                                   monkeypatch, capsys):
    """A non-root user's read-only run folder whose .lock is still writable: the lock is
    taken, then the first write of the resume (the rebuilt index) fails with EACCES. That
    was an OSError traceback. Root ignores permission bits, so the refusal is simulated by
    making the rebuild raise what the kernel would."""
    import errno

    folder = tmp_path / "run"
    shutil.copytree(reference, folder)

    def refused(self, *args):
        raise PermissionError(errno.EACCES, "Permission denied", str(self.path / rf.PVD))

    monkeypatch.setattr(rf.RunFolder, "reopen", refused)
    assert main(["resume", str(folder), "-q"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "run.pvd: Permission denied" in err and "writable" in err


def test_a_run_of_more_frames_than_a_folder_holds_is_refused_before_it_starts(tmp_path,
                                                                              capsys):
    """The readers take at most MAX_FRAMES frames from a folder (their size caps follow
    from it), so a run that would save more is refused at once, leaving no folder."""
    (tmp_path / "case.toml").write_text(CASE.replace("t_end = 40.0", "t_end = 25001.0")
                                        .replace("save_every = 1.0", "save_every = 0.25"))
    assert main(["run", str(tmp_path / "case.toml"), "-o", str(tmp_path / "run"), "-q"]) == 2
    assert "more than the 100000 a run folder holds" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
