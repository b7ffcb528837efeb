"""Newton's method for steady states on the mesh and their spectrum (fem_granular.steady),
against finite differences, the dispersion relation of the flat state, and the radial
oscillon of a finite disk."""

import json
import subprocess
import sys

import numpy as np
import pytest

import fem_granular as fg
from fem_granular import jacobian as jac
from fem_granular import steady as st
from fem_granular.case import load_case, with_overrides
from fem_granular.errors import InputError
from fem_granular.pde import TsimringAranson
from fem_granular.runfolder import open_run
from fem_granular.simulation import build
from fem_granular.theory import growth_rates

#: |psi(0)| of the fixed-mass oscillon of Fig. 2 in a disk of radius 40
#: (fem_granular.oscillon.solve(FIG2, R=40, h=0.05, mode=FIXED_MASS); 0.50272680 at h = 0.2).
PSI0_R40 = 0.5027267780
#: Largest m = 2 eigenvalue of that oscillon (fem_granular.oscillon.modes.mode_spectrum,
#: the same to 8 digits at h = 0.2 and 0.1).
LAMBDA_M2_R40 = -2.08902e-3


def _disk(h: float, **sections):
    case = load_case("cases/oscillon_disk_p1.toml")    # P1: the bounds below are its O(h^2)
    return with_overrides(case, mesh={"h": h, **sections.pop("mesh", {})}, **sections)


def _oscillon_run(tmp_path, h: float, t_end: float = 20.0):
    """A short run of the Fig. 2 oscillon on the disk R = 40 at mesh size h."""
    folder = tmp_path / f"osc_h{h}"
    fg.run(_disk(h, time={"t_end": t_end}, output={"save_every": t_end, "folder": str(folder)}))
    return folder


def _random_state(sim, seed=0):
    rng = np.random.default_rng(seed)
    U = sim.state.U + 0.05 * rng.standard_normal(sim.state.U.size)
    return U, sim.state.rho * (1 + 0.1 * rng.standard_normal(sim.state.rho.size))


@pytest.mark.parametrize("order", [1, 2])
def test_jacobian_matches_finite_differences(order):
    """J d against (R(X + e d) - R(X)) / e at a random state, e = 1e-7: the forward
    difference errs by O(e |R''|) + O(eps |R| / e), both ~1e-8 relative here (measured
    4e-8 at P1, 3e-8 at P2); tolerance 1e-6. Without the drift's derivative the same check
    fails by orders of magnitude, so it sees every block."""
    sim = build(_disk(3.0, mesh={"order": order}))
    pde, n = sim.pde, sim.pde.n_nodes
    U, rho = _random_state(sim)
    d = np.random.default_rng(1).standard_normal(3 * n)
    e = 1e-7
    R0 = np.concatenate(jac.residual(pde, U, rho))
    R1 = np.concatenate(jac.residual(pde, U + e * d[:2 * n], rho + e * d[2 * n:]))
    J = jac.jacobian(pde, U, rho)
    fd = (R1 - R0) / e
    assert np.linalg.norm(fd - J @ d) < 1e-6 * np.linalg.norm(J @ d)
    no_drift = J.tolil()
    no_drift[2 * n:, :] = 0.0
    no_drift[2 * n:, 2 * n:] = pde.linear_rho()
    assert np.linalg.norm(fd - no_drift.tocsr() @ d) > 1e-3 * np.linalg.norm(J @ d)


def test_residual_does_not_depend_on_the_shift():
    """L_psi carries -s on the mass and F_psi +s psi: their sum is the same for any s (to
    round-off, 1e-12 of the residual's size)."""
    sim = build(_disk(3.0))
    U, rho = _random_state(sim)
    R = [np.concatenate(jac.residual(TsimringAranson(sim.pde.params, sim.ops, shift=s), U, rho))
         for s in (0.0, 1.0, 7.5)]
    for other in R[1:]:
        assert np.linalg.norm(other - R[0]) < 1e-12 * np.linalg.norm(R[0])


def _flat_rectangle(Lx=20.0, Ly=10.0, h=0.5):
    case = with_overrides(load_case("cases/squares.toml"), model={"gamma": 1.9},
                          container={"lx": Lx, "ly": Ly}, mesh={"h": h})
    pde = build(case).pde
    return pde, np.zeros(2 * pde.n_nodes), np.full(pde.n_nodes, pde.params.mu)


def _neumann_spectrum(p, Lx, Ly, n_modes=20):
    """lambda_pm(k) and -beta k^2 of the cosine modes cos(m pi x/Lx) cos(n pi y/Ly), with k,
    the mass mode (0, 0) of the density left out; sorted by real part, descending."""
    m = np.arange(n_modes)
    K = ((m[:, None] * np.pi / Lx) ** 2 + (m[None, :] * np.pi / Ly) ** 2).ravel()
    lp, lm = growth_rates(np.sqrt(K), p)
    lam = np.concatenate([lp, lm, -p.beta * K[1:]])
    order = np.lexsort((-lam.imag, -lam.real))
    return lam[order], np.concatenate([K, K, K[1:]])[order], np.concatenate(
        [_slope(K, p, +1), _slope(K, p, -1), -p.beta * np.ones(K.size - 1)])[order]


def _slope(K, p, sign):
    """d lambda_pm / d(k^2)."""
    c = p.omega - p.b * K
    return -1.0 + sign * p.b * c / np.sqrt(np.asarray(p.gamma**2 - c**2, dtype=complex))


def test_flat_state_spectrum_matches_the_dispersion_relation():
    """psi = 0, rho = mu on a 20 x 10 rectangle (gamma = 1.9, above onset): it is a steady
    state (residual ~1e-14, no Newton step), and its 8 leading eigenvalues are those of the
    Neumann cosine modes. P1 with the lumped mass errs on k^2 by a relative O((kh)^2), so on
    lambda by |d lambda/dk^2| k^2 (kh)^2 C: the bound is C = 1/4 (measured C = 0.062-0.063
    for all 8, errors 1.5e-6 to 1e-3; the k = 0 mode is exact)."""
    Lx, Ly, h = 20.0, 10.0, 0.5
    pde, U, rho = _flat_rectangle(Lx, Ly, h)
    s = st.solve(pde, U, rho, eigs=8, sigma=0.5)
    assert s.iterations == 0 and s.residual < 1e-12
    lam, K, slope = (a[:8] for a in _neumann_spectrum(pde.params, Lx, Ly))
    bound = 0.25 * np.abs(slope) * K * K * h**2 + 1e-9
    assert np.all(np.abs(s.eigenvalues - lam) <= bound), (s.eigenvalues, lam, bound)


def test_mass_mode_is_removed():
    """At sigma = 0 the eigenvalues nearest zero: the mass mode (lambda = 0 exactly, rho
    constant) is not among them; the nearest is the slowest density mode -beta (pi/Lx)^2
    = -8.9e-3 (to 1e-4: its P1 error)."""
    pde, U, rho = _flat_rectangle()
    lam = st.eigenvalues(pde, U, rho, k=4, sigma=0.0, extra=4)
    slowest = -pde.params.beta * (np.pi / 20.0) ** 2
    assert np.min(np.abs(lam)) > 0.5 * abs(slowest)
    assert np.min(np.abs(lam - slowest)) < 1e-4


def test_oscillon_from_a_run_frame(tmp_path):
    """Newton from the last frame (t = 20) of a run of Fig. 2 on the disk R = 40, h = 3:
    residual < 1e-10 in 10 steps, the mass of the frame kept, and |psi| at the centre within
    0.01 h^2 of the radial fixed-mass oscillon (P1 is O(h^2); the measured error is
    0.0036 h^2 here and 0.0057-0.0072 h^2 at h = 0.75-2)."""
    folder = _oscillon_run(tmp_path, 3.0)
    frame = open_run(folder).frame(-1)
    s = fg.steady(folder, eigs=0)
    assert s.residual < 1e-10 and s.iterations <= 15
    pde = st.start_from(folder)[0]
    assert abs(s.mass - pde.ops.m @ frame.rho) < 1e-10 * s.mass
    assert abs(s.psi_abs_center - PSI0_R40) < 0.01 * 3.0**2
    assert s.eigenvalues.size == 0


@pytest.mark.slow
def test_oscillon_converges_under_refinement(tmp_path):
    """h = 2 and 1: |psi(0)| errs by 0.0290 and 0.0068 against the radial oscillon, a ratio
    of 4.3 (P1: 4; between 3 and 5.5 is accepted: the unstructured meshes are not nested), and
    the m = 2 eigenvalue (the largest not of m = 0, 1) approaches the radial one. At h = 2
    the mesh pins the oscillon 0.36 off the centre: pinned Newton takes 14 steps, plain
    damped Newton (pin=False) 49 (docs/steady.md, section 4)."""
    err, m2 = [], []
    for h in (2.0, 1.0):
        folder = _oscillon_run(tmp_path, h)
        s = fg.steady(folder, eigs=8)
        assert s.residual < 1e-10 and s.iterations <= 16
        err.append(abs(s.psi_abs_center - PSI0_R40))
        m2.append(np.min(np.abs(s.eigenvalues - LAMBDA_M2_R40)))
        if h == 2.0:
            plain = fg.steady(folder, eigs=0, pin=False, max_iter=100)
            assert plain.iterations > 30 and plain.residual < 1e-10
            assert abs(plain.psi_abs_center - s.psi_abs_center) < 1e-6
    assert 3.0 < err[0] / err[1] < 5.5
    assert m2[1] < m2[0] and m2[1] < 1e-5


def test_no_convergence_is_an_input_error():
    """A Newton that does not reach tol in max_iter steps says so as an InputError."""
    sim = build(_disk(3.0))
    with pytest.raises(st.SteadyStateError, match="did not converge in 1 steps") as err:
        st.steady(sim, max_iter=1, eigs=0)
    assert isinstance(err.value, InputError)
    assert "\n" not in str(err.value)


def test_a_frame_that_is_not_there(tmp_path):
    """--frame 5 of a run with 2 frames: the run folder's own InputError."""
    folder = _oscillon_run(tmp_path, 3.0, t_end=10.0)
    with pytest.raises(InputError, match="outside|frame"):
        fg.steady(folder, frame=5)


def test_steady_is_callable_in_either_import_order():
    """``fem_granular.steady`` is the module, callable, in either import order (checked in
    fresh interpreters): the lazy export first, or the submodule first."""
    code = {"lazy": "import fem_granular as fg; m = fg.steady; "
                    "import fem_granular.steady as s",
            "submodule": "import fem_granular.steady as s; import fem_granular as fg; "
                         "m = fg.steady"}
    for how, first in code.items():
        out = subprocess.run([sys.executable, "-c", first + "; assert m is s and callable(m) and "
                              "m.SteadyState is fg.SteadyState and callable(m.solve); "
                              "print('ok')"], capture_output=True, text=True, timeout=60)
        assert out.stdout.strip() == "ok", (how, out.stderr)
    assert "steady" in fg.__all__ and "SteadyState" in fg.__all__


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fem_granular", "steady", *args],
                          capture_output=True, text=True, timeout=300)


def test_cli_json(tmp_path):
    """``fem-granular steady RUN --json``: one object with the numbers, eigenvalues as
    [re, im] with the largest real part first."""
    out = _cli(str(_oscillon_run(tmp_path, 3.0)), "--eigs", "3", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert {"residual", "iterations", "psi_abs_max", "psi_abs_center", "mass",
            "eigenvalues"} <= data.keys()
    assert data["residual"] < 1e-10 and len(data["eigenvalues"]) == 3
    re_parts = [z[0] for z in data["eigenvalues"]]
    assert re_parts == sorted(re_parts, reverse=True)


@pytest.mark.parametrize("extra, says", [(("--frame", "7"), "the run has 2 frames"),
                                         (("--tol", "1e-30"), "Newton's method")])
def test_cli_bad_input_exits_2(tmp_path, extra, says):
    """A frame that is not there, and a Newton that cannot reach its tolerance: exit 2 with
    one paragraph, no traceback."""
    out = _cli(str(_oscillon_run(tmp_path, 3.0, t_end=10.0)), *extra, "--eigs", "0")
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert says in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_cli_refuses_a_linked_mesh(tmp_path):
    """mesh.msh replaced by a symlink to another run's mesh (same node count, other order):
    refused before it is read, exit 2, one paragraph; the link's target kept byte for byte.
    Without the check (checked) the linked file was read and the command exited 0."""
    folder = _oscillon_run(tmp_path, 3.0, t_end=10.0)
    other = tmp_path / "other.msh"
    other.write_bytes((folder / "mesh.msh").read_bytes())
    before = other.read_bytes()
    (folder / "mesh.msh").unlink()
    (folder / "mesh.msh").symlink_to(other)
    out = _cli(str(folder), "--eigs", "0")
    assert out.returncode == 2 and "mesh.msh" in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert other.read_bytes() == before


def test_p1_field_maximum_is_nodal():
    """docs/steady.md section 6: on each triangle |psi_h| of a P1 field is the norm of an
    affine map, convex, so its maximum is at a vertex and ``psi_abs_max`` is the maximum of
    the whole field. Sampled at 45 barycentric points per triangle of the h = 3 disk (a
    random state), no value exceeds the largest nodal one (to round-off)."""
    sim = build(_disk(3.0))
    U, _ = _random_state(sim)
    psi = U[0::2] + 1j * U[1::2]
    tri = sim.mesh.triangles
    k = 8
    bary = np.array([(i, j, k - i - j) for i in range(k + 1) for j in range(k + 1 - i)]) / k
    inside = np.abs(np.einsum("pb,tb->tp", bary, psi[tri]))
    assert inside.max() <= np.abs(psi).max() * (1 + 1e-14)
    assert inside.max() >= np.abs(psi).max() * (1 - 1e-14)   # the vertices are among them


@pytest.mark.parametrize("order", [1, 2])
def test_gradient_projection_is_exact_for_a_linear_field(order):
    """The translation pins are the L2 projections of the state's gradients
    (steady._gradient): exact for a linear field, d(2x - 3y)/dx = 2 and /dy = -3 at every
    node, to 1e-10. At order 2 this failed with an AttributeError (the operators lost the
    load vector it used), so pinned Newton, the default, could not run at orders 2-4."""
    pde = build(_disk(3.0, mesh={"order": order})).pde
    x, y = pde.ops.points.T
    f = 2.0 * x - 3.0 * y
    assert np.max(np.abs(st._gradient(pde, f, 0) - 2.0)) < 1e-10
    assert np.max(np.abs(st._gradient(pde, f, 1) + 3.0)) < 1e-10
