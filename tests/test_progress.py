"""Long commands report progress: a run whose stderr is a file (a batch job) gets progress
lines there and in run.log as it goes (on a terminal the bar shows instead, and -q silences
both: tests/test_run.py::test_progress_bar_only_on_a_terminal); phase-diagram and
oscillon-branch say what they are doing, step by step, instead of nothing until they end."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from test_reliability_cli import TINY

from fem_granular import amplitude, controller, oscillon
from fem_granular.cli import PROGRESS_LOGGER, main

# t_end = 20 in steps of 0.5: the ten lines at t = 2, 4, ..., 20 take 40 steps
CASE = TINY.replace("t_end = 1.0", "t_end = 20.0").replace("save_every = 0.5",
                                                           "save_every = 10.0")
LINE = re.compile(r"t = (\S+) of 20 \((\d+) %\), step (\d+), [\d.]+ steps/s, \d+ s")


def test_the_loggers_name_is_the_controllers():
    assert controller.progress_log.name == PROGRESS_LOGGER


def _case(tmp_path: Path) -> Path:
    path = tmp_path / "case.toml"
    path.write_text(CASE)
    return path


def test_a_run_to_a_file_writes_progress_lines_there_and_in_run_log(tmp_path):
    folder = tmp_path / "run"
    with open(tmp_path / "err.txt", "w") as err, open(tmp_path / "out.txt", "w") as out:
        done = subprocess.run([sys.executable, "-m", "fem_granular", "run",
                               str(_case(tmp_path)), "-o", str(folder)], stdout=out,
                              stderr=err, timeout=300)
    assert done.returncode == 0
    stderr = (tmp_path / "err.txt").read_text()
    shown = [LINE.search(line).groups() for line in stderr.splitlines() if LINE.search(line)]
    assert [(float(t), int(p)) for t, p, _ in shown] == [(2.0 * i, 10 * i) for i in range(1, 11)]
    assert [int(step) for *_, step in shown] == [4 * i for i in range(1, 11)]
    assert "it/s" not in stderr and "\r" not in stderr          # no progress bar in a file
    log = (folder / "run.log").read_text()
    assert len(LINE.findall(log)) == 10
    assert log.index("t = 10 of 20 (50 %)") < log.index("completed")
    assert "about" in log                                        # the time left


def test_phase_diagram_reports_each_stage_as_it_starts(tmp_path, monkeypatch, capsys):
    """The work is made small (a 20 x 20 grid, no continuation); the stage lines come before
    the work they announce (each stub checks what was printed before it ran)."""
    seen = {}
    real = amplitude.phase_diagram

    def grid(**kw):
        seen["grid"] = capsys.readouterr().err
        return real(**{**kw, "n": 20})

    def dots():
        seen["dots"] = capsys.readouterr().err
        return []

    monkeypatch.setattr(amplitude, "phase_diagram", grid)
    monkeypatch.setattr(oscillon, "stable_points", dots)
    assert main(["phase-diagram", "-o", str(tmp_path / "fig1.png")]) == 0
    assert "[1/3] the regions of Eq. (A)" in seen["grid"]
    assert "[2/3] the stable oscillons" in seen["dots"]
    err = capsys.readouterr().err
    assert "[3/3] drawing" in err and re.search(r"done in \d+ s", err)
    assert main(["phase-diagram", "-o", str(tmp_path / "again.png"), "-q"]) == 0
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("argv, stages", [
    ([], ["the Fig. 2 oscillon", "the start of the branch", "continuing the branch",
          "drawing"]),
    (["--modes", "0-1"], ["the Fig. 2 oscillon", "the start of the branch",
                          "continuing the branch", "the spectra of modes 0, 1", "drawing"]),
])
def test_oscillon_branch_reports_each_stage(tmp_path, monkeypatch, capsys, argv, stages):
    """A coarse disk (R = 20, h = 0.5) and a short branch, so that it takes seconds."""
    from fem_granular.oscillon import continuation

    real = continuation.continue_branch

    def short(start, **kw):
        return real(start, **{**kw, "max_steps": 4})

    monkeypatch.setattr(oscillon, "continue_branch", short)
    assert main(["oscillon-branch", "--R", "20", "--h", "0.5", "-o",
                 str(tmp_path / "fig3.png"), *argv]) == 0
    err = capsys.readouterr().err
    n = len(stages)
    for i, stage in enumerate(stages, 1):
        assert f"[{i}/{n}] {stage}" in err, err
    assert re.search(r"done in \d+ s", err)
