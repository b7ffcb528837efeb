"""Checkpoints are verified on reading, and a bad newest one falls back to the older one.

Each fault is made on the newest checkpoint of a finished tiny run (a disk of radius 5 at
h = 1, 20 steps; checkpoints at t = 8 and t = 10). Resuming must then go on from the
older checkpoint, warn naming the bad file, and end on exactly (bit for bit) the state of
the uninterrupted run, since the arithmetic from a checkpoint repeats exactly. When no
checkpoint is good, the CLI refuses with exit 2 and names each file and its fault.
"""

from __future__ import annotations

import copy
import logging
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import make_case

import fem_granular as fg
from fem_granular import checkpoint as ck
from fem_granular.cli import main
from fem_granular.simulation import resume

CASE = make_case({"shape": "disk", "radius": 5.0}, 1.0, dt=0.5, t_end=10.0,
                 initial={"psi": "noise", "amplitude": 0.1, "seed": 3})
CASE["output"]["save_every"] = 2.0


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished run folder and its final state."""
    folder = tmp_path_factory.mktemp("ckpt") / "run"
    r = fg.run(copy.deepcopy(CASE), folder=folder)
    assert r.status == "completed"
    return folder, r.state


@pytest.fixture
def run_copy(finished, tmp_path):
    """A private copy of the finished run, its checkpoints (older, newer), the final state."""
    folder = tmp_path / "run"
    shutil.copytree(finished[0], folder)
    found = sorted((folder / "checkpoints").glob("ckpt_*.npz"))
    assert len(found) == 2
    return folder, found, finished[1]


def _resave(path: Path, change, checksum: bool = True) -> None:
    """Rewrite a checkpoint with ``change(arrays)`` applied; with ``checksum`` the stored
    checksum is recomputed, so that only the field check can catch the change."""
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    if checksum:
        arrays["checksum"] = np.array(ck.digest({k: v for k, v in arrays.items()
                                                 if k != "checksum"}))
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _flip_a_bit(path: Path) -> None:
    """One bit of U's data flipped in the file as it is (zip CRC or checksum catch it)."""
    data = bytearray(path.read_bytes())
    with np.load(path) as z:
        u = z["U"]
    at = bytes(data).find(u.tobytes()) + 8 * (len(u) // 2)
    assert at > 8 * (len(u) // 2)
    data[at] ^= 0x10
    path.write_bytes(bytes(data))


def _change_a_value(path: Path) -> None:
    """A valid file with one value of U changed: only the checksum can tell."""
    def change(a):
        a["U"] = a["U"].copy()
        a["U"][3] += 1e-12
    _resave(path, change, checksum=False)


def _drop_rho(path: Path) -> None:
    _resave(path, lambda a: a.pop("rho"))


def _short_U(path: Path) -> None:
    _resave(path, lambda a: a.update(U=a["U"][:-2]))


def _history_of_wrong_size(path: Path) -> None:
    _resave(path, lambda a: a.update(h0_F_rho=a["h0_F_rho"][:-1]))


def _too_many_levels(path: Path) -> None:
    """sbdf2 keeps one history level; the file claims two (the second one present)."""
    def change(a):
        a["n_levels"] = np.array(2)
        a |= {k.replace("h0_", "h1_"): v for k, v in list(a.items()) if k.startswith("h0_")}
    _resave(path, change)


def _nan_state(path: Path) -> None:
    """A NaN in the state, with the checksum recomputed over it: only the finiteness
    check can tell (it was accepted, and the resumed run blew up at once)."""
    def change(a):
        a["rho"] = a["rho"].copy()
        a["rho"][7] = np.nan
    _resave(path, change)


def _fifo(path: Path) -> None:
    """A FIFO in place of the checkpoint: never opened (it would block the read)."""
    path.unlink()
    os.mkfifo(path)


FAULTS = {
    "truncated": (_truncate, "unreadable"),
    "non-finite, checksum recomputed": (_nan_state, "'rho' holds non-finite values"),
    "bit flipped": (_flip_a_bit, ""),
    "value changed": (_change_a_value, "checksum does not match"),
    "missing key": (_drop_rho, "'rho' is missing"),
    "wrong shape": (_short_U, "'U' has dtype float64 and shape"),
    "wrong history shape": (_history_of_wrong_size, "'h0_F_rho' has dtype"),
    "too many levels": (_too_many_levels, "2 history levels; sbdf2 keeps at most 1"),
}


def test_a_fifo_checkpoint_is_never_opened(run_copy, capsys):
    """A FIFO named as the newest checkpoint is not listed (opening it would block), and
    resume refuses the folder naming it."""
    folder, (older, newest), final = run_copy
    _fifo(newest)
    _, _, used, skipped = ck.load_newest_good(folder, len(final.rho))
    assert used == older and skipped == []
    assert main(["resume", str(folder), "-q"]) == 2
    assert f"{newest}: is not a regular file" in capsys.readouterr().err


@pytest.mark.parametrize("fault", FAULTS)
def test_a_bad_newest_checkpoint_falls_back_to_the_older_one(run_copy, fault, caplog):
    folder, (older, newest), final = run_copy
    make, why = FAULTS[fault]
    make(newest)
    state, _, used, skipped = ck.load_newest_good(folder, len(final.rho))
    assert used == older and state.t == 8.0
    assert [p for p, _ in skipped] == [newest] and why in skipped[0][1]
    assert str(newest) in skipped[0][1]
    with caplog.at_level(logging.WARNING, logger="fem_granular"):
        r = resume(folder)
    assert r.status == "completed" and r.state.t == 10.0
    np.testing.assert_array_equal(r.state.U, final.U)       # the run's own arithmetic
    np.testing.assert_array_equal(r.state.rho, final.rho)
    warned = " ".join(rec.getMessage() for rec in caplog.records)
    assert newest.name in warned and older.name in warned


@pytest.fixture(scope="module")
def other_run(tmp_path_factory) -> Path:
    """A run of another case (gamma 1.81) on the same mesh: its checkpoints are valid, of
    the same names and sizes, and not of the run of CASE."""
    case = copy.deepcopy(CASE)
    case["model"]["gamma"] = 1.81
    folder = tmp_path_factory.mktemp("other") / "run"
    assert fg.run(case, folder=folder).status == "completed"
    return folder


def test_a_valid_checkpoint_of_another_run_falls_back_to_the_older_one(run_copy, other_run,
                                                                      caplog, capsys):
    """Found: a valid checkpoint from another run in place of the newest one made resume
    refuse the folder without trying the older checkpoint. Now it is passed over like a
    corrupt one; when none is of this run, exit 2 names each file and why."""
    folder, (older, newest), final = run_copy
    both = folder.parent / "both"
    shutil.copytree(folder, both)
    for p in (older, newest):
        shutil.copy(other_run / "checkpoints" / p.name, both / "checkpoints" / p.name)
    assert main(["resume", str(both), "-q"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "no usable checkpoint" in err
    for p in (older, newest):
        assert f"{both / 'checkpoints' / p.name}: not this run's checkpoint: case.toml " \
               "differs from the case the checkpoint was made with (changed: [model] " \
               "gamma)" in err
    shutil.copy(other_run / "checkpoints" / newest.name, newest)
    with caplog.at_level(logging.WARNING, logger="fem_granular"):
        r = resume(folder)
    assert r.status == "completed"
    np.testing.assert_array_equal(r.state.U, final.U)
    assert newest.name in caplog.text and "not this run's checkpoint" in caplog.text


def test_a_checkpoint_for_another_mesh_size_is_not_used(run_copy):
    folder, (older, newest), final = run_copy
    n = len(final.rho)
    with pytest.raises(fg.InputError) as err:
        ck.load_newest_good(folder, n + 1)
    message = str(err.value)
    assert f"it holds {n} nodes, the mesh has {n + 1}" in message
    assert str(older) in message and str(newest) in message


def test_no_good_checkpoint_is_a_clean_exit_2_naming_each_file(run_copy, capsys):
    folder, (older, newest), _ = run_copy
    _truncate(newest)
    _drop_rho(older)
    assert main(["resume", str(folder), "-q"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "no usable checkpoint" in err
    assert f"{newest}: not a usable checkpoint: unreadable" in err
    assert f"{older}: not a usable checkpoint: the entry 'rho' is missing" in err


def test_listing_ignores_symlinks_and_temporary_files(run_copy, tmp_path):
    folder, found, _ = run_copy
    outside = tmp_path / "elsewhere.npz"
    shutil.copy(found[-1], outside)
    os.symlink(outside, folder / "checkpoints" / "ckpt_999999999.npz")
    (folder / "checkpoints" / ".fg-tmp-0123456789ab.ckpt_999999998.npz.tmp").write_bytes(b"x")
    (folder / "checkpoints" / "ckpt_999999997.npz.tmp").write_bytes(b"x")
    assert ck.list_checkpoints(folder) == found


def test_a_new_checkpoint_removes_stale_later_and_temporary_ones(run_copy):
    """After a fallback the run writes checkpoints again from the older step: the bad
    newer file (a lost future) and half-written temporaries go."""
    folder, (older, newest), _ = run_copy
    _truncate(newest)
    stale = folder / "checkpoints" / ".fg-tmp-0123456789ab.ckpt_000000018.npz.tmp"
    stale.write_bytes(b"partial")
    state, meta, _, _ = ck.load_newest_good(folder)
    keys = ("dt", "scheme", "mass0", "n_frames", "case_hash", "mesh_hash", "case_toml")
    assert ck.write_checkpoint(folder, state, **{k: meta[k] for k in keys}) == older
    assert ck.list_checkpoints(folder) == [older]
    assert not stale.exists() and not newest.exists()
    again, _ = ck.read_checkpoint(older, len(state.rho))
    np.testing.assert_array_equal(again.U, state.U)


@pytest.mark.parametrize("scheme,at", [("sbdf4", 2), ("sbdf4", 5), ("sbdf3", 4)])
def test_history_levels_round_trip_bit_identically(tmp_path, scheme, at):
    """A checkpoint in the middle of the start-up (2 of SBDF4's 3 levels) or after it, read
    back and continued, gives the uninterrupted run's fields to the last bit."""
    case = copy.deepcopy(CASE)
    case["time"]["scheme"] = scheme
    sim = fg.build(case)
    s = sim.state
    for _ in range(at):
        s = sim.stepper.step(s)
    assert len(s.history) == min(at, sim.stepper.scheme.levels)
    ck.write_checkpoint(tmp_path, s, dt=0.5, scheme=scheme, mass0=1.0, n_frames=1,
                        case_hash="c", mesh_hash="m", case_toml="")
    back, meta = ck.read_checkpoint(ck.list_checkpoints(tmp_path)[-1], len(s.rho))
    assert meta["scheme"] == scheme and len(back.history) == len(s.history)
    a, b = s, back
    for _ in range(6):
        a, b = sim.stepper.step(a), sim.stepper.step(b)
    np.testing.assert_array_equal(a.U, b.U)
    np.testing.assert_array_equal(a.rho, b.rho)


def test_sbdf4_run_resumed_from_an_older_checkpoint_is_bit_identical(tmp_path, caplog):
    """SBDF4 keeps three history levels; a run whose newest checkpoint is corrupt resumes
    from the older one (t = 8) and ends on the uninterrupted run's bits."""
    case = copy.deepcopy(CASE)
    case["time"]["scheme"] = "sbdf4"
    r = fg.run(case, folder=tmp_path / "run")
    older, newest = sorted((tmp_path / "run" / "checkpoints").glob("ckpt_*.npz"))
    _flip_a_bit(newest)
    with caplog.at_level(logging.WARNING, logger="fem_granular"):
        again = resume(tmp_path / "run")
    assert again.status == "completed" and newest.name in caplog.text
    np.testing.assert_array_equal(again.state.U, r.state.U)
    np.testing.assert_array_equal(again.state.rho, r.state.rho)
    assert [len(lv.U) for lv in again.state.history] == [len(r.state.U)] * 3
