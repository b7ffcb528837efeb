"""A steady state's leading eigenvectors as frames of a run folder
(fem_granular.steady_frames, ``fem-granular steady -o``), drawn by ``fem-granular render``;
and Ctrl-C (a real SIGINT in a subprocess) during the starting Newton of ``steady -o`` and
``continue``: exit 130, one line, no traceback, nothing written."""

import hashlib
import json
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest

from fem_granular import cli
from fem_granular.case import case_to_toml, load_case, with_overrides
from fem_granular.errors import InputError
from fem_granular.jacobian import jacobian
from fem_granular.render import render_frames
from fem_granular.runfolder import open_run
from fem_granular.simulation import build
from fem_granular.steady import SteadyStateError, System
from fem_granular.steady_frames import perturbation, steady_run

K = 2


@pytest.fixture(scope="module")
def case_file(tmp_path_factory):
    """The Fig. 2 oscillon disk (R = 40) at h = 3 (709 nodes) as a case file."""
    case = with_overrides(load_case("cases/oscillon_disk_p1.toml"), mesh={"h": 3.0})
    path = tmp_path_factory.mktemp("steady_frames") / "disk.toml"
    path.write_text(case_to_toml(case))
    return path


@pytest.fixture(scope="module")
def written(case_file):
    """``steady_run`` of it with K eigenvectors: (SteadyState, run folder)."""
    return steady_run(case_file, case_file.parent / "eigs", eigs=K)


def test_frames_hold_the_state_and_its_eigenvectors(case_file, written):
    """Frame 0 is the steady state; frame j the real perturbation of eigenvector j, scaled
    to max|psi'| = 1, which satisfies J w = lambda M w (a real eigenvalue here) to 1e-8
    relative (ARPACK's tol is 1e-12 on the shift-inverted problem; the frames are
    float64); status.json lists the eigenvalues in frame order."""
    s, folder = written
    run = open_run(folder)
    assert run.times == tuple(float(j) for j in range(K + 1))
    assert np.array_equal(run.frame(0).rho, s.rho)
    pde = build(case_file).pde
    M, J = System(pde, 1.0).M, jacobian(pde, s.U, s.rho)
    for j in range(1, K + 1):
        fr, lam = run.frame(j), s.eigenvalues[j - 1]
        assert abs(lam.imag) < 1e-12
        assert np.abs(fr.psi).max() == pytest.approx(1.0, abs=1e-12)
        U, rho = perturbation(s.eigenvectors[:, j - 1], pde.n_nodes)
        assert np.allclose(fr.psi, U[0::2] + 1j * U[1::2], rtol=0, atol=1e-12)
        w = np.concatenate([U, rho])
        assert np.linalg.norm(J @ w - lam.real * (M @ w)) < 1e-8 * np.linalg.norm(J @ w)
    status = json.loads((folder / "status.json").read_text())
    assert status["status"] == "completed"
    assert np.allclose([complex(*z) for z in status["eigenvalues"]], s.eigenvalues)


def test_render_draws_an_eigenvector(written, tmp_path):
    """``render_frames`` (what ``fem-granular render`` calls) draws frame 1 with no change:
    the picture is not blank (its gray levels span more than 200 of 255: the eigenvector's
    extremes are the colour scale's ends) and differs from the steady state's (on more than
    1 % of the pixels by more than 20 levels, by more than 150 at most; measured 2.5 % and
    212: the oscillon covers a few % of the disk, and the mode is a dipole where the state
    has one bump)."""
    _, folder = written
    pics = [iio.imread(render_frames(folder, "re_psi", k, tmp_path / f"f{k}.png",
                                     size=200)[0]).astype(float) for k in (0, 1)]
    state, mode = (p[..., :3].mean(axis=-1) for p in pics)
    assert np.ptp(mode) > 200
    assert np.mean(np.abs(mode - state) > 20) > 0.01
    assert np.abs(mode - state).max() > 150


def test_an_existing_folder_is_kept(case_file, written):
    """A second ``steady -o`` into the same folder: exit 2 before any work, every file
    kept byte for byte."""
    _, folder = written
    before = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.rglob("*")
              if p.is_file()}
    assert cli.main(["steady", str(case_file), "--eigs", "1", "-o", str(folder)]) == 2
    assert before == {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.rglob("*")
                      if p.is_file()}


def test_a_failed_newton_leaves_no_folder(case_file):
    """Newton that does not converge (one step allowed): SteadyStateError (exit 2 from the
    CLI) and the new folder removed again."""
    out = case_file.parent / "failed"
    with pytest.raises(SteadyStateError):
        steady_run(case_file, out, eigs=1, max_iter=1)
    assert not out.exists()
    assert issubclass(SteadyStateError, InputError)


#: Runs the CLI with a real SIGINT sent to itself as the starting Newton begins.
INTERRUPT = """
import os, signal, sys
from fem_granular import branch, cli, steady
real = steady.newton
def newton(*args, **kwargs):
    os.kill(os.getpid(), signal.SIGINT)
    return real(*args, **kwargs)
steady.newton = branch.newton = newton
sys.exit(cli.main(sys.argv[1:]))
"""


@pytest.mark.parametrize("command", [["steady", "--eigs", "1"],
                                     ["continue", "--to", "1.79", "--eigs", "0"]])
def test_ctrl_c_in_the_starting_newton(case_file, tmp_path, command):
    """SIGINT during the first Newton iteration: exit 130, one line on stderr, no
    traceback, and no output folder (the old code let the KeyboardInterrupt escape: a
    traceback)."""
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-c", INTERRUPT, command[0], str(case_file),
                          *command[1:], "-o", str(out)], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 130, run.stderr
    assert "Traceback" not in run.stderr
    assert run.stderr.strip().count("\n") == 0 and "interrupted" in run.stderr
    assert not out.exists()
