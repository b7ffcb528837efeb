"""A frame format is one class: a toy ``.npz`` format, registered for the test, runs a
short case, is read back by every reader of the run folder, and is resumed after an
interruption into the very series an uninterrupted run writes.

The reference of the resume test is an independent path: the same case run without
interruption in memory (``write=False``, no format, no file), whose frames must equal the
resumed run's to the last bit (exact equality, no tolerance: the arithmetic is the same).
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from conftest import press_ctrl_c_at
from test_notebook_run import CASE as TINY

import fem_granular as fg
from fem_granular import runfolder as rf
from fem_granular.case import as_case, case_to_toml
from fem_granular.cli import main
from fem_granular.runfolder.formats import FORMATS, FrameFormat, register
from fem_granular.safe_read import read_regular

# The tiny case of the notebook tests (24 steps, 7 frames), written as the toy format.
CASE = dict(TINY, output={"save_every": 1.0, "format": "npz"})


class Npz(FrameFormat):
    """The whole of a new format: a frame is an ``.npz`` of its time, mesh and fields,
    the index a JSON list of ``[t, name]``."""

    name, suffix, magic, index, index_kind = "npz", ".npz", b"PK\x03\x04", "run.npz.json", \
        "npz index"
    limits: ClassVar[dict[str, int]] = {"run.npz.json": 1 << 20}

    def write_frame(self, folder, name, t, points, triangles, fields):
        buf = io.BytesIO()
        np.savez(buf, t=t, points=points, triangles=triangles, **fields)
        rf.write_file(folder, name, buf.getvalue())

    def index_text(self, entries, n_points, n_triangles):
        return json.dumps([[t, name] for t, name in entries])

    def parse_index(self, data):
        return [(float(t), str(name)) for t, name in json.loads(data)]

    def read_frame(self, path, t, folder, follow):
        try:
            with np.load(io.BytesIO(read_regular(path, "frame", 1 << 26, follow))) as z:
                fields = {k: z[k] for k in rf.FIELDS}
                return rf.Frame(float(z["t"]) if np.isnan(t) else t, z["points"],
                                z["triangles"], fields)
        except (OSError, ValueError, KeyError) as err:
            raise rf.RunFolderError(f"{path}: not an npz frame ({err}).") from err


@pytest.fixture
def npz():
    register(Npz)
    yield FORMATS["npz"]
    del FORMATS["npz"]


def test_a_toy_format_runs_is_read_by_every_reader_and_overwritten(npz, tmp_path):
    case = dict(CASE, output=dict(CASE["output"], folder=str(tmp_path / "run")))
    r = fg.run(case)
    run = tmp_path / "run"
    names = sorted(p.name for p in (run / rf.FRAMES).iterdir())
    assert names == [f"frame_{k:06d}.npz" for k in range(7)]
    assert (run / "run.npz.json").is_file() and not (run / rf.PVD).exists()
    opened = rf.open_run(run)
    assert opened.format is npz and opened.times == tuple(float(k) for k in range(7))
    np.testing.assert_array_equal(opened.last_frame().psi, r.psi)
    assert rf.read_frame_file(opened.files[2]).t == 2.0      # a lone frame, by its suffix
    np.testing.assert_array_equal(opened.diagnostics()["t"], np.arange(7.0))
    # --overwrite knows the format's index as the run's own file
    fg.run(case, overwrite=True)
    assert sorted(p.name for p in run.iterdir() if p.name not in ("checkpoints",)) == sorted(
        [*rf.run_files()[:2], "case.toml", "mesh.msh", "diagnostics.csv", "provenance.json",
         "run.log", "frames", "run.npz.json"])


def test_a_toy_format_resumes_into_the_uninterrupted_series(npz, tmp_path, monkeypatch):
    case = dict(CASE, output=dict(CASE["output"], folder=str(tmp_path / "run")))
    press_ctrl_c_at(monkeypatch, 3.5)      # between the frames at t = 3 and t = 4
    with pytest.raises(KeyboardInterrupt):
        fg.run(case)
    monkeypatch.undo()
    assert rf.read_status(tmp_path / "run")["status"] == "interrupted"
    # the checkpoint's own frame (t = 4), damaged: resume writes it again from the state
    (tmp_path / "run" / rf.FRAMES / "frame_000004.npz").write_bytes(b"damaged")
    assert main(["resume", str(tmp_path / "run"), "-q"]) == 0
    resumed = rf.open_run(tmp_path / "run")
    reference = fg.run(dict(CASE, output={"save_every": 1.0}), write=False)
    assert resumed.times == tuple(f.t for f in reference.frames)
    for a, b in zip(resumed.frames(), reference.frames, strict=True):
        for k in rf.FIELDS:
            np.testing.assert_array_equal(a.fields[k], b.fields[k])
    got, want = resumed.diagnostics(), reference.diagnostics
    for k in want:
        if k != "wall_time":
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)


def test_an_unregistered_format_is_refused_naming_the_choices(tmp_path, capsys):
    toml = Path(tmp_path / "case.toml")
    toml.write_text(case_to_toml(as_case(dict(CASE, output={"save_every": 1.0})))
                    .replace('format = "vtu"', 'format = "npz"'))
    assert main(["run", str(toml), "-o", str(tmp_path / "run"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "[output] format" in err and "vtu" in err and "xdmf" in err
    assert "Traceback" not in err and not (tmp_path / "run").exists()
