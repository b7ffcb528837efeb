"""Pseudo-arclength continuation of 2D steady states (fem_granular.branch): the parameter
derivative and the extended Jacobian against finite differences, a branch on a coarse disk
that passes the fold of the Fig. 2 oscillon (against the radial fold), the outputs, and
bad input through the CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest
from matplotlib.figure import Figure

import fem_granular as fg
from fem_granular import branch as br
from fem_granular import cli
from fem_granular.case import load_case, with_overrides
from fem_granular.errors import InputError
from fem_granular.jacobian import residual
from fem_granular.simulation import build
from fem_granular.steady import SteadyStateError

#: The fold (lower edge of the existence window) of the fixed-mass radial oscillon of
#: Fig. 2's parameters in a disk of radius 40, continued in gamma at fixed eta = 2.78
#: (fem_granular.oscillon.continue_branch, h = 0.05; 1.7991253 at h = 0.1).
GAMMA_FOLD_R40 = 1.7991253


def _disk(h: float, **sections):
    case = load_case("cases/oscillon_disk_p1.toml")    # P1 unless a test asks for an order
    return with_overrides(case, mesh={"h": h, **sections.pop("mesh", {})}, **sections)


@pytest.fixture(scope="module")
def coarse_run(tmp_path_factory):
    """The Fig. 2 oscillon run to t = 20 on the disk R = 40 at h = 3 (709 nodes)."""
    folder = tmp_path_factory.mktemp("branch") / "osc_h3"
    fg.run(_disk(3.0, time={"t_end": 20.0}, output={"save_every": 20.0,
                                                    "folder": str(folder)}))
    return folder


@pytest.fixture(scope="module")
def coarse_branch(coarse_run):
    """Its continuation in gamma from 1.8 down towards 1.79, past the fold."""
    return fg.continue_branch(coarse_run, "model.gamma", 1.79, ds=0.1, eigs=0)


def _state(order: int, seed: int = 0):
    sim = build(_disk(3.0, mesh={"order": order}))
    rng = np.random.default_rng(seed)
    U = sim.state.U + 0.05 * rng.standard_normal(sim.state.U.size)
    return sim.pde, U, sim.state.rho * (1 + 0.1 * rng.standard_normal(sim.state.rho.size))


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("name", br.PARAMETERS)
def test_parameter_derivative_matches_finite_differences(order, name):
    """dR/dp against the central difference (R(p + e) - R(p - e)) / 2e, e = 1e-3, at a
    random state: R is affine in each parameter, so the difference is exact up to round-off
    (eps |R| / e ~ 1e-13 relative); tolerance 1e-9. mu does not enter R (zero)."""
    pde, U, rho = _state(order)
    p, e = getattr(pde.params, name), 1e-3
    R = [np.concatenate(residual(br.at_parameter(pde, name, p + s), U, rho))
         for s in (e, -e)]
    fd = (R[0] - R[1]) / (2 * e)
    exact = br.parameter_derivative(pde, U, rho, name)
    assert np.linalg.norm(fd - exact) <= 1e-9 * max(np.linalg.norm(fd), 1e-300) + 1e-12
    assert (name == "mu") == (np.linalg.norm(exact) == 0.0)


@pytest.mark.parametrize("name", ["gamma", "mu"])
def test_extended_jacobian_matches_finite_differences(name):
    """The whole bordered matrix of the corrector (Jacobian, mass row, parameter column,
    arclength row) against forward differences of its residual, step 1e-7 (relative error
    O(1e-8), as for the Jacobian alone in test_steady.py); tolerance 1e-6. With the
    parameter column zeroed the check fails by orders of magnitude (shown for gamma)."""
    pde, U, rho = _state(1)
    system = br._Arclength(pde, name, pde.mass_rho @ np.ones(pde.n_nodes) @ rho)
    rng = np.random.default_rng(2)
    Y = np.concatenate([U, rho, [0.01, getattr(pde.params, name)]])
    system.Y0, system.t, system.ds = Y - 0.01 * rng.standard_normal(Y.size), \
        rng.standard_normal(Y.size), 0.3
    d = rng.standard_normal(Y.size)
    d[-1] *= 10.0                          # make the parameter's share visible
    scale = np.ones(Y.size)
    scale[3 * pde.n_nodes] = system.mass0  # the mass row of the residual is relative
    e = 1e-7
    fd = (system.residual(Y + e * d) - system.residual(Y)) / e * scale
    A = system.matrix(Y)
    assert np.linalg.norm(fd - A @ d) < 1e-6 * np.linalg.norm(A @ d)
    if name == "gamma":
        no_column = A.tolil()
        no_column[:3 * pde.n_nodes, -1] = 0.0
        assert np.linalg.norm(fd - no_column.tocsr() @ d) > 1e-3 * np.linalg.norm(A @ d)


def test_branch_passes_the_fold(coarse_run, coarse_branch):
    """From gamma = 1.8 towards 1.79 on the h = 3 disk: the branch passes the fold (the
    lower edge of the existence window), comes back past the start on the lower branch and
    stops there; every point is a steady state (residual < 1e-9) of the start's mass. The
    fold's gamma lies below the radial fold by C h^2, C = 3.1e-4, 2.8e-4, 2.7e-4 at
    h = 3, 2, 1.5 (docs/steady.md section 5): the bound is 5e-4 h^2 (4.5e-3 here, measured
    2.8e-3). |psi| at the centre falls along the branch through the fold (the upper branch
    has the larger amplitude)."""
    b = coarse_branch
    assert b.stopped == "turned back" and b.complete
    assert len(b.folds) == 1 and len(b.events) == 1
    fold = b.folds[0]
    assert 0 < GAMMA_FOLD_R40 - fold.parameter < 5e-4 * 3.0**2
    gammas = [q.parameter for q in b.points]
    assert min(gammas) >= fold.parameter - 1e-9 and gammas[0] == pytest.approx(1.8)
    assert min(gammas) - fold.parameter < 1e-4   # a point close to the fold
    amp = [q.psi_abs_center for q in b.points]
    assert all(a > c for a, c in zip(amp, amp[1:], strict=False))
    pde = fg.steady.start_from(coarse_run)[0]
    m = np.concatenate([np.repeat(pde.ops.m, 2), pde.ops.m])   # the lumped mass (P1)
    for q in b.points:
        R = np.concatenate(residual(br.at_parameter(pde, "gamma", q.parameter), q.U, q.rho))
        assert np.sqrt(R @ (R / m)) < 1e-9
        assert q.mass == pytest.approx(b.points[0].mass, rel=1e-12)


def test_landing_on_the_target(coarse_run):
    """Continued upwards to gamma = 1.801 (inside the window): the last point is at 1.801
    exactly (the last step's arclength row replaced by gamma = 1.801), its |psi| at the
    centre above the start's, and Newton's method at 1.801 from it does not move it."""
    b = fg.continue_branch(coarse_run, "gamma", 1.801, ds=0.1, eigs=0)
    assert b.stopped == "reached" and b.points[-1].parameter == pytest.approx(1.801, abs=1e-12)
    assert b.points[-1].psi_abs_center > b.points[0].psi_abs_center
    pde = fg.steady.start_from(coarse_run)[0]
    U, _, _, its = fg.steady.newton(br.at_parameter(pde, "gamma", 1.801), b.points[-1].U,
                                    b.points[-1].rho)
    assert np.max(np.abs(U - b.points[-1].U)) < 1e-8


def test_eigenvalues_along_the_branch(coarse_run):
    """Two steps with 3 leading eigenvalues: a real eigenvalue grows towards the fold (the
    fold's mode), and the table has their real and imaginary parts and the stable flag.
    At h = 3 the mesh makes the translation pair split and one positive (+1.15e-4,
    docs/steady.md section 3), so no point of this mesh is flagged stable."""
    b = fg.continue_branch(coarse_run, "gamma", 1.79, ds=0.1, eigs=3, max_steps=3)
    assert b.stopped == "max-steps" and len(b.points) == 3
    row = b.table()[0]
    assert {"gamma", "norm", "psi_abs_max", "psi_abs_center", "mass", "lambda1_re",
            "lambda3_im", "stable"} <= row.keys()
    assert all(q.stable is False for q in b.points)
    assert b.points[0].eigenvalues[0].real == pytest.approx(1.15e-4, rel=0.05)


def test_outputs_and_the_figure(coarse_branch, tmp_path):
    """The table as CSV (one row per point) and JSON (strict: no NaN), the figure as PNG;
    written into a new folder and never over an earlier one."""
    b = coarse_branch
    assert b.csv().count("\n") == len(b.points) + 1
    data = json.loads(json.dumps(b.summary(), allow_nan=False))
    assert data["events"][0]["kind"] == "fold" and len(data["points"]) == len(b.points)
    fig = b.figure()
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    assert b.png().startswith(b"\x89PNG")
    dests = br.outputs(tmp_path / "out")
    assert not (tmp_path / "out").exists()            # made only when written
    dests[0].write(b.csv())
    with pytest.raises(InputError, match="never overwritten"):
        br.outputs(tmp_path / "out")


def test_bad_parameter_and_target(coarse_run):
    """An unknown parameter, a target the model does not allow, no target, the start's own
    value: ContinuationError (an InputError), one paragraph naming the option."""
    for param, to, says in (("model.eta", 1.0, "eta is alpha/beta"),
                            ("model.zeta", 1.0, "not a parameter"),
                            ("beta", -1.0, "model.beta = -1.0"),
                            ("gamma", None, "--to"), ("gamma", 1.8, "already has")):
        with pytest.raises(br.ContinuationError, match=says) as err:
            fg.continue_branch(coarse_run, param, to)
        assert "\n" not in str(err.value)


def test_newton_at_the_start_must_converge(coarse_run):
    """A start from which Newton's method does not converge (max_iter = 1) is a
    SteadyStateError (exit 2 on the command line)."""
    with pytest.raises(SteadyStateError, match="did not converge"):
        fg.continue_branch(coarse_run, "gamma", 1.79, max_iter=1)


def test_an_early_stop_keeps_what_it_found(coarse_run, tmp_path, monkeypatch, capsys):
    """A corrector that never converges (no factorisation allowed): the step halves down to
    ds/1000, the continuation stops as "stalled", and the CLI still writes the table of what
    it found (the start) and exits 1, saying why on stderr."""
    monkeypatch.setattr(br, "CORRECTOR_STEPS", 0)
    out = tmp_path / "stalled"
    code = cli.main(["continue", str(coarse_run), "--to", "1.79", "--eigs", "0",
                     "-o", str(out)])
    assert code == 1
    assert "stopped early" in capsys.readouterr().err
    assert (out / "branch.csv").read_text().count("\n") == 2
    assert json.loads((out / "branch.json").read_text())["stopped"] == "stalled"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fem_granular", "continue", *args],
                          capture_output=True, text=True, timeout=300)


def test_cli_json_and_no_overwrite(coarse_run, tmp_path):
    """``fem-granular continue RUN --to 1.7995 --json -o OUT``: exit 0, one JSON object
    with the points, and branch.csv/json/png in OUT. Run again into OUT: exit 2 with
    one paragraph before any work, the earlier files kept byte for byte."""
    out = tmp_path / "cont"
    run = _cli(str(coarse_run), "--param", "model.gamma", "--to", "1.7995", "--ds", "0.1",
               "--eigs", "0", "-o", str(out), "--json")
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    assert data["stopped"] == "reached"
    assert data["points"][-1]["gamma"] == pytest.approx(1.7995, abs=1e-12)
    assert data["table"] == str(out / "branch.csv")
    assert sorted(p.name for p in out.iterdir()) == sorted(br.OUTPUT_FILES)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    again = _cli(str(coarse_run), "--to", "1.79", "-o", str(out))
    assert again.returncode == 2 and "never overwritten" in again.stderr
    assert "Traceback" not in again.stderr and len(again.stderr.strip().splitlines()) == 1
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


@pytest.mark.parametrize("make, args, says", [
    (lambda d: d, ("--to", "1.79"), "run folder"),
    (None, ("--param", "model.eta", "--to", "1.0"), "eta is alpha/beta"),
    (None, ("--to", "nan"), "model.gamma = nan"),
])
def test_cli_bad_input_exits_2(coarse_run, tmp_path, make, args, says):
    """No frame (an empty folder), a parameter that does not exist, a target that is not a
    number the model allows: exit 2, one paragraph, no traceback, nothing written."""
    source = make(tmp_path / "empty") if make else coarse_run
    source.mkdir(exist_ok=True)
    out = tmp_path / "out"
    run = _cli(str(source), *args, "--eigs", "0", "-o", str(out))
    assert run.returncode == 2, (run.stdout, run.stderr)
    assert says in run.stderr and "Traceback" not in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_continue_branch_is_exported():
    """``fg.continue_branch`` and ``fg.SteadyBranch`` beside ``fg.run`` and ``fg.steady``."""
    assert fg.continue_branch is br.continue_branch and fg.SteadyBranch is br.SteadyBranch
    assert {"continue_branch", "SteadyBranch"} <= set(fg.__all__)


@pytest.mark.slow
def test_fold_converges_to_the_radial_fold(tmp_path):
    """h = 2 and 1.5: the 2D fold lies below the radial one by C h^2 with C = 2.82e-4 and
    2.74e-4 (accepted: 2.4e-4 to 3.2e-4), and the Richardson extrapolation of the two as
    gamma + C h^2 lands within 1e-4 of the radial fold (measured -4e-5): no offset between
    the 2D and the radial window (docs/steady.md section 5)."""
    folds = {}
    for h in (2.0, 1.5):
        folder = tmp_path / f"osc_h{h}"
        fg.run(_disk(h, time={"t_end": 20.0}, output={"save_every": 20.0,
                                                      "folder": str(folder)}))
        b = fg.continue_branch(folder, "gamma", 1.79, ds=0.1, eigs=0)
        assert b.stopped == "turned back" and len(b.folds) == 1
        folds[h] = b.folds[0].parameter
        assert 2.4e-4 < (GAMMA_FOLD_R40 - folds[h]) / h**2 < 3.2e-4
    limit = (4.0 * folds[1.5] - 2.25 * folds[2.0]) / (4.0 - 2.25)
    assert abs(limit - GAMMA_FOLD_R40) < 1e-4


def test_default_output_folder(coarse_run, tmp_path):
    """Without -o the files go to branches/RUN_KEY (a case file: its stem)."""
    assert br.default_folder(coarse_run, "gamma") == br.Path("branches") / "osc_h3_gamma"
    case = tmp_path / "disk.toml"
    case.write_text("")
    assert br.default_folder(case, "beta") == br.Path("branches") / "disk_beta"


def test_ctrl_c_keeps_what_it_found(coarse_run, tmp_path, monkeypatch):
    """Ctrl-C during the third corrector: the start and the two points found are written,
    and the CLI exits 130 (as a run stopped by SIGINT)."""
    calls, correct = [], br._Arclength.correct

    def interrupted(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return correct(self, *args, **kwargs)

    monkeypatch.setattr(br._Arclength, "correct", interrupted)
    out = tmp_path / "stopped"
    assert cli.main(["continue", str(coarse_run), "--to", "1.79", "--ds", "0.1", "--eigs",
                     "0", "-o", str(out)]) == 130
    data = json.loads((out / "branch.json").read_text())
    assert data["stopped"] == "interrupted" and len(data["points"]) == 3
